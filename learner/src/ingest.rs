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
//! ([`append_chunk`]). The rows go into one [`Rollout`] the learner keeps across iterations.

use crate::env::EpisodeEnd;
use crate::storage::{gae, next_rows_of_block, Rollout, NO_NEXT};
use candle_core::{Result, Tensor};
use keyest_policy::history::gaussian_log_prob;
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{ActorCritic, Histories, RunningNorm};
use keyest_proto::wire::{EpisodeSummary, TrajectoryChunk};
use keyest_proto::{frame, privileged};

/// Values of the states whose current frames are `current_n` (normalized, `rows × 49`),
/// `privileged_n` normalized: the critic reads the current frame, not the history.
fn values(model: &ActorCritic, current_n: Vec<f32>, privileged_n: &[f32]) -> Result<Vec<f32>> {
    let rows = privileged_n.len() / privileged::DIM;
    let p = Tensor::from_slice(privileged_n, (rows, privileged::DIM), &model.device)?;
    let current = Tensor::from_vec(current_n, (rows, frame::DIM), &model.device)?;
    model.value(&current, &p)?.to_vec1()
}

/// The actor's deterministic action means at `model` for normalized histories (`rows × 2450`).
fn current_action_means(model: &ActorCritic, histories_n: &[f32]) -> Result<Vec<f32>> {
    let rows = histories_n.len() / HISTORY_DIM;
    let h = Tensor::from_slice(histories_n, (rows, HISTORY_DIM), &model.device)?;
    model.act_mean(&h)?.flatten_all()?.to_vec1()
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

/// Appends the rows of one chunk to `out` (GAE done on its rewards × `ppo.reward_scale`) and
/// returns the chunk's KL(behaviour ‖ `model`) summed over its rows. `frame_norm` /
/// `privileged_norm` are the behaviour version's statistics; `model` is the version the update
/// starts from, and `acted_by_model` says the chunk was acted by that same version.
///
/// The update is decoupled PPO (Hilton et al. 2021, "Batch size-invariance for policy
/// optimization"): its ratio is clipped about `model`, the proximal policy (the rows'
/// `log_probs` and `action_means` are `model`'s for the recorded actions), and the behaviour's
/// distance from it enters as an importance weight π_prox/π_behaviour on the advantage,
/// truncated at 1 as IMPALA's V-trace does. Clipped about the behaviour instead, a chunk one
/// version old (as a cluster's are) pulls the update back toward the version that acted: the
/// versions' KL then grew 0.03 → 0.13 in eight iterations with the rate held at its floor.
/// A chunk acted by `model` itself is its own proximal policy: its recorded means and
/// log-probs are kept and its weights are 1, without running the actor again.
///
/// `out` keeps its allocations from one iteration to the next ([`Rollout::clear`]): at the
/// paper's batch its histories alone are 1.9 GB, which a fresh buffer pays for in page faults.
pub fn append_chunk(
    out: &mut Rollout,
    chunk: &TrajectoryChunk,
    model: &ActorCritic,
    acted_by_model: bool,
    frame_norm: &RunningNorm,
    privileged_norm: &RunningNorm,
    ppo: &crate::config::PpoConfig,
) -> Result<f64> {
    let (gamma, lambda) = (ppo.gamma as f32, ppo.lambda as f32);
    let n = chunk.num_envs;
    let t_len = chunk.num_steps;
    let steps = t_len * n;
    let fd = frame::DIM;
    let pd = privileged::DIM;
    // Histories of rows 0..T, normalized in place (the value after the last step needs only
    // its current frame).
    let first = out.histories.len();
    out.histories.reserve(steps * HISTORY_DIM);
    let mut hist = Histories::from_parts(&chunk.history_before, &chunk.frames[..n * fd]);
    for t in 0..t_len {
        if t > 0 {
            let restart: Vec<bool> = (0..n)
                .map(|e| chunk.terminated[(t - 1) * n + e] || chunk.truncated[(t - 1) * n + e])
                .collect();
            hist.push(&chunk.frames[t * n * fd..(t + 1) * n * fd], &restart);
        }
        out.histories.extend_from_slice(hist.as_slice());
    }
    frame_norm.normalize_in_place(&mut out.histories[first..]);
    // The critic on rows 0..=T (the last closes GAE).
    let mut current_n = chunk.frames[..(t_len + 1) * n * fd].to_vec();
    frame_norm.normalize_in_place(&mut current_n);
    let mut priv_n = chunk.privileged[..(t_len + 1) * n * pd].to_vec();
    privileged_norm.normalize_in_place(&mut priv_n);
    if !ppo.critic_sees_robot {
        hide_robot_from_critic(&mut priv_n);
    }
    let all_values = values(model, current_n, &priv_n)?;
    let vals = &all_values[..steps];
    let last_values = &all_values[steps..];
    let rewards: Vec<f32> = chunk.rewards[..steps]
        .iter()
        .zip(&chunk.truncated)
        .zip(vals)
        .map(|((r, &truncated), v)| {
            let r = r * ppo.reward_scale as f32;
            if truncated {
                r + gamma * v
            } else {
                r
            }
        })
        .collect();
    let dones: Vec<bool> = (0..steps)
        .map(|i| chunk.terminated[i] || chunk.truncated[i])
        .collect();
    let (advantages, returns) = gae(&rewards, vals, &dones, last_values, n, gamma, lambda);
    let log_std: Vec<f32> = model.log_std.as_tensor().to_vec1()?;
    let joints = log_std.len().max(1);
    let behaviour_kl = if acted_by_model {
        // Spot-checked on its first step's rows (1/T of the actor's cost): the chunk's KL
        // from them, so a worker acting with other weights still shows in the metric.
        let check = n.min(steps);
        let means =
            current_action_means(model, &out.histories[first..first + check * HISTORY_DIM])?;
        let kl = kl_sum(
            &chunk.action_means[..check * joints],
            &chunk.log_std,
            &means,
            &log_std,
        );
        out.action_means
            .extend_from_slice(&chunk.action_means[..steps * joints]);
        out.log_probs.extend_from_slice(&chunk.log_probs[..steps]);
        out.importance_weights
            .extend(std::iter::repeat_n(1.0, steps));
        kl * steps as f64 / check.max(1) as f64
    } else {
        let action_means = current_action_means(model, &out.histories[first..])?;
        let mut z = vec![0.0f32; joints];
        for ((a, m), behaviour) in chunk
            .actions
            .chunks(joints)
            .zip(action_means.chunks(joints))
            .zip(&chunk.log_probs)
        {
            for k in 0..joints {
                z[k] = (a[k] - m[k]) / log_std[k].exp();
            }
            let prox = gaussian_log_prob(&z, &log_std);
            out.log_probs.push(prox);
            out.importance_weights
                .push((prox - behaviour).exp().min(1.0));
        }
        let kl = kl_sum(&chunk.action_means, &chunk.log_std, &action_means, &log_std);
        out.action_means.extend(action_means);
        kl
    };
    let offset = first / HISTORY_DIM;
    out.next_rows
        .extend(next_rows_of_block(&dones, n).into_iter().map(|j| {
            if j == NO_NEXT {
                NO_NEXT
            } else {
                j + offset as u32
            }
        }));
    out.privileged.extend_from_slice(&priv_n[..steps * pd]);
    out.privileged_raw
        .extend_from_slice(&chunk.privileged[..steps * pd]);
    out.actions
        .extend_from_slice(&chunk.actions[..steps * joints]);
    out.values.extend_from_slice(vals);
    out.rewards.extend(rewards);
    out.dones.extend(dones);
    out.returns.extend(returns);
    out.advantages.extend(advantages);
    out.log_std = log_std;
    Ok(behaviour_kl)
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
        let mut r = Rollout::default();
        let behaviour_kl = append_chunk(&mut r, &c, &model, false, &fnorm, &pnorm, &ppo).unwrap();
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

    #[test]
    fn a_chunk_acted_by_the_model_keeps_its_record_and_appends_after_the_last() {
        let dev = Device::Cpu;
        let model = ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), 3, &dev).unwrap();
        let (fnorm, pnorm) = (
            RunningNorm::new(frame::DIM),
            RunningNorm::new(privileged::DIM),
        );
        let ppo = crate::config::PpoConfig::default();
        // As the model acted: its own means and σ, and log-probs of the actions under them.
        let mut own = chunk();
        let log_std = model.log_std.as_tensor().to_vec1::<f32>().unwrap();
        let mut probe = Rollout::default();
        append_chunk(&mut probe, &own, &model, false, &fnorm, &pnorm, &ppo).unwrap();
        own.action_means = probe.action_means.clone();
        own.log_std = log_std.clone();
        own.log_probs = probe.log_probs.clone();
        // Appended after an older chunk's rows: its own rows keep the record, weight 1.
        let mut r = Rollout::default();
        append_chunk(&mut r, &chunk(), &model, false, &fnorm, &pnorm, &ppo).unwrap();
        let kl = append_chunk(&mut r, &own, &model, true, &fnorm, &pnorm, &ppo).unwrap();
        assert_eq!(r.len(), 12);
        assert_eq!(r.histories.len(), 12 * HISTORY_DIM);
        assert_eq!(&r.histories[6 * HISTORY_DIM..], probe.histories.as_slice());
        assert_eq!(
            &r.action_means[6 * NUM_JOINTS..],
            own.action_means.as_slice()
        );
        assert_eq!(&r.log_probs[6..], own.log_probs.as_slice());
        assert!(r.importance_weights[6..].iter().all(|&w| w == 1.0));
        assert_eq!(
            &r.values[6..],
            probe.values.as_slice(),
            "the critic on the current frames"
        );
        assert_eq!(&r.advantages[6..], probe.advantages.as_slice());
        assert!(kl.abs() < 1e-9, "its spot check finds the model: {kl}");
        // Next rows point within each chunk's own block.
        assert_eq!(r.next_rows[..6], probe.next_rows[..]);
        let shifted: Vec<u32> = probe
            .next_rows
            .iter()
            .map(|&j| if j == NO_NEXT { NO_NEXT } else { j + 6 })
            .collect();
        assert_eq!(r.next_rows[6..], shifted[..]);
        // A worker claiming the model's version while acting otherwise shows in the KL.
        let mut liar = own.clone();
        liar.action_means = vec![9.0; liar.action_means.len()];
        let mut r2 = Rollout::default();
        let kl = append_chunk(&mut r2, &liar, &model, true, &fnorm, &pnorm, &ppo).unwrap();
        assert!(kl > 6.0, "{kl}");
    }
}
