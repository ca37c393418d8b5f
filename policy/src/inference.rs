//! Acting: batched for actor workers, single-step for the robot agent.
//!
//! Inputs are raw (unnormalized) 49-float frames, oldest first; the policy applies its own
//! normalizer, so a caller never needs the statistics.

use crate::networks::HISTORY_DIM;
use crate::weights::PolicyWeights;
use candle_core::{Device, Result, Tensor};
use keyest_proto::NUM_JOINTS;

/// A policy ready to act.
#[derive(Debug, Clone)]
pub struct Policy {
    pub weights: PolicyWeights,
    pub device: Device,
}

impl Policy {
    pub fn new(weights: PolicyWeights) -> Self {
        let device = weights.model.device.clone();
        Self { weights, device }
    }

    /// Normalized history tensor `[B, 2450]` from raw flat histories.
    pub fn history_tensor(&self, histories: &[f32]) -> Result<Tensor> {
        let mut v = histories.to_vec();
        self.weights.frame_norm.normalize_in_place(&mut v);
        Tensor::from_vec(
            v,
            (histories.len() / HISTORY_DIM, HISTORY_DIM),
            &self.device,
        )
    }

    /// Mean actions for `B` raw histories (`B × 2450`), flat `B × 12`.
    pub fn act_mean_batch(&self, histories: &[f32]) -> Result<Vec<f32>> {
        let h = self.history_tensor(histories)?;
        self.weights.model.act_mean(&h)?.flatten_all()?.to_vec1()
    }

    /// Sampled actions: mean + std × `noise` (`B × 12` standard normal draws from the caller's
    /// seeded generator).
    pub fn act_sampled_batch(&self, histories: &[f32], noise: &[f32]) -> Result<Vec<f32>> {
        let mean = self.act_mean_batch(histories)?;
        let std: Vec<f32> = self.weights.model.log_std.as_tensor().exp()?.to_vec1()?;
        Ok(mean
            .iter()
            .zip(noise)
            .enumerate()
            .map(|(i, (m, n))| m + std[i % NUM_JOINTS] * n)
            .collect())
    }

    /// One deterministic action for one raw history (the robot agent's 100 Hz tick).
    pub fn act_one(&self, history: &[f32]) -> Result<[f32; NUM_JOINTS]> {
        let v = self.act_mean_batch(history)?;
        let mut out = [0.0; NUM_JOINTS];
        out.copy_from_slice(&v[..NUM_JOINTS]);
        Ok(out)
    }
}
