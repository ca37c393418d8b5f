//! Rollout storage and generalized advantage estimation.
//!
//! One iteration holds `T` steps of `N` envs, time-major (`t * N + env`). Histories are stored
//! as the normalized 50-frame encoder inputs the behaviour policy saw, so the update reuses
//! exactly what acted.

/// What one iteration collected.
#[derive(Debug, Clone, Default)]
pub struct Rollout {
    /// `T·N × 2450`, normalized.
    pub histories: Vec<f32>,
    /// `T·N × 154`, normalized.
    pub privileged: Vec<f32>,
    /// `T·N × 154`, raw (the estimates' truths).
    pub privileged_raw: Vec<f32>,
    /// `T·N × 12`.
    pub actions: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    /// Behaviour action means, `T·N × 12` (for the KL of the adaptive learning rate).
    pub action_means: Vec<f32>,
    /// Behaviour log standard deviation, 12.
    pub log_std: Vec<f32>,
    /// Rewards with time-out bootstrapping already added.
    pub rewards: Vec<f32>,
    /// Episode ended after this step (failure or time-out).
    pub dones: Vec<bool>,
    pub returns: Vec<f32>,
    pub advantages: Vec<f32>,
    /// π_prox / π_behaviour of each row's action, truncated at 1: the advantage's weight in
    /// decoupled PPO, filled by the cluster's ingestion (`ingest::chunk_rollout`); empty in
    /// `keyest train`, where the version that acts is the one updated.
    pub importance_weights: Vec<f32>,
    /// The row holding each row's next step in the same episode ([`NO_NEXT`]: the episode
    /// ended, or the rollout did): the decoder's next-observation target.
    pub next_rows: Vec<u32>,
}

/// [`Rollout::next_rows`]' mark for a row with no next step.
pub const NO_NEXT: u32 = u32::MAX;

/// The next rows of a `steps × num_envs` block (rows step-major, from row 0).
pub fn next_rows_of_block(dones: &[bool], num_envs: usize) -> Vec<u32> {
    let rows = dones.len();
    (0..rows)
        .map(|i| {
            if dones[i] || i + num_envs >= rows {
                NO_NEXT
            } else {
                (i + num_envs) as u32
            }
        })
        .collect()
}

impl Rollout {
    /// Empties every buffer, keeping its allocation for the next iteration's rollout (at the
    /// paper's batch size the histories alone are 1.9 GB).
    pub fn clear(&mut self) {
        let Self {
            histories,
            privileged,
            privileged_raw,
            actions,
            log_probs,
            values,
            action_means,
            log_std,
            rewards,
            dones,
            returns,
            advantages,
            next_rows,
            importance_weights,
        } = self;
        for v in [
            histories,
            privileged,
            privileged_raw,
            actions,
            log_probs,
            values,
            action_means,
            log_std,
            rewards,
            returns,
            advantages,
            importance_weights,
        ] {
            v.clear();
        }
        dones.clear();
        next_rows.clear();
    }

    pub fn len(&self) -> usize {
        self.rewards.len()
    }
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }
}

/// GAE over time-major arrays: `rewards`, `values`, `dones` of length `T·N`, `last_values` of
/// length `N` (the value after the last step). Time-outs must already carry their bootstrap in
/// `rewards` (r + γ·V). Returns (advantages, returns).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_values: &[f32],
    num_envs: usize,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = num_envs;
    let t_len = rewards.len() / n;
    let mut adv = vec![0.0; rewards.len()];
    let mut next_adv = vec![0.0f32; n];
    for t in (0..t_len).rev() {
        for e in 0..n {
            let i = t * n + e;
            let next_value = if t + 1 == t_len {
                last_values[e]
            } else {
                values[i + n]
            };
            let not_done = if dones[i] { 0.0 } else { 1.0 };
            let delta = rewards[i] + gamma * next_value * not_done - values[i];
            next_adv[e] = delta + gamma * lambda * not_done * next_adv[e];
            adv[i] = next_adv[e];
        }
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}
