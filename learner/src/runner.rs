//! The training loop: collect a rollout with the current policy, update with PPO, record
//! metrics, checkpoint.
//!
//! Histories: each env keeps its last 50 raw frames (oldest first); after an episode ends the
//! history is filled with the new episode's first frame. Normalizers are updated with every
//! frame and privileged state collected. Time-outs are bootstrapped rsl_rl's way, adding
//! γ·V(s_t) to the reward of the step that timed out.
//!
//! Checkpoints fall on iteration boundaries, where every episode is cut (as a time-out) and
//! the env and the runner's generator are reseeded from (seed, iteration): a run resumed from
//! a checkpoint then continues exactly as the uninterrupted run does.

use crate::checkpoint::{self, Checkpoint, CheckpointError};
use crate::config::TrainConfig;
use crate::curriculum::{Curricula, EndedEpisode};
use crate::env::{EpisodeEnd, TrainEnv};
use crate::metrics::{IterationInputs, IterationMetrics, EPISODE_WINDOW};
use crate::ppo::{self, Ppo};
use crate::storage::{gae, next_rows_of_block, Rollout};
use candle_core::{Device, Tensor};
use keyest_policy::history::gaussian_log_prob;
use keyest_policy::networks::HISTORY_DIM;
use keyest_policy::{ActorCritic, Histories, PolicyWeights, RunningNorm};
use keyest_proto::{frame, privileged, NUM_JOINTS};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

/// Seed of the runner's generator at `iteration`.
fn iteration_seed(seed: u64, iteration: usize) -> u64 {
    keyest_sim::vec_env::seed_for(seed ^ 0x005E_ED0F_1EA2, iteration)
}

/// What the policy says about the current state of every env.
struct Evaluation {
    /// Normalized histories, `n × 2450`.
    histories: Vec<f32>,
    /// Normalized privileged states, `n × 154`.
    privileged: Vec<f32>,
    /// Action means, `n × 12`.
    means: Vec<f32>,
    values: Vec<f32>,
}

pub struct Runner<E: TrainEnv> {
    pub cfg: TrainConfig,
    pub env: E,
    pub ppo: Ppo,
    pub frame_norm: RunningNorm,
    pub privileged_norm: RunningNorm,
    pub iteration: usize,
    pub metrics: Vec<IterationMetrics>,
    rng: Pcg64,
    histories: Histories,
    privileged_now: Vec<f32>,
    recent: VecDeque<EpisodeEnd>,
    policy_dt_s: f64,
    curricula: Curricula,
    /// The episodes that ended in the current iteration's rollout (`recent` is a capped
    /// window, so it cannot count them).
    ended: Vec<EndedEpisode>,
    /// The last iteration's rollout, kept so the next one reuses its buffers.
    rollout: Rollout,
}

impl<E: TrainEnv> Runner<E> {
    /// A fresh run.
    pub fn new(
        cfg: TrainConfig,
        env: E,
        device: &Device,
        policy_dt_s: f64,
    ) -> anyhow::Result<Self> {
        cfg.validate()?;
        let model = ActorCritic::new(cfg.variant, cfg.network.clone(), cfg.seed, device)?;
        let ppo = Ppo::new(model, cfg.ppo.clone())?;
        let curricula = Curricula::start(&cfg.randomization_curriculum, &cfg.command_curriculum);
        let mut r = Self {
            rng: Pcg64::seed_from_u64(iteration_seed(cfg.seed, 0)),
            cfg,
            env,
            ppo,
            frame_norm: RunningNorm::new(frame::DIM),
            privileged_norm: RunningNorm::new(privileged::DIM),
            iteration: 0,
            metrics: Vec::new(),
            histories: Histories::filled(&[]),
            privileged_now: Vec::new(),
            recent: VecDeque::new(),
            policy_dt_s,
            curricula,
            ended: Vec::new(),
            rollout: Rollout::default(),
        };
        r.apply_curricula();
        r.env.reset_all(iteration_seed(r.cfg.seed, 0))?;
        r.refill_histories();
        Ok(r)
    }

    /// Continues from a checkpoint directory.
    pub fn resume(
        cfg: TrainConfig,
        env: E,
        device: &Device,
        policy_dt_s: f64,
        dir: &Path,
    ) -> anyhow::Result<Self> {
        let ck = Checkpoint::load(dir, device, cfg.variant, &cfg.network)?;
        let mut r = Self::new(cfg, env, device, policy_dt_s)?;
        r.restore(ck)?;
        Ok(r)
    }

