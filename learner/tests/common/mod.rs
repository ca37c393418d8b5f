//! A small continuous-control task for PPO tests: drive a 12-d point to the origin.
//!
//! State q ∈ R¹² sits in the frame's joint-position slot; an action moves it by 0.1·clip(a);
//! reward exp(−‖q‖²) per step; 32-step episodes (time-outs). Starting from q ∈ [−0.5, 0.5]¹²
//! (‖q‖² ≈ 1), the best return is close to 32 and a random policy earns about a third of it.
#![allow(dead_code)]

use keyest_learner::env::{EpisodeEnd, TrainEnv, Transition};
use keyest_proto::{frame, obs, privileged, NUM_JOINTS};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

pub const EPISODE_STEPS: usize = 32;

pub struct PointTask {
    q: Vec<[f32; NUM_JOINTS]>,
    t: Vec<usize>,
    ret: Vec<f32>,
    rng: Pcg64,
}

impl PointTask {
    pub fn new(n: usize, seed: u64) -> Self {
        let mut s = Self {
            q: vec![[0.0; NUM_JOINTS]; n],
            t: vec![0; n],
            ret: vec![0.0; n],
            rng: Pcg64::seed_from_u64(seed),
        };
        for e in 0..n {
            s.respawn(e);
        }
        s
    }
    fn respawn(&mut self, e: usize) {
        for k in 0..NUM_JOINTS {
            self.q[e][k] = self.rng.gen_range(-0.5..0.5);
        }
        self.t[e] = 0;
        self.ret[e] = 0.0;
    }
    fn frame(&self, e: usize) -> [f32; frame::DIM] {
        let mut f = [0.0; frame::DIM];
        let off = obs::FIELDS[obs::JOINT_POS].offset;
        f[off..off + NUM_JOINTS].copy_from_slice(&self.q[e]);
        f
    }
}

impl TrainEnv for PointTask {
    fn num_envs(&self) -> usize {
        self.q.len()
    }
    fn frames(&self) -> Vec<f32> {
        (0..self.q.len()).flat_map(|e| self.frame(e)).collect()
    }
    fn privileged(&self) -> Vec<f32> {
        vec![0.0; self.q.len() * privileged::DIM]
    }
    fn step(&mut self, actions: &[f32]) -> anyhow::Result<Transition> {
        let n = self.q.len();
        let mut t = Transition {
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            ..Default::default()
        };
        for e in 0..n {
            for k in 0..NUM_JOINTS {
                self.q[e][k] += 0.1 * actions[e * NUM_JOINTS + k].clamp(-1.0, 1.0);
            }
            let d2: f32 = self.q[e].iter().map(|x| x * x).sum();
            let r = (-d2).exp();
            t.rewards[e] = r;
            self.ret[e] += r;
            self.t[e] += 1;
            if self.t[e] >= EPISODE_STEPS {
                t.truncated[e] = true;
                t.episodes.push(EpisodeEnd {
                    env: e,
                    return_sum: self.ret[e],
                    length_steps: self.t[e],
                    timed_out: true,
                    ..Default::default()
                });
                self.respawn(e);
            }
        }
        t.frames = self.frames();
        t.privileged = self.privileged();
        Ok(t)
    }
    fn reset_all(&mut self, seed: u64) -> anyhow::Result<()> {
        self.rng = Pcg64::seed_from_u64(seed);
        for e in 0..self.q.len() {
            self.respawn(e);
        }
        Ok(())
    }
}
