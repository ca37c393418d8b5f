//! One chunk of experience: `T` steps of the vectorized env under the held policy, sampled
//! actions `a = μ + σ·z` with their behaviour log-probs, recorded in the chunk layout of
//! `keyest_proto::wire::TrajectoryChunk`. Episodes run across chunks (the envs auto-reset);
//! each chunk carries the 49 frames before it so the learner rebuilds the same histories.

use crate::config::WorkerConfig;
use keyest_policy::history::gaussian_log_prob;
use keyest_policy::{Histories, Policy, PolicyWeights};
use keyest_proto::wire::{CurriculumScales, EpisodeSummary, TrajectoryChunk};
use keyest_proto::NUM_JOINTS;
use keyest_sim::VecEnv;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;
use std::time::Instant;

pub struct Collector {
    env: VecEnv,
    histories: Histories,
    privileged_now: Vec<f32>,
    policy: Option<Policy>,
    learner_session: u64,
    rng: Pcg64,
    sequence: u64,
    steps: usize,
    /// The envs' base seed (a restart before the first chunk draws them again from it).
    env_seed: u64,
    /// Samples per second of the last chunk (simulation and inference).
    pub last_samples_per_s: f64,
    /// Wall time of the last chunk, and the part of it spent in batched inference, s.
    pub last_chunk_s: f64,
    pub last_inference_s: f64,
}

impl Collector {
    pub fn new(env: VecEnv, cfg: &WorkerConfig) -> Self {
        let histories = Histories::filled(&env.frames());
        let privileged_now = env.privileged();
        let id_hash = cfg
            .worker_id
            .bytes()
            .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
            });
        Self {
            env,
            histories,
            privileged_now,
            policy: None,
            learner_session: 0,
            rng: Pcg64::seed_from_u64(cfg.seed ^ id_hash),
            sequence: 0,
            steps: cfg.steps_per_chunk,
            env_seed: cfg.seed,
            last_samples_per_s: 0.0,
            last_chunk_s: 0.0,
            last_inference_s: 0.0,
        }
    }

    /// Swaps in new weights (between chunks; episodes carry on).
    pub fn set_policy(&mut self, weights: PolicyWeights, learner_session: u64) {
        self.policy = Some(Policy::new(weights));
        self.learner_session = learner_session;
    }

    /// Draws each env's next robot and command at the learner's curricula. Before the first
    /// chunk every env starts over at them: its first episode was drawn at the full ranges
    /// when the worker built it, before it knew the run's scales.
    pub fn set_curriculum(&mut self, s: CurriculumScales) -> Result<(), keyest_sim::env::EnvError> {
        let changed = self.env.randomization_scale() != s.randomization
            || self.env.command_scale() != s.commands;
        self.env.set_randomization_scale(s.randomization);
        self.env.set_command_scale(s.commands);
        if changed && self.sequence == 0 {
            for (i, e) in self.env.envs_mut().iter_mut().enumerate() {
                e.reseed_and_reset(keyest_sim::vec_env::seed_for(self.env_seed, i))?;
                e.stagger_episode_clock();
            }
            self.histories = Histories::filled(&self.env.frames());
            self.privileged_now = self.env.privileged();
        }
        Ok(())
    }

    pub fn policy_version(&self) -> Option<u64> {
        self.policy.as_ref().map(|p| p.weights.policy_version)
    }

    /// Collects one chunk with the held policy.
    pub fn collect_chunk(&mut self, worker_id: &str) -> anyhow::Result<TrajectoryChunk> {
        let policy = self
            .policy
            .as_ref()
            .ok_or_else(|| anyhow::anyhow!("no weights held yet"))?;
        let started = Instant::now();
        let n = self.env.len();
        let t_len = self.steps;
        let log_std: Vec<f32> = policy.weights.model.log_std.as_tensor().to_vec1()?;
        let history_before = self.histories.before();
        let mut frames = self.env.frames();
        let mut privileged = self.privileged_now.clone();
        frames.reserve(t_len * frames.len());
        privileged.reserve(t_len * privileged.len());
        let mut actions = Vec::with_capacity(t_len * n * NUM_JOINTS);
        let mut action_means = Vec::with_capacity(t_len * n * NUM_JOINTS);
        let mut log_probs = Vec::with_capacity(t_len * n);
        let mut rewards = Vec::with_capacity(t_len * n);
        let mut terminated = Vec::with_capacity(t_len * n);
        let mut truncated = Vec::with_capacity(t_len * n);
        let mut episodes = Vec::new();
        let mut inference_s = 0.0;
        for _ in 0..t_len {
            let t_infer = Instant::now();
            let means = policy.act_mean_batch(self.histories.as_slice())?;
            inference_s += t_infer.elapsed().as_secs_f64();
            let step_actions = sample_actions(&mut self.rng, &means, &log_std, &mut log_probs);
            let s = self.env.step(&step_actions)?;
            let restart: Vec<bool> = (0..n).map(|e| s.terminated[e] || s.truncated[e]).collect();
            self.histories.push(&s.frames, &restart);
            frames.extend_from_slice(&s.frames);
            privileged.extend_from_slice(&s.privileged);
            actions.extend_from_slice(&step_actions);
            action_means.extend_from_slice(&means);
            rewards.extend_from_slice(&s.rewards);
            terminated.extend_from_slice(&s.terminated);
            truncated.extend_from_slice(&s.truncated);
            // A staggered first episode ended early by design: the learner's statistics and
            // curricula judge whole episodes (its steps are in the chunk all the same).
            episodes.extend(
                (s.episodes.into_iter())
                    .filter(|(_, e)| !e.staggered)
                    .map(|(env, info)| summary(env, &info)),
            );
            self.privileged_now = s.privileged;
        }
        self.last_chunk_s = started.elapsed().as_secs_f64();
        self.last_inference_s = inference_s;
        self.last_samples_per_s = (n * t_len) as f64 / self.last_chunk_s.max(1e-9);
        let chunk = TrajectoryChunk {
            worker_id: worker_id.to_string(),
            sequence: self.sequence,
            learner_session: self.learner_session,
            policy_version: policy.weights.policy_version,
            num_envs: n,
            num_steps: t_len,
            log_std,
            history_before,
            frames,
            privileged,
            actions,
            action_means,
            log_probs,
            rewards,
            terminated,
            truncated,
            episodes,
        };
        self.sequence += 1;
        Ok(chunk)
    }
}