    fn restore(&mut self, ck: Checkpoint) -> anyhow::Result<()> {
        ck.restore_optimization(&mut self.ppo)?;
        self.frame_norm = ck.weights.frame_norm;
        self.privileged_norm = ck.weights.privileged_norm;
        self.iteration = ck.iteration;
        self.metrics = ck.metrics;
        self.env.set_terrain_levels(&ck.terrain_levels);
        self.curricula = Curricula {
            randomization: ck.randomization.clone(),
            commands: ck.commands.clone(),
        };
        self.apply_curricula();
        self.cut_episodes()?;
        Ok(())
    }

    /// Hands the curricula' scales to the envs (their next robots and commands).
    fn apply_curricula(&mut self) {
        let s = self.curricula.scales();
        self.env.set_randomization_scale(s.randomization);
        self.env.set_command_scale(s.commands);
    }

    /// Cuts every episode and reseeds (the checkpoint boundary).
    fn cut_episodes(&mut self) -> anyhow::Result<()> {
        self.env
            .reset_all(iteration_seed(self.cfg.seed, self.iteration))?;
        self.rng = Pcg64::seed_from_u64(iteration_seed(self.cfg.seed, self.iteration) ^ 1);
        self.refill_histories();
        Ok(())
    }

    fn refill_histories(&mut self) {
        self.histories = Histories::filled(&self.env.frames());
        self.privileged_now = self.env.privileged();
    }

    /// The current policy as a weights file.
    pub fn weights(&self) -> PolicyWeights {
        PolicyWeights {
            model: self.ppo.model.clone(),
            frame_norm: self.frame_norm.clone(),
            privileged_norm: self.privileged_norm.clone(),
            policy_version: self.iteration as u64,
            control: self.env.control_constants(),
        }
    }

    fn device(&self) -> Device {
        self.ppo.model.device.clone()
    }

    /// Policy outputs for the current histories.
    fn evaluate(&self) -> anyhow::Result<Evaluation> {
        let n = self.env.num_envs();
        let dev = self.device();
        let mut h = self.histories.as_slice().to_vec();
        self.frame_norm.normalize_in_place(&mut h);
        let mut p = self.privileged_now.clone();
        self.privileged_norm.normalize_in_place(&mut p);
        if !self.cfg.ppo.critic_sees_robot {
            crate::ingest::hide_robot_from_critic(&mut p);
        }
        let ht = Tensor::from_vec(h.clone(), (n, HISTORY_DIM), &dev)?;
        let pt = Tensor::from_vec(p.clone(), (n, privileged::DIM), &dev)?;
        let m = &self.ppo.model;
        let enc = m.encode(&ht)?;
        let tail = m.latent_and_estimates(&enc, None)?;
        let current = ht.narrow(1, HISTORY_DIM - frame::DIM, frame::DIM)?;
        let mean = m
            .action_mean(&current, tail.as_ref())?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let value = m.value(&current, &pt)?.to_vec1::<f32>()?;
        Ok(Evaluation {
            histories: h,
            privileged: p,
            means: mean,
            values: value,
        })
    }

    /// Collects one rollout.
    pub fn collect(&mut self) -> anyhow::Result<Rollout> {
        let mut r = Rollout::default();
        self.collect_into(&mut r)?;
        Ok(r)
    }

