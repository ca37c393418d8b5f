//! The mirror loss's inputs: the mirror image of normalized histories.
//!
//! Rollouts hold histories normalized by the frame normalizer, while the mirror map
//! (`keyest_proto::mirror`) is a signed permutation of raw frames. In normalized units it is
//! affine: the raw value `σ_j x_j + μ_j` of source feature `j` is mirrored to feature `k`,
//! `s_k (σ_j x_j + μ_j)`, and normalized by `k`'s statistics. The statistics are the
//! normalizer's when the update starts; a rollout's rows were normalized by the statistics of
//! the step that collected them, which one iteration moves by a few parts in a thousand at
//! most once millions of frames are in them.

use keyest_policy::RunningNorm;
use keyest_proto::{frame, mirror};

/// The mirror map in a frame normalizer's units.
#[derive(Debug, Clone)]
pub struct NormalizedMirror {
    /// For each frame feature `k`: its source feature, and `a_k`, `c_k` of
    /// `out_k = a_k · in_source + c_k`.
    source: Vec<usize>,
    scale: Vec<f32>,
    offset: Vec<f32>,
    clip: f32,
}

impl NormalizedMirror {
    /// The map for histories normalized by `norm` (a frame normalizer, 49 features).
    ///
    /// # Panics
    /// If `norm` is not a frame normalizer.
    pub fn new(norm: &RunningNorm) -> Self {
        assert_eq!(norm.dim(), frame::DIM, "a frame normalizer has 49 features");
        let mut probe: Vec<f32> = (1..=frame::DIM).map(|j| j as f32).collect();
        mirror::mirror_frame_in_place(&mut probe);
        let inv = norm.inv_std();
        let (mut source, mut scale, mut offset) = (Vec::new(), Vec::new(), Vec::new());
        for (k, &p) in probe.iter().enumerate() {
            let j = p.abs() as usize - 1;
            let sign = p.signum();
            let std_j = 1.0 / inv[j];
            source.push(j);
            scale.push(sign * std_j * inv[k]);
            offset.push((sign * norm.mean[j] as f32 - norm.mean[k] as f32) * inv[k]);
        }
        Self {
            source,
            scale,
            offset,
            clip: norm.clip,
        }
    }

    /// The mirror images of `histories` (normalized, whole frames) into `out`, replacing
    /// what it held and keeping its allocation.
    pub fn mirror_into(&self, out: &mut Vec<f32>, histories: &[f32]) {
        out.clear();
        out.reserve(histories.len());
        for f in histories.chunks_exact(frame::DIM) {
            out.extend((0..frame::DIM).map(|k| {
                (self.scale[k] * f[self.source[k]] + self.offset[k]).clamp(-self.clip, self.clip)
            }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirroring_normalized_frames_is_normalizing_the_mirrored_raw_frames() {
        let mut norm = RunningNorm::new(frame::DIM);
        let rows: Vec<f32> = (0..frame::DIM * 40)
            .map(|i| ((i * 7919) % 113) as f32 * 0.05 - 2.0 + (i % frame::DIM) as f32 * 0.1)
            .collect();
        norm.update(&rows);
        let raw = &rows[..frame::DIM * 3];
        let mut normalized = raw.to_vec();
        norm.normalize_in_place(&mut normalized);
        let mut got = Vec::new();
        NormalizedMirror::new(&norm).mirror_into(&mut got, &normalized);
        let mut expect = raw.to_vec();
        mirror::mirror_frames_in_place(&mut expect);
        norm.normalize_in_place(&mut expect);
        assert_ne!(got, normalized, "the mirror should change the frames");
        for (a, b) in got.iter().zip(&expect) {
            assert!((a - b).abs() < 1e-4, "{a} against {b}");
        }
    }
}
