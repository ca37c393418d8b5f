//! Trajectory ingestion: turns a worker's chunk into rollout rows the PPO update trains on.
//!
//! A chunk carries raw frames and privileged states; the learner rebuilds the 50-frame
//! histories with the same [`Histories`] rule the worker acted with, normalizes them with the
//! normalizer of the policy version that produced the chunk (the statistics the behaviour
//! policy saw, so the recorded log-probs stay the behaviour's), evaluates its current critic
//! on every state for GAE, and bootstraps time-outs rsl_rl's way (r + γ·V(s_t)).
//! Chunks are independent: GAE runs within each chunk, and the value after its last step
//! closes it. The update is decoupled PPO: its ratio and the learning rate's KL are taken
//! about the version the update starts from, the behaviour an importance weight
//! ([`chunk_rollout`]).

use crate::env::EpisodeEnd;
use crate::storage::{gae, next_rows_of_block, Rollout, NO_NEXT};
use candle_core::{Result, Tensor};
use keyest_policy::history::gaussian_log_prob;
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{ActorCritic, Histories, RunningNorm};
use keyest_proto::wire::{EpisodeSummary, TrajectoryChunk};
use keyest_proto::{frame, privileged};

/// Values of the states of `h` (normalized histories, `rows × 2450`), `privileged_n` normalized.
fn values(model: &ActorCritic, h: &Tensor, privileged_n: &[f32]) -> Result<Vec<f32>> {
    let rows = privileged_n.len() / privileged::DIM;
    let p = Tensor::from_slice(privileged_n, (rows, privileged::DIM), &model.device)?;
    let current = h.narrow(1, HISTORY_DIM - frame::DIM, frame::DIM)?;
    model.value(&current, &p)?.to_vec1()
}

/// The actor's deterministic action means and log σ at `model` for `h`'s histories.
fn current_action_means(model: &ActorCritic, h: &Tensor) -> Result<(Vec<f32>, Vec<f32>)> {
    let means = model.act_mean(h)?.flatten_all()?.to_vec1()?;
    Ok((means, model.log_std.as_tensor().to_vec1()?))
}

/// KL(recorded ‖ reference) of diagonal Gaussians, summed over the rows.
fn kl_sum(means: &[f32], log_std: &[f32], ref_means: &[f32], ref_log_std: &[f32]) -> f64 {
    let j = log_std.len().max(1);
    means
        .chunks(j)
        .zip(ref_means.chunks(j))
        .map(|(m0, m1)| {
            let mut s = 0.0f64;
            for k in 0..j {
                let (ls0, ls1) = (f64::from(log_std[k]), f64::from(ref_log_std[k]));
                let d = f64::from(m0[k] - m1[k]);
                s += (d * d + (2.0 * ls0).exp()) / (2.0 * (2.0 * ls1).exp()) + ls1 - ls0 - 0.5;
            }
            s
        })
        .sum()
}

