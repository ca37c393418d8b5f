//! Every learning hyperparameter, named, with its default and its source.
//!
//! Sources: "paper" = the paper's Appendix table II; "lab" = a lab configuration of Wukong-IV
//! quoted in docs/robot.md; "rsl_rl" = the convention of the rsl_rl PPO the paper's code base uses.

use keyest_policy::{NetworkConfig, Variant};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Why a training configuration was refused (the simulator's config error: same loading,
/// same messages).
pub use keyest_config::ConfigError as TrainConfigError;

pub use crate::curriculum::{CommandCurriculumConfig, RandomizationCurriculumConfig};

/// PPO and the estimation losses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Parallel environments (paper: 4096; CPU preset: 64).
    pub num_envs: usize,
    /// Policy steps per environment per iteration (lab: 48).
    pub steps_per_env: usize,
    /// Passes over each batch (paper: 4).
    pub learning_epochs: usize,
    /// Mini-batches per pass (paper: 4).
    pub mini_batches: usize,
    /// Initial learning rate, adapted on KL (paper: 5e-4).
    pub learning_rate: f64,
    /// Learning-rate bounds of the KL adaptation (rsl_rl: 1e-5, 1e-2).
    pub learning_rate_min: f64,
    pub learning_rate_max: f64,
    /// Target KL of the adaptive schedule (lab: 0.01).
    pub desired_kl: f64,
    /// Adapt the learning rate on KL (paper, rsl_rl's "adaptive"); false keeps it at
    /// `learning_rate` (rsl_rl's "fixed"), PPO's ratio clip alone bounding each update.
    pub adaptive_learning_rate: bool,
    /// The encoder's and decoder's learning rate as a fraction of the actor's (1: one rate, as
    /// the paper). The encoder's 2,450-input first layer holds 80 % of the CPU preset's
    /// parameters, and under Adam's per-parameter steps it moves the estimates, hence the
    /// actions, faster than the backbone does (docs/learning.md).
    pub encoder_learning_rate_scale: f64,
    /// Discount (paper: 0.996).
    pub gamma: f64,
    /// GAE λ (paper: 0.95).
    pub lambda: f64,
    /// Surrogate clip ε, also the value clip (lab: 0.2).
    pub clip_param: f64,
    /// Value loss coefficient (lab: 1.0, clipped).
    pub value_loss_coef: f64,
    /// Clip the value update to ±`clip_param` around the behaviour values (lab and rsl_rl:
    /// true). With the paper's unscaled rewards the values run to ~100, so the clip lets the
    /// critic move only 0.2 per iteration (docs/learning.md measures both).
    pub clip_value_loss: bool,
    /// A fixed learning rate for the critic alone; `None` (rsl_rl, the paper) moves the critic
    /// with the actor's KL-adaptive rate. The KL schedule measures the actor only, and on the
    /// CPU preset it sits at its 1e-5 floor, where the critic barely learns (docs/learning.md).
    pub critic_learning_rate: Option<f64>,
    /// Stop the policy gradient at the encoder's outputs (ê, z): the encoder then learns from
    /// the estimation, reconstruction and VAE losses only. The paper trains end to end
    /// (false); docs/learning.md measures both.
    pub detach_estimates_from_policy: bool,
    /// Entropy bonus (lab: 0).
    pub entropy_coef: f64,
    /// Gradient-norm clip (lab: 0.5).
    pub max_grad_norm: f64,
    /// Rewards are multiplied by this before the returns and the critic see them (1: the
    /// paper's rewards as they are, ~1.1 a step, returns ~100–275; legged_gym multiplies by
    /// the policy's dt, 0.01 here). The gradient clip, the value clip and the value loss's
    /// weight against the surrogate all act in these units. Episode returns in the metrics
    /// stay unscaled. A resumed run whose checkpoint used another factor rescales its critic's
    /// output layer, so its value function carries over.
    pub reward_scale: f64,
    /// The critic's privileged input holds the robot's randomized parameters and this step's
    /// clean, undelayed proprioception (humanoid-gym's critic sees the same kind of terms).
    /// `false` zeroes those inputs after normalization: the critic of the paper's table,
    /// blind to the robot it judges, kept to measure the difference (docs/learning.md).
    pub critic_sees_robot: bool,
    /// Adam β₁, β₂, ε (PyTorch defaults, as rsl_rl).
    pub adam_betas: [f64; 2],
    pub adam_eps: f64,
    /// Estimation loss coefficients (paper): velocity 1, heightmap 0.5, body height 2.
    pub base_lin_vel_coef: f64,
    pub foot_heightmap_coef: f64,
    pub base_height_coef: f64,
    /// Reconstruction ("prediction") loss coefficient (paper: 2).
    pub reconstruction_coef: f64,
    /// VAE KL weight β (paper: 50), in the units `vae_kl_weighting` gives it.
    pub vae_beta: f64,
    /// What β multiplies (docs/learning/recipe-faults.md, "The VAE's reductions").
    pub vae_kl_weighting: VaeKlWeighting,
    /// What the decoder reconstructs from (z, ê) (paper: "the current proprioception").
    pub reconstruction_target: ReconstructionTarget,
    /// Weight of the mirror loss: the mean over a mini-batch of ‖μ(h) − M μ(M h)‖², the
    /// policy's action mean against the mirror image of its mean on the mirrored history
    /// (`keyest_proto::mirror`; the mirrored side's gradient stopped). Symmetry losses of this
    /// kind are Mittal et al. 2024's and Yu et al. 2018's; the paper has none: 0 (off) by
    /// default. Needs the gradients by hand (the CPU).
    pub symmetry_coef: f64,
}

