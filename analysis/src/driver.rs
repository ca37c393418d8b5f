//! Runs a trained policy in simulated envs, as a robot would run it: deterministic mean action
//! from the 50-frame history, the weights' own normalizer.
//!
//! Each step also yields what the analysis needs beside the action: the policy's explicit
//! estimates (network units, variant order) and, when asked, the backbone's input
//! `(o_t, command, z, ê)` that saliency attributes the action to.

use crate::AnalysisError;
use candle_core::Tensor;
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{Histories, PolicyWeights};
use keyest_proto::frame;
use keyest_sim::env::Command;
use keyest_sim::vec_env::VecStep;
use keyest_sim::VecEnv;

/// What the policy computed for one step of every env.
#[derive(Debug, Clone, Default)]
pub struct PolicyStep {
    /// `n × 12` mean actions.
    pub actions: Vec<f32>,
    /// `n × estimate_dim` explicit estimates in network units (empty for Implicit).
    pub estimates: Vec<f32>,
    /// `n × backbone_input_dim` backbone inputs, when asked for.
    pub backbone_inputs: Option<Vec<f32>>,
}

/// A policy driving a vector of envs.
pub struct Driver {
    pub weights: PolicyWeights,
    pub env: VecEnv,
    histories: Histories,
    /// Act with `(1 − w)·μ(h) + w·M μ(M h)`: the policy's action blended with the mirror image
    /// of its action on the mirrored history (`keyest_proto::mirror`). 0: the policy; 1: its
    /// mirror image; ½: a left–right symmetric policy made from it.
    pub mirror_weight: f32,
    /// Wall time spent stepping the envs (the rest of a step is the policy), s.
    pub env_seconds: f64,
}

impl Driver {
    pub fn new(weights: PolicyWeights, env: VecEnv) -> Self {
        let histories = Histories::filled(&env.frames());
        Self {
            weights,
            env,
            histories,
            mirror_weight: 0.0,
            env_seconds: 0.0,
        }
    }

    pub fn num_envs(&self) -> usize {
        self.env.len()
    }

    /// Every env's raw 50-frame history, row-major (oldest frame first).
    pub fn histories(&self) -> &Histories {
        &self.histories
    }

    /// Width of the backbone's input: current frame, latent, estimates.
    pub fn backbone_input_dim(&self) -> usize {
        let v = self.weights.model.variant;
        frame::DIM
            + if v.has_latent() {
                self.weights.model.config.latent_dim
            } else {
                0
            }
            + v.estimate_dim()
    }

    /// Resets env `e` (a new trial) and restarts its history. With a `seed`, the env's
    /// generator is seeded with it first, so what the trial draws depends on the seed only,
    /// not on the env's past.
    pub fn reset_env(&mut self, e: usize, seed: Option<u64>) -> Result<(), AnalysisError> {
        let env = &mut self.env.envs_mut()[e];
        match seed {
            Some(seed) => env.reseed_and_reset(seed)?,
            None => env.reset()?,
        }
        let f = *env.frame();
        self.histories.restart(e, &f);
        Ok(())
    }

    /// Gives env `e` a new command, visible to the policy at its next step.
    pub fn set_command(&mut self, e: usize, c: Command) {
        let env = &mut self.env.envs_mut()[e];
        env.set_command(c);
        let f = *env.frame();
        self.histories.replace_newest(e, &f);
    }

    /// The policy's outputs for the current histories.
    pub fn evaluate(&self, keep_inputs: bool) -> Result<PolicyStep, AnalysisError> {
        let m = &self.weights.model;
        let n = self.num_envs();
        let mut h = self.histories.as_slice().to_vec();
        self.weights.frame_norm.normalize_in_place(&mut h);
        let ht = Tensor::from_vec(h, (n, HISTORY_DIM), &m.device)?;
        let enc = m.encode(&ht)?;
        let tail = m.latent_and_estimates(&enc, None)?;
        let current = ht.narrow(1, HISTORY_DIM - frame::DIM, frame::DIM)?;
        let x = match &tail {
            Some(t) => Tensor::cat(&[&current, t], 1)?,
            None => current,
        };
        let mut actions = m.backbone.forward(&x)?.flatten_all()?.to_vec1()?;
        if self.mirror_weight > 0.0 {
            let w = self.mirror_weight;
            let mirrored = self.mirrored_actions()?;
            for (a, b) in actions.iter_mut().zip(&mirrored) {
                *a = (1.0 - w) * *a + w * b;
            }
        }
        let estimates = match &enc.estimates {
            Some(e) => e.flatten_all()?.to_vec1()?,
            None => Vec::new(),
        };
        let backbone_inputs = if keep_inputs {
            Some(x.flatten_all()?.to_vec1()?)
        } else {
            None
        };
        Ok(PolicyStep {
            actions,
            estimates,
            backbone_inputs,
        })
    }

    /// The mirror image of the policy's actions on the mirrored histories, `n × 12`.
    fn mirrored_actions(&self) -> Result<Vec<f32>, AnalysisError> {
        let m = &self.weights.model;
        let mut h = self.histories.as_slice().to_vec();
        keyest_proto::mirror::mirror_frames_in_place(&mut h);
        self.weights.frame_norm.normalize_in_place(&mut h);
        let ht = Tensor::from_vec(h, (self.num_envs(), HISTORY_DIM), &m.device)?;
        let mut actions = m.act_mean(&ht)?.flatten_all()?.to_vec1()?;
        for a in actions.chunks_exact_mut(keyest_proto::NUM_JOINTS) {
            keyest_proto::mirror::mirror_joints_in_place(a);
        }
        Ok(actions)
    }

    /// One policy step of every env: evaluate, act, advance histories (an env whose episode
    /// ended has already reset itself; its history restarts).
    pub fn step(&mut self, keep_inputs: bool) -> Result<(PolicyStep, VecStep), AnalysisError> {
        let p = self.evaluate(keep_inputs)?;
        let t0 = std::time::Instant::now();
        let s = self.env.step(&p.actions)?;
        self.env_seconds += t0.elapsed().as_secs_f64();
        let restart: Vec<bool> = (0..self.num_envs())
            .map(|e| s.terminated[e] || s.truncated[e])
            .collect();
        self.histories.push(&s.frames, &restart);
        Ok((p, s))
    }
}