/// The rows of one chunk, GAE done on its rewards × `ppo.reward_scale`, and the chunk's
/// KL(behaviour ‖ `model`) summed over its rows. `frame_norm` / `privileged_norm` are the
/// behaviour version's statistics; `model` is the version the update starts from.
///
/// The update is decoupled PPO (Hilton et al. 2021, "Batch size-invariance for policy
/// optimization"): its ratio is clipped about `model`, the proximal policy (the rows'
/// `log_probs` and `action_means` are `model`'s for the recorded actions), and the behaviour's
/// distance from it enters as an importance weight π_prox/π_behaviour on the advantage,
/// truncated at 1 as IMPALA's V-trace does. Clipped about the behaviour instead, a chunk one
/// version old (as a cluster's are) pulls the update back toward the version that acted: the
/// versions' KL then grew 0.03 → 0.13 in eight iterations with the rate held at its floor.
pub fn chunk_rollout(
    chunk: &TrajectoryChunk,
    model: &ActorCritic,
    frame_norm: &RunningNorm,
    privileged_norm: &RunningNorm,
    ppo: &crate::config::PpoConfig,
) -> Result<(Rollout, f64)> {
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
    // One tensor of the histories (rows 0..=T) for the critic and the actor.
    let rows = histories.len() / HISTORY_DIM;
    let h = Tensor::from_slice(&histories, (rows, HISTORY_DIM), &model.device)?;
    let all_values = values(model, &h, &priv_n)?;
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
    let (action_means, log_std) = current_action_means(model, &h.narrow(0, 0, steps)?)?;
    let behaviour_kl = kl_sum(&chunk.action_means, &chunk.log_std, &action_means, &log_std);
    let joints = log_std.len().max(1);
    let mut z = vec![0.0f32; joints];
    let log_probs: Vec<f32> = chunk
        .actions
        .chunks(joints)
        .zip(action_means.chunks(joints))
        .map(|(a, m)| {
            for k in 0..joints {
                z[k] = (a[k] - m[k]) / log_std[k].exp();
            }
            gaussian_log_prob(&z, &log_std)
        })
        .collect();
    let importance_weights = log_probs
        .iter()
        .zip(&chunk.log_probs)
        .map(|(prox, behaviour)| (prox - behaviour).exp().min(1.0))
        .collect();
    let rollout = Rollout {
        histories,
        privileged: priv_n,
        privileged_raw: chunk.privileged[..steps * pd].to_vec(),
        actions: chunk.actions.clone(),
        log_probs,
        importance_weights,
        values: vals.to_vec(),
        action_means,
        log_std,
        rewards,
        next_rows: next_rows_of_block(&dones, n),
        dones,
        returns,
        advantages,
    };
    Ok((rollout, behaviour_kl))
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
        out.importance_weights.extend(p.importance_weights);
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

    fn chunk() -> TrajectoryChunk {
        let (n, t) = (2, 3);
        let ramp = |len: usize| (0..len).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect();
        TrajectoryChunk {
            worker_id: "w0".into(),
            sequence: 1,
            learner_session: 7,
            policy_version: 4,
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
    fn a_chunk_is_trained_about_the_version_the_update_starts_from() {
        let dev = Device::Cpu;
        let model = ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), 3, &dev).unwrap();
        let fnorm = RunningNorm::new(frame::DIM);
        let pnorm = RunningNorm::new(privileged::DIM);
        let ppo = crate::config::PpoConfig::default();
        let c = chunk();
        let (r, behaviour_kl) = chunk_rollout(&c, &model, &fnorm, &pnorm, &ppo).unwrap();
        // The model's means on the same histories, and its σ, not the recorded ones.
        let h = Tensor::from_vec(r.histories.clone(), (6, HISTORY_DIM), &dev).unwrap();
        let expect: Vec<f32> = model
            .act_mean(&h)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(r.action_means, expect);
        let log_std = model.log_std.as_tensor().to_vec1::<f32>().unwrap();
        assert_eq!(r.log_std, log_std);
        // The ratio is the proximal policy's: the model's log-density of the recorded actions;
        // the behaviour's record enters as the importance weight, truncated at 1.
        assert_eq!(r.actions, c.actions);
        for (i, a) in c.actions.chunks(NUM_JOINTS).enumerate() {
            let m = &expect[i * NUM_JOINTS..(i + 1) * NUM_JOINTS];
            let z: Vec<f32> = (0..NUM_JOINTS)
                .map(|k| (a[k] - m[k]) / log_std[k].exp())
                .collect();
            let prox = gaussian_log_prob(&z, &log_std);
            assert!(
                (r.log_probs[i] - prox).abs() < 1e-4,
                "{} {prox}",
                r.log_probs[i]
            );
            let w = (prox - c.log_probs[i]).exp().min(1.0);
            assert!((r.importance_weights[i] - w).abs() < 1e-6);
        }
        assert!(r.importance_weights.iter().all(|w| (0.0..=1.0).contains(w)));
        // The behaviour's distance from it: far (means 9, σ e⁻⁵), and 0 from itself.
        let own = kl_sum(&expect, &log_std, &expect, &log_std);
        assert!(own.abs() < 1e-9, "{own}");
        let far = kl_sum(&c.action_means, &c.log_std, &expect, &log_std);
        assert!(far > 6.0 * 12.0, "{far}");
        assert!(
            (behaviour_kl - far).abs() < 1e-9 * far,
            "{behaviour_kl} {far}"
        );
    }
}