/// Actions drawn around `means` (`n × 12`) with the policy's std, one standard normal per
/// env and joint in that order; each env's log-probability appended to `log_probs`.
fn sample_actions(
    rng: &mut impl Rng,
    means: &[f32],
    log_std: &[f32],
    log_probs: &mut Vec<f32>,
) -> Vec<f32> {
    let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
    let mut z = [0.0f32; NUM_JOINTS];
    let mut actions = vec![0.0f32; means.len()];
    for (e, mean) in means.chunks_exact(NUM_JOINTS).enumerate() {
        for k in 0..NUM_JOINTS {
            z[k] = rng.sample(StandardNormal);
            actions[e * NUM_JOINTS + k] = mean[k] + std[k] * z[k];
        }
        log_probs.push(gaussian_log_prob(&z, log_std));
    }
    actions
}

/// The wire summary of one finished episode of env `env`.
fn summary(env: usize, info: &keyest_sim::EpisodeInfo) -> EpisodeSummary {
    EpisodeSummary {
        env: env as u32,
        return_sum: info.return_sum,
        length_steps: info.length_steps as u32,
        timed_out: info.reason.is_truncation(),
        rms_lin_vel_error_m_s: info.rms_lin_vel_error_m_s,
        terrain_level: info.terrain_level as u32,
        randomization_scale: info.randomization_scale,
        command_scale: info.command_scale,
        term_sums: info.term_sums.to_vec(),
    }
}