/// The decoder's target.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReconstructionTarget {
    /// o_t, the proprioception of the newest frame (the paper's caption). The backbone sees o_t
    /// itself, so a latent that carries the robot is not needed for this loss.
    #[default]
    Current,
    /// o_{t+1}, the next policy step's proprioception (the paper's text: the auto-encoder
    /// "predictively reconstructs"; DreamWaQ's target), which depends on the payload, motor
    /// strength and CoM that the history alone reveals. Rows whose episode ends at t, and each
    /// rollout's last step, have no next frame and are left out of the loss.
    Next,
}

/// How the VAE's KL is reduced before β weighs it against the reconstruction (a mean over
/// the 42 observation dimensions in every case).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VaeKlWeighting {
    /// The paper's β read as a β-VAE's: the KL a mean over the latent dimensions against a
    /// reconstruction summed over the observation's. With this code's mean reconstruction
    /// (its weight against the surrogate kept) the summed KL is weighted by
    /// β / (latent_dim × 42): the paper's 50 is 0.074 on the summed KL.
    Paper,
    /// β times the KL summed over the latent dimensions (the weighting policies before this
    /// field were trained with: β = 50 there holds the latent at its prior).
    SumOverLatent,
}

impl PpoConfig {
    /// The weight on the latent-summed KL that `vae_beta` and `vae_kl_weighting` mean.
    pub fn kl_weight(&self, latent_dim: usize) -> f64 {
        match self.vae_kl_weighting {
            VaeKlWeighting::SumOverLatent => self.vae_beta,
            VaeKlWeighting::Paper => {
                self.vae_beta / (latent_dim.max(1) * keyest_proto::obs::DIM) as f64
            }
        }
    }
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            num_envs: 4096,
            steps_per_env: 48,
            learning_epochs: 4,
            mini_batches: 4,
            learning_rate: 5e-4,
            learning_rate_min: 1e-5,
            learning_rate_max: 1e-2,
            desired_kl: 0.01,
            adaptive_learning_rate: true,
            encoder_learning_rate_scale: 1.0,
            gamma: 0.996,
            lambda: 0.95,
            clip_param: 0.2,
            value_loss_coef: 1.0,
            clip_value_loss: true,
            critic_learning_rate: None,
            detach_estimates_from_policy: false,
            entropy_coef: 0.0,
            max_grad_norm: 0.5,
            reward_scale: 1.0,
            critic_sees_robot: true,
            adam_betas: [0.9, 0.999],
            adam_eps: 1e-8,
            base_lin_vel_coef: 1.0,
            foot_heightmap_coef: 0.5,
            base_height_coef: 2.0,
            reconstruction_coef: 2.0,
            vae_beta: 50.0,
            vae_kl_weighting: VaeKlWeighting::Paper,
            reconstruction_target: ReconstructionTarget::Current,
            symmetry_coef: 0.0,
        }
    }
}

