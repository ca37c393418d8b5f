//! The encoder's input: each env's last 50 raw actor frames, oldest first.
//!
//! One rule everywhere (trainer, worker, learner ingest, robot agent): a new episode's history
//! is its first frame repeated 50 times, and each step shifts in the newest frame. The learner
//! rebuilds a chunk's histories from the 49 frames before it with exactly this code.

use keyest_proto::frame;

use crate::networks::HISTORY_DIM;

/// `n` histories of `50 × 49` raw floats.
#[derive(Debug, Clone, PartialEq)]
pub struct Histories {
    data: Vec<f32>,
}

impl Histories {
    /// Every env starts an episode at `frames` (`n × 49`).
    pub fn filled(frames: &[f32]) -> Self {
        let n = frames.len() / frame::DIM;
        let mut data = Vec::with_capacity(n * HISTORY_DIM);
        for f in frames.chunks_exact(frame::DIM) {
            for _ in 0..frame::HISTORY_LEN {
                data.extend_from_slice(f);
            }
        }
        Self { data }
    }

    /// From the 49 frames before (`n × 49 × 49`) and the current frames (`n × 49`).
    pub fn from_parts(before: &[f32], current: &[f32]) -> Self {
        let n = current.len() / frame::DIM;
        let b = (frame::HISTORY_LEN - 1) * frame::DIM;
        debug_assert_eq!(before.len(), n * b);
        let mut data = Vec::with_capacity(n * HISTORY_DIM);
        for e in 0..n {
            data.extend_from_slice(&before[e * b..(e + 1) * b]);
            data.extend_from_slice(&current[e * frame::DIM..(e + 1) * frame::DIM]);
        }
        Self { data }
    }

    pub fn num_envs(&self) -> usize {
        self.data.len() / HISTORY_DIM
    }

    /// Flat `n × 2450`.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }

    /// The 49 frames before each env's newest (`n × 49 × 49`).
    pub fn before(&self) -> Vec<f32> {
        self.data
            .chunks_exact(HISTORY_DIM)
            .flat_map(|h| &h[..HISTORY_DIM - frame::DIM])
            .copied()
            .collect()
    }

    /// Shifts in `frames` (`n × 49`); where `restart[e]`, env `e` begins a new episode there.
    pub fn push(&mut self, frames: &[f32], restart: &[bool]) {
        for (e, (hist, f)) in self
            .data
            .chunks_exact_mut(HISTORY_DIM)
            .zip(frames.chunks_exact(frame::DIM))
            .enumerate()
        {
            if restart[e] {
                for slot in hist.chunks_exact_mut(frame::DIM) {
                    slot.copy_from_slice(f);
                }
            } else {
                hist.copy_within(frame::DIM.., 0);
                hist[HISTORY_DIM - frame::DIM..].copy_from_slice(f);
            }
        }
    }

    /// Replaces env `e`'s history by `frame` repeated (an episode started outside a step).
    pub fn restart(&mut self, e: usize, f: &[f32]) {
        for slot in self.data[e * HISTORY_DIM..(e + 1) * HISTORY_DIM].chunks_exact_mut(frame::DIM) {
            slot.copy_from_slice(f);
        }
    }

    /// Overwrites env `e`'s newest frame (its command changed after the frame was shifted in).
    pub fn replace_newest(&mut self, e: usize, f: &[f32]) {
        let end = (e + 1) * HISTORY_DIM;
        self.data[end - frame::DIM..end].copy_from_slice(f);
    }
}

/// Log-density of a diagonal Gaussian action at `mean + exp(log_std) ⊙ z`, from the standard
/// normal draws `z` (one action of `log_std.len()` dims).
pub fn gaussian_log_prob(z: &[f32], log_std: &[f32]) -> f32 {
    let half_log_tau = 0.5 * std::f32::consts::TAU.ln();
    z.iter()
        .zip(log_std)
        .map(|(z, l)| -0.5 * z * z - l - half_log_tau)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_of(v: f32) -> Vec<f32> {
        vec![v; frame::DIM]
    }

    #[test]
    fn push_shifts_and_restarts() {
        let mut h = Histories::filled(&[frame_of(1.0), frame_of(2.0)].concat());
        h.push(&[frame_of(3.0), frame_of(4.0)].concat(), &[false, true]);
        let s = h.as_slice();
        assert_eq!(s[0], 1.0);
        assert_eq!(s[HISTORY_DIM - 1], 3.0);
        assert_eq!(s[HISTORY_DIM - frame::DIM - 1], 1.0);
        assert!(s[HISTORY_DIM..].iter().all(|&x| x == 4.0));
        let rebuilt = Histories::from_parts(&h.before(), &[frame_of(3.0), frame_of(4.0)].concat());
        assert_eq!(rebuilt, h);
    }

    #[test]
    fn log_prob_is_the_gaussian_density() {
        // One dimension, σ = e^0.5, z = 1: log N = −0.5 − 0.5 − ½·ln 2π.
        let lp = gaussian_log_prob(&[1.0], &[0.5]);
        assert!((lp - (-1.0 - 0.5 * (2.0 * std::f32::consts::PI).ln())).abs() < 1e-6);
    }
}