    /// Collects one rollout into `r`, replacing what it held and keeping its buffers.
    pub fn collect_into(&mut self, r: &mut Rollout) -> anyhow::Result<()> {
        let n = self.env.num_envs();
        let steps = self.cfg.ppo.steps_per_env;
        let gamma = self.cfg.ppo.gamma as f32;
        let reward_scale = self.cfg.ppo.reward_scale as f32;
        let log_std: Vec<f32> = self.ppo.model.log_std.as_tensor().to_vec1()?;
        let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
        r.clear();
        r.log_std.extend_from_slice(&log_std);
        r.histories.reserve(n * steps * HISTORY_DIM);
        for _ in 0..steps {
            let Evaluation {
                histories: h,
                privileged: p,
                means: mean,
                values: value,
            } = self.evaluate()?;
            let mut actions = vec![0.0f32; n * NUM_JOINTS];
            let mut log_probs = vec![0.0f32; n];
            let mut z = [0.0f32; NUM_JOINTS];
            for e in 0..n {
                for k in 0..NUM_JOINTS {
                    z[k] = ppo::standard_normal(&mut self.rng);
                    actions[e * NUM_JOINTS + k] = mean[e * NUM_JOINTS + k] + std[k] * z[k];
                }
                log_probs[e] = gaussian_log_prob(&z, &log_std);
            }
            r.privileged_raw.extend_from_slice(&self.privileged_now);
            let t = self.env.step(&actions)?;
            let mut rewards: Vec<f32> = t.rewards.iter().map(|r| r * reward_scale).collect();
            for e in 0..n {
                if t.truncated[e] {
                    rewards[e] += gamma * value[e];
                }
            }
            r.histories.extend_from_slice(&h);
            r.privileged.extend_from_slice(&p);
            r.actions.extend_from_slice(&actions);
            r.log_probs.extend_from_slice(&log_probs);
            r.values.extend_from_slice(&value);
            r.action_means.extend_from_slice(&mean);
            r.rewards.extend_from_slice(&rewards);
            r.dones
                .extend((0..n).map(|e| t.terminated[e] || t.truncated[e]));
            let restart: Vec<bool> = (0..n).map(|e| t.terminated[e] || t.truncated[e]).collect();
            self.histories.push(&t.frames, &restart);
            self.frame_norm.update(&t.frames);
            self.privileged_norm.update(&t.privileged);
            self.privileged_now = t.privileged;
            for ep in t.episodes {
                self.ended.push(EndedEpisode {
                    length_s: ep.length_steps as f64 * self.policy_dt_s,
                    rms_error_m_s: f64::from(ep.rms_lin_vel_error_m_s),
                    randomization_scale: ep.randomization_scale,
                    command_scale: ep.command_scale,
                });
                self.recent.push_back(ep);
                while self.recent.len() > EPISODE_WINDOW {
                    self.recent.pop_front();
                }
            }
        }
        let last_values = self.evaluate()?.values;
        let (adv, ret) = gae(
            &r.rewards,
            &r.values,
            &r.dones,
            &last_values,
            n,
            gamma,
            self.cfg.ppo.lambda as f32,
        );
        r.advantages = adv;
        r.returns = ret;
        r.next_rows = next_rows_of_block(&r.dones, n);
        Ok(())
    }

    /// One iteration: collect, update, metrics; checkpoint into `run_dir` when due.
    pub fn iterate(&mut self, run_dir: Option<&Path>) -> anyhow::Result<&IterationMetrics> {
        let t0 = Instant::now();
        self.ended.clear();
        let mut rollout = std::mem::take(&mut self.rollout);
        self.collect_into(&mut rollout)?;
        let t_collect = t0.elapsed().as_secs_f64();
        let scales_before = self.curricula.scales();
        let cfg = &self.cfg;
        if self.curricula.observe(
            &cfg.randomization_curriculum,
            &cfg.command_curriculum,
            &self.ended,
        ) {
            self.apply_curricula();
        }
        let t1 = Instant::now();
        self.ppo.set_frame_norm(&self.frame_norm);
        let stats = self.ppo.update(&rollout, &mut self.rng)?;
        let t_learn = t1.elapsed().as_secs_f64();
        let samples = rollout.len();
        self.rollout = rollout;
        self.iteration += 1;
        let levels = self.env.terrain_levels();
        let mut m = IterationMetrics::new(IterationInputs {
            iteration: self.iteration,
            episodes: self.ended.len(),
            recent: self.recent.make_contiguous(),
            policy_dt_s: self.policy_dt_s,
            terrain_levels: &levels,
            stats,
            samples,
            learning_epochs: self.cfg.ppo.learning_epochs,
            collect_s: t_collect,
            learn_s: t_learn,
        });
        m.randomization_scale = scales_before.randomization as f64;
        m.command_scale = scales_before.commands as f64;
        self.metrics.push(m);
        if self.iteration.is_multiple_of(self.cfg.checkpoint_every) {
            self.cut_episodes()?;
            if let Some(dir) = run_dir {
                self.save_checkpoint(&dir.join("checkpoints"))?;
            }
        }
        Ok(self.metrics.last().expect("just pushed"))
    }

    /// Writes a checkpoint of the current state under `dir` and points `latest` at it.
    pub fn save_checkpoint(&self, dir: &Path) -> Result<std::path::PathBuf, CheckpointError> {
        let (first_moment, second_moment) = self.ppo.optimizer.moments()?;
        let ck = Checkpoint {
            weights: self.weights(),
            first_moment,
            second_moment,
            adam_step: self.ppo.optimizer.step,
            learning_rate: self.ppo.learning_rate,
            iteration: self.iteration,
            terrain_levels: self.env.terrain_levels(),
            randomization: self.curricula.randomization.clone(),
            commands: self.curricula.commands.clone(),
            seed: self.cfg.seed,
            reward_scale: self.cfg.ppo.reward_scale,
            metrics: self.metrics.clone(),
        };
        checkpoint::save(dir, &ck)
    }
}