/// The preset a run starts from.
/// Where the learner's networks and PPO update run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ComputeDevice {
    /// The CPU, with the update differentiated by hand (`backprop`): the default, and what CI
    /// and every figure in docs use.
    #[default]
    Cpu,
    /// The first CUDA GPU, with candle's autograd: a build with the `cuda` feature
    /// (`cargo build --release -p keyest --features cuda`).
    Cuda,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The paper's sizes (wants a GPU learner).
    Paper,
    /// Small networks and 64 envs: learns on a 2-core CPU.
    Cpu,
}

/// A training run: variant, networks, PPO, schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub variant: Variant,
    pub network: NetworkConfig,
    pub ppo: PpoConfig,
    /// Seed of everything random in the run.
    pub seed: u64,
    /// Iterations to train.
    pub iterations: usize,
    /// Checkpoint every this many iterations (episodes are cut there too, so a resumed run
    /// continues exactly as an uninterrupted one). Presets: 100, i.e. 48 s of simulated time
    /// at 48 steps, over twice the 20 s episode (see `episode_cut_warning`; the earlier runs' 25
    /// cut every episode at 12 s, before any could time out).
    pub checkpoint_every: usize,
    /// Widen the domain randomization as episodes lengthen (off: the paper's full ranges).
    #[serde(default)]
    pub randomization_curriculum: RandomizationCurriculumConfig,
    /// Widen the velocity commands as the policy tracks them (off: the paper's full ranges).
    #[serde(default)]
    pub command_curriculum: CommandCurriculumConfig,
}

impl TrainConfig {
    pub fn preset(preset: Preset, variant: Variant) -> Self {
        match preset {
            Preset::Paper => Self {
                variant,
                network: NetworkConfig::paper(),
                ppo: PpoConfig::default(),
                seed: 0,
                iterations: 1500,
                checkpoint_every: 100,
                randomization_curriculum: RandomizationCurriculumConfig::default(),
                command_curriculum: CommandCurriculumConfig::default(),
            },
            Preset::Cpu => Self {
                variant,
                network: NetworkConfig::cpu(),
                ppo: PpoConfig {
                    num_envs: 64,
                    ..PpoConfig::default()
                },
                seed: 0,
                iterations: 300,
                checkpoint_every: 100,
                randomization_curriculum: RandomizationCurriculumConfig::default(),
                command_curriculum: CommandCurriculumConfig::default(),
            },
        }
    }

    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, TrainConfigError> {
        let c: TrainConfig = keyest_config::parse_toml(text, origin)?;
        c.validate()?;
        Ok(c)
    }

