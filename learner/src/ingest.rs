//! Trajectory ingestion: turns a worker's chunk into rollout rows the PPO update trains on.
//!
//! A chunk carries raw frames and privileged states; the learner rebuilds the 50-frame
//! histories with the same [`Histories`] rule the worker acted with, normalizes them with the
//! normalizer of the policy version that produced the chunk (the statistics the behaviour
//! policy saw, so the recorded log-probs stay the behaviour's), evaluates its current critic
//! on every state for GAE, and bootstraps time-outs rsl_rl's way (r + γ·V(s_t)).
//! Chunks are independent: GAE runs within each chunk, and the value after its last step
//! closes it.

use crate::env::EpisodeEnd;
use crate::storage::{gae, Rollout};
use candle_core::{Result, Tensor};
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{ActorCritic, Histories, RunningNorm};
use keyest_proto::wire::{EpisodeSummary, TrajectoryChunk};
use keyest_proto::{frame, privileged};

/// Values of `rows` states: `histories` normalized (`rows × 2450`), `privileged` normalized.
fn values(model: &ActorCritic, histories: &[f32], privileged_n: &[f32]) -> Result<Vec<f32>> {
    let dev = &model.device;
    let rows = privileged_n.len() / privileged::DIM;
    let h = Tensor::from_vec(histories.to_vec(), (rows, HISTORY_DIM), dev)?;
    let p = Tensor::from_vec(privileged_n.to_vec(), (rows, privileged::DIM), dev)?;
    let current = h.narrow(1, HISTORY_DIM - frame::DIM, frame::DIM)?;
    model.value(&current, &p)?.to_vec1()
}

/// The rows of one chunk, GAE done on its rewards × `ppo.reward_scale`. `frame_norm` /
/// `privileged_norm` are the behaviour version's statistics.
pub fn chunk_rollout(
    chunk: &TrajectoryChunk,
    model: &ActorCritic,
    frame_norm: &RunningNorm,
    privileged_norm: &RunningNorm,
    ppo: &crate::config::PpoConfig,
) -> Result<Rollout> {
    let (gamma, lambda) = (ppo.gamma as f32, ppo.lambda as f32);
    let n = chunk.num_envs;
    let t_len = chunk.num_steps;
    let fd = frame::DIM;
    let pd = privileged::DIM;
    // Histories for rows 0..=T (the last closes GAE).
    let mut hist = Histories::from_parts(&chunk.history_before, &chunk.frames[..n * fd]);
    let mut histories = Vec::with_capacity((t_len + 1) * n * HISTORY_DIM);
    for t in 0..=t_len {
        if t > 0 {
            let restart: Vec<bool> = (0..n)
                .map(|e| chunk.terminated[(t - 1) * n + e] || chunk.truncated[(t - 1) * n + e])
                .collect();
            hist.push(&chunk.frames[t * n * fd..(t + 1) * n * fd], &restart);
        }
        histories.extend_from_slice(hist.as_slice());
    }
    frame_norm.normalize_in_place(&mut histories);
    let mut priv_n = chunk.privileged.clone();
    privileged_norm.normalize_in_place(&mut priv_n);
    if !ppo.critic_sees_robot {
        hide_robot_from_critic(&mut priv_n);
    }
    let all_values = values(model, &histories, &priv_n)?;
    let steps = t_len * n;
    let vals = &all_values[..steps];
    let last_values = &all_values[steps..];
    let mut rewards = chunk.rewards.clone();
    for (i, r) in rewards.iter_mut().enumerate() {
        *r *= ppo.reward_scale as f32;
        if chunk.truncated[i] {
            *r += gamma * vals[i];
        }
    }
    let dones: Vec<bool> = (0..steps)
        .map(|i| chunk.terminated[i] || chunk.truncated[i])
        .collect();
    let (advantages, returns) = gae(&rewards, vals, &dones, last_values, n, gamma, lambda);
    histories.truncate(steps * HISTORY_DIM);
    priv_n.truncate(steps * pd);
    Ok(Rollout {
        histories,
        privileged: priv_n,
        privileged_raw: chunk.privileged[..steps * pd].to_vec(),
        actions: chunk.actions.clone(),
        log_probs: chunk.log_probs.clone(),
        values: vals.to_vec(),
        action_means: chunk.action_means.clone(),
        log_std: chunk.log_std.clone(),
        rewards,
        dones,
        returns,
        advantages,
    })
}

/// Concatenates chunk rollouts into one batch (rows are independent after GAE).
pub fn concat(parts: Vec<Rollout>) -> Rollout {
    let mut out = Rollout::default();
    for p in parts {
        if out.log_std.is_empty() {
            out.log_std = p.log_std.clone();
        }
        out.histories.extend(p.histories);
        out.privileged.extend(p.privileged);
        out.privileged_raw.extend(p.privileged_raw);
        out.actions.extend(p.actions);
        out.log_probs.extend(p.log_probs);
        out.values.extend(p.values);
        out.action_means.extend(p.action_means);
        out.rewards.extend(p.rewards);
        out.dones.extend(p.dones);
        out.returns.extend(p.returns);
        out.advantages.extend(p.advantages);
    }
    out
}

/// An episode summary as the metrics want it (term names from the simulator's order).
pub fn episode_end(s: &EpisodeSummary) -> EpisodeEnd {
    EpisodeEnd {
        env: s.env as usize,
        return_sum: s.return_sum,
        length_steps: s.length_steps as usize,
        timed_out: s.timed_out,
        // The wire carries time-out or not, not the kind of failure.
        end_reason: if s.timed_out { "time_out" } else { "failure" }.to_string(),
        term_sums: keyest_sim::rewards::TERM_NAMES
            .iter()
            .zip(&s.term_sums)
            .map(|(n, v)| (n.to_string(), *v))
            .collect(),
        rms_lin_vel_error_m_s: s.rms_lin_vel_error_m_s,
        terrain_level: s.terrain_level as usize,
        randomization_scale: s.randomization_scale,
        command_scale: s.command_scale,
    }
}

/// Zeroes the normalized privileged inputs beyond the paper's table (the robot's parameters
/// and the clean proprioception) in every row of `privileged_n` (`ppo.critic_sees_robot`).
/// Zero inputs leave their first-layer columns without gradient, so a critic widened with
/// zero columns keeps exactly the function of the narrower one.
pub fn hide_robot_from_critic(privileged_n: &mut [f32]) {
    for row in privileged_n.chunks_exact_mut(privileged::DIM) {
        row[privileged::DIM_PAPER..].fill(0.0);
    }
}
