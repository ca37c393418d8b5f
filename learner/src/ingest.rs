//! Trajectory ingestion: turns a worker's chunk into rollout rows the PPO update trains on.
//!
//! A chunk carries raw frames and privileged states; the learner rebuilds the 50-frame
//! histories with the same [`Histories`] rule the worker acted with, normalizes them with the
//! normalizer of the policy version that produced the chunk (the statistics the behaviour
//! policy saw, so the recorded log-probs stay the behaviour's), evaluates its current critic
//! on every state for GAE, and bootstraps time-outs rsl_rl's way (r + γ·V(s_t)).
//! Chunks are independent: GAE runs within each chunk, and the value after its last step
//! closes it. The learning rate's KL is read from the version the update starts from, not
//! from an older behaviour ([`chunk_rollout`]).

use crate::env::EpisodeEnd;
use crate::storage::{gae, next_rows_of_block, Rollout, NO_NEXT};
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

/// The actor's deterministic action means and log σ at `model` for normalized histories.
fn current_action_means(model: &ActorCritic, histories: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
    let rows = histories.len() / HISTORY_DIM;
    let h = Tensor::from_vec(histories.to_vec(), (rows, HISTORY_DIM), &model.device)?;
    let means = model.act_mean(&h)?.flatten_all()?.to_vec1()?;
    Ok((means, model.log_std.as_tensor().to_vec1()?))
}

/// The rows of one chunk, GAE done on its rewards × `ppo.reward_scale`. `frame_norm` /
/// `privileged_norm` are the behaviour version's statistics; `model` is the learner's
/// version `current_version`, which the update starts from.
///
/// The surrogate's ratio keeps the behaviour's log-probabilities (the off-policy correction),
/// but the KL that sets the learning rate is measured from `model`'s own action means when the
/// chunk came from an older version: from the behaviour's, it would count the previous
/// update's step as this one's and hold the rate at its floor (chunks one version old, as a
/// cluster's mostly are).
pub fn chunk_rollout(
    chunk: &TrajectoryChunk,
    model: &ActorCritic,
    current_version: u64,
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
    let (action_means, log_std) = if chunk.policy_version == current_version {
        (chunk.action_means.clone(), chunk.log_std.clone())
    } else {
        current_action_means(model, &histories)?
    };
    Ok(Rollout {
        histories,
        privileged: priv_n,
        privileged_raw: chunk.privileged[..steps * pd].to_vec(),
        actions: chunk.actions.clone(),
        log_probs: chunk.log_probs.clone(),
        values: vals.to_vec(),
        action_means,
        log_std,
        rewards,
        next_rows: next_rows_of_block(&dones, n, 0),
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
        let offset = out.len() as u32;
        out.next_rows.extend(p.next_rows.iter().map(|&j| {
            if j == NO_NEXT {
                NO_NEXT
            } else {
                j + offset
            }
        }));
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

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use keyest_policy::{NetworkConfig, Variant};
    use keyest_proto::wire::HISTORY_BEFORE;
    use keyest_proto::NUM_JOINTS;

    fn chunk(version: u64) -> TrajectoryChunk {
        let (n, t) = (2, 3);
        let ramp = |len: usize| (0..len).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect();
        TrajectoryChunk {
            worker_id: "w0".into(),
            sequence: 1,
            learner_session: 7,
            policy_version: version,
            num_envs: n,
            num_steps: t,
            // Recorded by the behaviour version: far from anything the current model outputs.
            log_std: vec![-5.0; NUM_JOINTS],
            history_before: ramp(n * HISTORY_BEFORE * frame::DIM),
            frames: ramp((t + 1) * n * frame::DIM),
            privileged: ramp((t + 1) * n * privileged::DIM),
            actions: ramp(t * n * NUM_JOINTS),
            action_means: vec![9.0; t * n * NUM_JOINTS],
            log_probs: ramp(t * n),
            rewards: ramp(t * n),
            terminated: vec![false; t * n],
            truncated: vec![false; t * n],
            episodes: Vec::new(),
        }
    }

    #[test]
    fn the_kl_reference_of_an_older_chunk_is_the_version_the_update_starts_from() {
        let dev = Device::Cpu;
        let model = ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), 3, &dev).unwrap();
        let (fnorm, pnorm) = (
            RunningNorm::new(frame::DIM),
            RunningNorm::new(privileged::DIM),
        );
        let ppo = crate::config::PpoConfig::default();
        let current = chunk_rollout(&chunk(5), &model, 5, &fnorm, &pnorm, &ppo).unwrap();
        // On-policy: the behaviour's own record.
        assert!(current.action_means.iter().all(|&m| m == 9.0));
        assert_eq!(current.log_std, vec![-5.0; NUM_JOINTS]);
        // One version old: the current model's means on the same histories, and its σ.
        let lagged = chunk_rollout(&chunk(4), &model, 5, &fnorm, &pnorm, &ppo).unwrap();
        let h = Tensor::from_vec(lagged.histories.clone(), (6, HISTORY_DIM), &dev).unwrap();
        let expect: Vec<f32> = model
            .act_mean(&h)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(lagged.action_means, expect);
        assert_eq!(
            lagged.log_std,
            model.log_std.as_tensor().to_vec1::<f32>().unwrap()
        );
        // What the surrogate's ratio reads stays the behaviour's.
        assert_eq!(lagged.log_probs, current.log_probs);
        assert_eq!(lagged.actions, current.actions);
    }
}