    pub fn from_file(path: &Path) -> Result<Self, TrainConfigError> {
        let c: TrainConfig = keyest_config::read_toml(path)?;
        c.validate()?;
        Ok(c)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Samples per iteration.
    pub fn batch_size(&self) -> usize {
        self.ppo.num_envs * self.ppo.steps_per_env
    }

    /// Simulated time between checkpoints, s: every episode is cut there (runner.rs), so no
    /// episode lasts longer, and one that started late in the interval is cut short of its
    /// time-out. Keep it well above the episode length.
    pub fn episode_cut_interval_s(&self, policy_dt_s: f64) -> f64 {
        (self.checkpoint_every * self.ppo.steps_per_env) as f64 * policy_dt_s
    }

    /// A warning when checkpoints cut episodes before they can time out (`episode_length_s`
    /// above twice the cut interval is the bar: then at most half the time is cut short).
    pub fn episode_cut_warning(&self, policy_dt_s: f64, episode_length_s: f64) -> Option<String> {
        let cut_s = self.episode_cut_interval_s(policy_dt_s);
        (cut_s < 2.0 * episode_length_s).then(|| {
            format!(
                "checkpoint_every = {} cuts every episode each {cut_s:.1} s of simulated time, \
                 under twice the {episode_length_s:.1} s episode: episodes rarely reach the \
                 time-out and the survivors cut at a checkpoint are not counted in the episode \
                 metrics; raise checkpoint_every to at least {}",
                self.checkpoint_every,
                (2.0 * episode_length_s / (self.ppo.steps_per_env as f64 * policy_dt_s)).ceil()
            )
        })
    }

    pub fn validate(&self) -> Result<(), TrainConfigError> {
        let bad = |field: &str, value: String, why: &str| {
            Err(TrainConfigError::OutOfRange {
                field: field.into(),
                value,
                why: why.into(),
            })
        };
        if let Err(why) = self.network.validate() {
            return bad("network", format!("{:?}", self.network), &why);
        }
        let p = &self.ppo;
        if p.num_envs == 0 {
            return bad("ppo.num_envs", p.num_envs.to_string(), "must be ≥ 1");
        }
        if p.steps_per_env == 0 {
            return bad(
                "ppo.steps_per_env",
                p.steps_per_env.to_string(),
                "must be ≥ 1",
            );
        }
        if p.mini_batches == 0 || p.mini_batches > self.batch_size() {
            return bad(
                "ppo.mini_batches",
                p.mini_batches.to_string(),
                "must be in 1..=batch size",
            );
        }
        if p.learning_epochs == 0 {
            return bad(
                "ppo.learning_epochs",
                p.learning_epochs.to_string(),
                "must be ≥ 1",
            );
        }
        for (v, name) in [(p.gamma, "ppo.gamma"), (p.lambda, "ppo.lambda")] {
            if !(0.0..=1.0).contains(&v) {
                return bad(name, v.to_string(), "must be in [0, 1]");
            }
        }
        let rc = &self.randomization_curriculum;
        let cc = &self.command_curriculum;
        let positive = [
            (p.learning_rate, "ppo.learning_rate"),
            (p.clip_param, "ppo.clip_param"),
            (p.desired_kl, "ppo.desired_kl"),
            (p.max_grad_norm, "ppo.max_grad_norm"),
            (p.reward_scale, "ppo.reward_scale"),
            (p.adam_eps, "ppo.adam_eps"),
            (
                p.encoder_learning_rate_scale,
                "ppo.encoder_learning_rate_scale",
            ),
            (f64::from(rc.step), "randomization_curriculum.step"),
            (
                rc.raise_at_episode_s,
                "randomization_curriculum.raise_at_episode_s",
            ),
            (f64::from(cc.step), "command_curriculum.step"),
            (
                cc.raise_at_episode_s,
                "command_curriculum.raise_at_episode_s",
            ),
            (
                cc.raise_below_rms_error_m_s,
                "command_curriculum.raise_below_rms_error_m_s",
            ),
        ];
        let critic = p
            .critic_learning_rate
            .map(|lr| (lr, "ppo.critic_learning_rate"));
        for (v, name) in positive.into_iter().chain(critic) {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, v.to_string(), "must be a finite number > 0");
            }
        }
        for (v, name) in [
            (p.value_loss_coef, "ppo.value_loss_coef"),
            (p.entropy_coef, "ppo.entropy_coef"),
            (p.base_lin_vel_coef, "ppo.base_lin_vel_coef"),
            (p.foot_heightmap_coef, "ppo.foot_heightmap_coef"),
            (p.base_height_coef, "ppo.base_height_coef"),
            (p.reconstruction_coef, "ppo.reconstruction_coef"),
            (p.vae_beta, "ppo.vae_beta"),
            (p.symmetry_coef, "ppo.symmetry_coef"),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v.to_string(), "must be a finite number ≥ 0");
            }
        }
        if !(p.learning_rate_min > 0.0 && p.learning_rate_min <= p.learning_rate_max) {
            return bad(
                "ppo.learning_rate_min",
                p.learning_rate_min.to_string(),
                "must be in (0, learning_rate_max]",
            );
        }
        for (v, name) in [
            (rc.initial_scale, "randomization_curriculum.initial_scale"),
            (cc.initial_scale, "command_curriculum.initial_scale"),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(name, v.to_string(), "must be in [0, 1]");
            }
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every", "0".into(), "must be ≥ 1");
        }
        if self.network.latent_dim == 0 && self.variant.has_latent() {
            return bad(
                "network.latent_dim",
                "0".into(),
                "must be ≥ 1 for a variant with a latent",
            );
        }
        Ok(())
    }
}
