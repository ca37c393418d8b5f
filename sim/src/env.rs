//! One Wukong-IV locomotion environment: one robot in a physics engine on shared terrain.
//!
//! A policy step (100 Hz) sets joint targets; `physics.substeps` PD + physics steps (1 kHz)
//! follow. After the step the env builds the actor frame (noisy, delayed proprioception plus
//! the command: `keyest_proto::frame`) and the privileged state (`keyest_proto::privileged`),
//! evaluates the reward terms and termination, and resets itself when the episode ended.
//!
//! A reset draws new randomization and puts the robot back at the start (the native engine by
//! writing its state, rapier by building a new world). The terrain shape is shared (`Arc`) by
//! every env.

use crate::config::{SimConfig, TerrainKind};
use crate::model::RobotModel;
use crate::physics::{JointState, Physics, RobotError, RobotParams};
use crate::physics::{Pose, Rotation, Vector};
use crate::randomization;
pub use crate::randomization::EpisodeParams;
use crate::rewards::{self, RewardInputs, RewardTerms, NUM_TERMS};
use crate::terrain::{self, Terrain};
use keyest_proto::{frame, obs, privileged, NUM_JOINTS};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Arc;

/// The Wukong-IV model this crate ships, built into the binary: an installed or copied binary
/// needs no source tree.
pub const WUKONG4_URDF: &str = include_str!("../assets/wukong4.urdf");

/// Path of the Wukong-IV model in this crate's source tree (the file [`WUKONG4_URDF`] holds).
pub fn default_model_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/wukong4.urdf")
}

/// The Wukong-IV model: the file `KEYEST_MODEL` names when set (a changed model without a
/// rebuild), else the one built in.
pub fn wukong4_model() -> Result<RobotModel, crate::model::ModelError> {
    match std::env::var_os("KEYEST_MODEL") {
        Some(p) => RobotModel::from_urdf_file(std::path::Path::new(&p)),
        None => RobotModel::from_urdf_str(WUKONG4_URDF),
    }
}

/// Why an environment could not be built.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    #[error(transparent)]
    Robot(#[from] RobotError),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error("action has {got} values, expected {expected}")]
    ActionSize { got: usize, expected: usize },
}

/// What every env of a run shares: config, model, terrain.
#[derive(Debug)]
pub struct EnvShared {
    pub cfg: SimConfig,
    pub model: RobotModel,
    pub terrain: Terrain,
}

impl EnvShared {
    /// Validates the config, loads the model and generates the terrain.
    pub fn new(cfg: SimConfig, model: RobotModel) -> Result<Arc<Self>, EnvError> {
        cfg.validate()?;
        let terrain = Terrain::generate(&cfg.terrain);
        Ok(Arc::new(Self {
            cfg,
            model,
            terrain,
        }))
    }

    /// The shipped Wukong-IV model with `cfg`.
    pub fn wukong4(cfg: SimConfig) -> Result<Arc<Self>, EnvError> {
        let model = wukong4_model()?;
        Self::new(cfg, model)
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndReason {
    /// A forbidden link touched something (failure).
    ForbiddenContact,
    /// The base fell too low or tilted too far (failure).
    Fall,
    /// The physics state became non-finite (failure).
    NonFinite,
    /// The episode reached its length (time-out: bootstrap the value).
    TimeOut,
    /// The robot walked off the generated terrain (time-out-like: bootstrap).
    OutOfBounds,
}

impl EndReason {
    /// True for time-outs, whose value the learner should bootstrap.
    pub fn is_truncation(self) -> bool {
        matches!(self, EndReason::TimeOut | EndReason::OutOfBounds)
    }

    /// Short name for metrics and logs.
    pub fn name(self) -> &'static str {
        match self {
            EndReason::ForbiddenContact => "forbidden_contact",
            EndReason::Fall => "fall",
            EndReason::NonFinite => "non_finite",
            EndReason::TimeOut => "time_out",
            EndReason::OutOfBounds => "out_of_bounds",
        }
    }
}

/// Statistics of a finished episode.
#[derive(Debug, Clone)]
pub struct EpisodeInfo {
    pub length_steps: usize,
    pub return_sum: f32,
    /// Per-term reward sums, `rewards::TERM_NAMES` order.
    pub term_sums: RewardTerms,
    pub reason: EndReason,
    pub terrain_level: usize,
    pub terrain_type: usize,
    /// Horizontal distance from the spawn point, m.
    pub walked_m: f32,
    /// Integral of the commanded planar speed, m.
    pub commanded_m: f32,
    /// RMS error between commanded and measured planar base velocity, m/s.
    pub rms_lin_vel_error_m_s: f32,
    /// The randomization scale the episode's robot was drawn at.
    pub randomization_scale: f32,
    /// The command scale the episode's first command was drawn at (a command curriculum
    /// judges a scale by the episodes begun under it).
    pub command_scale: f32,
    /// Its time-out clock started ahead (`Env::stagger_episode_clock`): a time-out came early,
    /// so its length says less than a whole episode's and statistics leave it out.
    pub staggered: bool,
}

/// Result of one policy step.
#[derive(Debug, Clone)]
pub struct StepResult {
    pub reward: f32,
    /// The episode failed (fall, forbidden contact).
    pub terminated: bool,
    /// The episode timed out (bootstrap the value).
    pub truncated: bool,
    /// Set when the episode ended; the env has already reset.
    pub episode: Option<EpisodeInfo>,
}

/// The sampled command and gait signal.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Command {
    pub lin_vel_x_m_s: f32,
    pub lin_vel_y_m_s: f32,
    pub yaw_rate_rad_s: f32,
    pub gait_frequency_hz: f32,
    pub swing_ratio: f32,
}

/// Offset of the sole below the foot collider's centre (half the TIPTOE box), m.
const SOLE_HALF_THICKNESS_M: f32 = 0.005;

/// One environment.
pub struct Env {
    shared: Arc<EnvShared>,
    physics: Physics,
    rng: Pcg64,
    params: EpisodeParams,
    pub command: Command,
    gait_phase: f32,
    step_in_episode: usize,
    /// Policy steps the current episode's time-out clock started ahead (see
    /// `stagger_episode_clock`); 0 after every reset.
    clock_offset_steps: usize,
    level: usize,
    tile_type: usize,
    spawn_xy: [f32; 2],
    commanded_m: f32,
    sq_vel_error_sum: f32,
    target_rad: [f32; NUM_JOINTS],
    prev_action: [f32; NUM_JOINTS],
    /// Torque of the last physics substep, N·m.
    pub torque_nm: [f32; NUM_JOINTS],
    prev_torque_nm: [f32; NUM_JOINTS],
    prev_joint_vel: [f32; NUM_JOINTS],
    /// Mean mechanical power Σ|τ·q̇| over the last policy step, W.
    pub mean_power_w: f32,
    /// Mean foot contact forces over the last policy step (world frame, N), right then left.
    pub foot_force_n: [[f32; 3]; 2],
    prev_foot_force_n: [[f32; 3]; 2],
    obs_delay: VecDeque<[f32; obs::DIM]>,
    frame: [f32; frame::DIM],
    privileged: [f32; privileged::DIM],
    /// Reward terms of the last step.
    pub last_terms: RewardTerms,
    term_sums: RewardTerms,
    return_sum: f32,
    /// Fraction of the configured randomization ranges sampled at reset (0 nominal, 1 full).
    randomization_scale: f32,
    /// Fraction of the configured command ranges sampled (0 standing, 1 full).
    command_scale: f32,
    /// `command_scale` when the episode began.
    episode_command_scale: f32,
}

/// A curriculum scale as the env keeps it: clamped to [0, 1], and a non-finite one read as the
/// full ranges (1) rather than poisoning every sample.
fn curriculum_scale(scale: f32) -> f32 {
    if scale.is_finite() {
        scale.clamp(0.0, 1.0)
    } else {
        1.0
    }
}

impl Env {
    /// A new env whose randomness (reset sampling, noise, commands) comes from `seed`.
    pub fn new(shared: Arc<EnvShared>, seed: u64) -> Result<Self, EnvError> {
        let mut rng = Pcg64::seed_from_u64(seed);
        let t = &shared.cfg.terrain;
        let level = if t.kind == TerrainKind::Curriculum {
            rng.gen_range(0..=t.max_init_level)
        } else {
            0
        };
        let tile_type = rng.gen_range(0..shared.terrain.types());
        let physics = Physics::spawn(
            &shared.model,
            &shared.cfg,
            &RobotParams::default(),
            Pose::IDENTITY,
            &shared.terrain,
        )?;
        let mut env = Self {
            shared,
            physics,
            rng,
            params: EpisodeParams {
                robot: RobotParams::default(),
                latency_steps: 0,
                randomization_scale: 1.0,
            },
            command: Command::default(),
            gait_phase: 0.0,
            step_in_episode: 0,
            clock_offset_steps: 0,
            level,
            tile_type,
            spawn_xy: [0.0; 2],
            commanded_m: 0.0,
            sq_vel_error_sum: 0.0,
            target_rad: [0.0; NUM_JOINTS],
            prev_action: [0.0; NUM_JOINTS],
            torque_nm: [0.0; NUM_JOINTS],
            mean_power_w: 0.0,
            prev_torque_nm: [0.0; NUM_JOINTS],
            prev_joint_vel: [0.0; NUM_JOINTS],
            foot_force_n: [[0.0; 3]; 2],
            prev_foot_force_n: [[0.0; 3]; 2],
            obs_delay: VecDeque::new(),
            frame: [0.0; frame::DIM],
            privileged: [0.0; privileged::DIM],
            last_terms: [0.0; NUM_TERMS],
            term_sums: [0.0; NUM_TERMS],
            return_sum: 0.0,
            randomization_scale: 1.0,
            command_scale: 1.0,
            episode_command_scale: 1.0,
        };
        env.reset()?;
        Ok(env)
    }

    pub fn config(&self) -> &SimConfig {
        &self.shared.cfg
    }
    /// The robot model the env simulates.
    pub fn model(&self) -> &RobotModel {
        &self.shared.model
    }

    pub fn terrain(&self) -> &Terrain {
        &self.shared.terrain
    }
    /// The robot in its physics engine.
    pub fn physics(&self) -> &Physics {
        &self.physics
    }
    /// The robot in its physics engine, to drive or inspect it below the env (tests).
    pub fn physics_mut(&mut self) -> &mut Physics {
        &mut self.physics
    }
    /// Joint positions and velocities now, action order.
    pub fn joint_state(&self) -> JointState {
        self.physics.joint_state()
    }
    pub fn params(&self) -> &EpisodeParams {
        &self.params
    }
    /// Curriculum cell (level, type) of the current episode.
    pub fn terrain_cell(&self) -> (usize, usize) {
        (self.level, self.tile_type)
    }
    /// Sets the curriculum cell for the next reset (evaluation, tests).
    pub fn set_terrain_cell(&mut self, level: usize, tile_type: usize) {
        self.level = level.min(self.shared.terrain.levels.saturating_sub(1));
        self.tile_type = tile_type.min(self.shared.terrain.types() - 1);
    }
    /// The actor frame of the current step: scaled, noisy, delayed observation, then command.
    pub fn frame(&self) -> &[f32; frame::DIM] {
        &self.frame
    }
    /// The privileged state of the current step, scaled.
    pub fn privileged(&self) -> &[f32; privileged::DIM] {
        &self.privileged
    }
    /// Policy steps since the episode began.
    pub fn step_in_episode(&self) -> usize {
        self.step_in_episode
    }
    /// Starts the current episode's time-out clock at a uniform draw from the episode's length
    /// (this env's own RNG), so that envs created together do not time out together: without
    /// it the survivors of a vector stay in phase, and the window of finished episodes that
    /// training statistics and the curricula judge alternates between bursts of falls and bursts
    /// of time-outs. The episode itself is not changed, and it reports the steps it really ran;
    /// the next reset clears the offset.
    pub fn stagger_episode_clock(&mut self) {
        let steps = self.shared.cfg.episode_steps().max(1);
        self.clock_offset_steps = self.rng.gen_range(0..steps);
    }
    /// Joint targets of the last step, rad.
    pub fn target_rad(&self) -> &[f32; NUM_JOINTS] {
        &self.target_rad
    }

    fn sample(&mut self, r: [f32; 2]) -> f32 {
        randomization::uniform(&mut self.rng, r)
    }

    /// Fraction of the randomization ranges sampled at the next reset.
    pub fn randomization_scale(&self) -> f32 {
        self.randomization_scale
    }

    /// Shrinks every randomization range about the nominal robot to `scale` of its configured
    /// width from the next reset on (a randomization curriculum; clamped to [0, 1]).
    pub fn set_randomization_scale(&mut self, scale: f32) {
        self.randomization_scale = curriculum_scale(scale);
    }

    /// Fraction of the command ranges sampled at the next resample.
    pub fn command_scale(&self) -> f32 {
        self.command_scale
    }

    /// Shrinks the velocity command ranges about zero (standing) to `scale` of their configured
    /// extent from the next resample on (a command curriculum; clamped to [0, 1], NaN = full).
    /// The gait signal keeps its full ranges: the robot steps in place at scale 0.
    pub fn set_command_scale(&mut self, scale: f32) {
        self.command_scale = curriculum_scale(scale);
    }

    fn sample_params(&mut self) -> EpisodeParams {
        randomization::draw(
            &self.shared.cfg.randomization,
            self.randomization_scale,
            &mut self.rng,
        )
    }

    fn resample_command(&mut self) {
        let c = self.shared.cfg.commands.clone();
        let g = self.shared.cfg.gait.clone();
        let s = self.command_scale;
        let scaled = |r: [f32; 2]| [s * r[0], s * r[1]];
        self.command = Command {
            lin_vel_x_m_s: self.sample(scaled(c.lin_vel_x_m_s)),
            lin_vel_y_m_s: self.sample(scaled(c.lin_vel_y_m_s)),
            yaw_rate_rad_s: self.sample(scaled(c.yaw_rate_rad_s)),
            gait_frequency_hz: self.sample(g.frequency_hz),
            swing_ratio: self.sample(g.swing_ratio),
        };
        // Drawn after the box's draws, and only when asked: a fraction of 0 leaves every
        // run's random sequence as it was.
        if c.single_axis_fraction > 0.0 && self.rng.gen::<f32>() < c.single_axis_fraction {
            let x = scaled(c.lin_vel_x_m_s);
            let (forward, backward) = ([x[0].max(0.0), x[1]], [x[0], x[1].min(0.0)]);
            let (vx, vy, yaw) = match self.rng.gen_range(0..4) {
                0 => (self.sample(forward), 0.0, 0.0),
                1 => (self.sample(backward), 0.0, 0.0),
                2 => (0.0, self.sample(scaled(c.lin_vel_y_m_s)), 0.0),
                _ => (0.0, 0.0, self.sample(scaled(c.yaw_rate_rad_s))),
            };
            let cmd = &mut self.command;
            cmd.lin_vel_x_m_s = vx;
            cmd.lin_vel_y_m_s = vy;
            cmd.yaw_rate_rad_s = yaw;
        }
    }

    /// Replaces the env's random generator and starts a new episode (the trainer cuts every
    /// episode at checkpoints this way, so a resumed run continues exactly).
    pub fn reseed_and_reset(&mut self, seed: u64) -> Result<(), EnvError> {
        self.rng = Pcg64::seed_from_u64(seed);
        self.reset()
    }

    /// Starts a new episode: curriculum update, new randomization, new world.
    pub fn reset(&mut self) -> Result<(), EnvError> {
        let shared = self.shared.clone();
        let cfg = &shared.cfg;
        self.params = self.sample_params();
        self.episode_command_scale = self.command_scale;
        let border = cfg.terrain.border_m;
        let mut xy = shared.terrain.spawn_xy(self.level, self.tile_type, border);
        let (yaw, off) = match cfg.terrain.kind {
            TerrainKind::Curriculum | TerrainKind::Flat => {
                let o = cfg.episode.spawn_offset_m;
                (
                    self.rng
                        .gen_range(-std::f32::consts::PI..std::f32::consts::PI),
                    o,
                )
            }
            _ => (0.0, 0.0),
        };
        if off > 0.0 {
            xy[0] += self.rng.gen_range(-off..=off);
            xy[1] += self.rng.gen_range(-off..=off);
        }
        let z = shared.terrain.height_at(xy[0], xy[1]) + cfg.episode.init_base_height_m;
        let pose = Pose::from_parts(Vector::new(xy[0], xy[1], z), Rotation::from_rotation_z(yaw));
        self.physics.reset(
            &shared.model,
            cfg,
            &self.params.robot,
            pose,
            &shared.terrain,
        )?;
        self.spawn_xy = xy;
        self.step_in_episode = 0;
        self.clock_offset_steps = 0;
        self.commanded_m = 0.0;
        self.sq_vel_error_sum = 0.0;
        self.gait_phase = 0.0;
        if cfg.initial_state.enabled {
            self.draw_initial_state()?;
        }
        self.resample_command();
        self.target_rad = self.default_angles();
        self.prev_action = [0.0; NUM_JOINTS];
        self.torque_nm = [0.0; NUM_JOINTS];
        self.prev_torque_nm = [0.0; NUM_JOINTS];
        self.prev_joint_vel = [0.0; NUM_JOINTS];
        self.foot_force_n = [[0.0; 3]; 2];
        self.prev_foot_force_n = [[0.0; 3]; 2];
        self.term_sums = [0.0; NUM_TERMS];
        self.return_sum = 0.0;
        self.obs_delay.clear();
        self.observe();
        Ok(())
    }

    /// A uniform draw in ±`half_width` × the randomization scale.
    fn symmetric(&mut self, half_width: f32) -> f32 {
        let a = half_width * self.randomization_scale;
        if a > 0.0 {
            self.rng.gen_range(-a..=a)
        } else {
            0.0
        }
    }

    /// A base velocity change: ± `lin_m_s` on each horizontal axis, ± `ang_rad_s` about
    /// each axis, both × the randomization scale.
    fn draw_base_velocity(&mut self, lin_m_s: f32, ang_rad_s: f32) -> (Vector, Vector) {
        let lin = Vector::new(self.symmetric(lin_m_s), self.symmetric(lin_m_s), 0.0);
        let ang = Vector::new(
            self.symmetric(ang_rad_s),
            self.symmetric(ang_rad_s),
            self.symmetric(ang_rad_s),
        );
        (lin, ang)
    }

    /// The episode's start away from the default pose at rest (`initial_state`).
    fn draw_initial_state(&mut self) -> Result<(), EnvError> {
        let c = self.shared.cfg.initial_state;
        let joints: [f32; NUM_JOINTS] = std::array::from_fn(|_| self.symmetric(c.joint_pos_rad));
        let (lin, ang) = self.draw_base_velocity(c.base_lin_vel_m_s, c.base_ang_vel_rad_s);
        self.physics.perturb(&joints, lin, ang)?;
        if c.random_gait_phase {
            self.gait_phase = self.rng.gen_range(0.0..1.0);
        }
        Ok(())
    }

    /// A push when one is due (`pushes`): the base's velocity changes at once.
    fn push_if_due(&mut self) -> Result<(), EnvError> {
        let c = self.shared.cfg.pushes;
        if !c.enabled || self.step_in_episode == 0 {
            return Ok(());
        }
        let every = (c.interval_s / self.shared.cfg.policy_dt_s())
            .round()
            .max(1.0) as usize;
        if !self.step_in_episode.is_multiple_of(every) {
            return Ok(());
        }
        let (lin, ang) = self.draw_base_velocity(c.lin_vel_m_s, c.ang_vel_rad_s);
        self.physics.perturb(&[0.0; NUM_JOINTS], lin, ang)?;
        Ok(())
    }

    fn default_angles(&self) -> [f32; NUM_JOINTS] {
        std::array::from_fn(|k| self.shared.cfg.control.default_angle_rad[k % 6])
    }

    /// Advances one policy step with `action` (12 values, network units).
    pub fn step(&mut self, action: &[f32]) -> Result<StepResult, EnvError> {
        if action.len() != NUM_JOINTS {
            return Err(EnvError::ActionSize {
                got: action.len(),
                expected: NUM_JOINTS,
            });
        }
        let shared = self.shared.clone();
        let cfg = &shared.cfg;
        let clip = cfg.control.action_clip;
        let mut act = [0.0; NUM_JOINTS];
        for k in 0..NUM_JOINTS {
            // A NaN from a broken policy must not reach the physics: treat it as zero.
            let a = if action[k].is_finite() {
                action[k]
            } else {
                0.0
            };
            act[k] = a.clamp(-clip, clip);
            self.target_rad[k] =
                cfg.control.default_angle_rad[k % 6] + cfg.control.action_scale[k % 6] * act[k];
        }
        self.push_if_due()?;
        let target = self.target_rad;
        self.step_physics(&target);
        self.finish_step(&act)
    }

    /// Runs the PD + physics substeps of one policy step toward `target_rad` and records mean
    /// foot forces and mechanical power. [`Env::step`] calls it; stand-in controllers (tests,
    /// benchmarks) call it with their own targets and then [`Env::finish_step_with`].
    pub fn step_physics(&mut self, target_rad: &[f32; NUM_JOINTS]) {
        let cfg = &self.shared.cfg;
        // The state read here serves the policy step's preparation and the first PD substep.
        let mut first_state = Some(self.physics.joint_state());
        if let Some(state) = &first_state {
            self.physics.prepare_policy_step(cfg, state);
        }
        let n = cfg.physics.substeps;
        let mut force = [[0.0f32; 3]; 2];
        let mut power = 0.0;
        for _ in 0..n {
            let state = first_state
                .take()
                .unwrap_or_else(|| self.physics.joint_state());
            let tau = self.physics.pd_torques(&state, target_rad);
            power += tau
                .iter()
                .zip(&state.vel_rad_s)
                .map(|(t, v)| (t * v).abs())
                .sum::<f32>();
            self.physics.step(&tau);
            for (k, f) in force.iter_mut().enumerate() {
                let fk = self.physics.foot_force(k);
                for a in 0..3 {
                    f[a] += fk[a];
                }
            }
            self.torque_nm = tau;
        }
        self.target_rad = *target_rad;
        for f in force.iter_mut() {
            for a in f.iter_mut() {
                *a /= n as f32;
            }
        }
        self.foot_force_n = force;
        self.mean_power_w = power / n as f32;
    }

    /// Completes a policy step driven by [`Env::step_physics`]: rewards, termination, reset,
    /// observation. `action` is what the policy would have output (it enters the observation).
    pub fn finish_step_with(&mut self, action: &[f32; NUM_JOINTS]) -> Result<StepResult, EnvError> {
        self.finish_step(action)
    }

    /// Base pose and velocities: (pose, linear velocity world, angular velocity world).
    pub fn base_state(&self) -> (Pose, Vector, Vector) {
        self.physics.base_state()
    }

    /// What an IMU measures, noise-free: gravity direction and angular velocity, base frame.
    pub fn imu(&self) -> ([f32; 3], [f32; 3]) {
        let (pose, _, angvel) = self.base_state();
        let inv = pose.rotation.inverse();
        let g = inv * Vector::new(0.0, 0.0, -1.0);
        let w = inv * angvel;
        ([g.x, g.y, g.z], [w.x, w.y, w.z])
    }

    /// World poses of every body, model order, with their names.
    pub fn link_poses(&self) -> Vec<(&str, Pose)> {
        self.physics.link_poses()
    }

    /// Horizontal position of the base, m.
    pub fn base_xy(&self) -> [f32; 2] {
        let t = self.base_state().0.translation;
        [t.x, t.y]
    }

    /// After the physics of a policy step: the reward, the episode's end (or the next
    /// observation) and the command's resampling, in that order.
    fn finish_step(&mut self, act: &[f32; NUM_JOINTS]) -> Result<StepResult, EnvError> {
        let shared = self.shared.clone();
        let cfg = &shared.cfg;
        let dt = cfg.policy_dt_s();
        self.step_in_episode += 1;
        self.gait_phase = (self.gait_phase + self.command.gait_frequency_hz * dt).rem_euclid(1.0);
        let (pose, linvel, angvel) = self.base_state();
        let joint = self.physics.joint_state();
        let inputs = self.reward_inputs(&pose, linvel, angvel, &joint.vel_rad_s);
        let reward = self.account_reward(&inputs, act, &joint.vel_rad_s, dt);
        let finite = pose.translation.is_finite() && linvel.is_finite() && angvel.is_finite();
        let reason = self.end_reason(finite, &pose, inputs.base_height_m, inputs.r22);
        let resample_steps = (cfg.commands.resample_interval_s / dt).round().max(1.0) as usize;
        if reason.is_none() && self.step_in_episode.is_multiple_of(resample_steps) {
            self.resample_command();
        }
        let episode = match reason {
            Some(reason) => Some(self.end_episode(reason)?),
            None => {
                self.observe();
                None
            }
        };
        Ok(StepResult {
            reward,
            terminated: reason.is_some_and(|r| !r.is_truncation()),
            truncated: reason.is_some_and(|r| r.is_truncation()),
            episode,
        })
    }

    /// What the reward terms read of this step: base velocities in the base frame, the base's
    /// height above the ground, feet, torques and joint velocities against the last step's.
    fn reward_inputs(
        &self,
        pose: &Pose,
        linvel: Vector,
        angvel: Vector,
        joint_vel_rad_s: &[f32; NUM_JOINTS],
    ) -> RewardInputs {
        let cfg = &self.shared.cfg;
        let inv = pose.rotation.inverse();
        let up = pose.rotation * Vector::Z;
        let ground = self
            .shared
            .terrain
            .height_at(pose.translation.x, pose.translation.y);
        let foot_speed_m_s = [0usize, 1].map(|k| self.physics.foot_speed(k));
        RewardInputs {
            cmd_lin_vel: [self.command.lin_vel_x_m_s, self.command.lin_vel_y_m_s, 0.0],
            cmd_ang_vel: [0.0, 0.0, self.command.yaw_rate_rad_s],
            base_lin_vel: (inv * linvel).to_array(),
            base_ang_vel: (inv * angvel).to_array(),
            r22: up.z,
            base_height_m: pose.translation.z - ground,
            base_height_target_m: cfg.episode.base_height_target_m,
            foot_speed_m_s,
            foot_force_n: self.foot_force_n,
            prev_foot_force_n: self.prev_foot_force_n,
            swing: self.swing(),
            torque_nm: self.torque_nm,
            prev_torque_nm: self.prev_torque_nm,
            joint_vel_rad_s: *joint_vel_rad_s,
            prev_joint_vel_rad_s: self.prev_joint_vel,
            abs_power_w: self.mean_power_w,
            weight_n: self.physics.mass_kg() * cfg.physics.gravity_m_s2,
        }
    }

    /// The step's reward into the episode's sums (terms, return, tracking), and this step's
    /// action, torques, joint velocities and foot forces kept as the next step's "previous".
    fn account_reward(
        &mut self,
        inputs: &RewardInputs,
        act: &[f32; NUM_JOINTS],
        joint_vel_rad_s: &[f32; NUM_JOINTS],
        dt: f32,
    ) -> f32 {
        let (terms, reward) = rewards::compute(&self.shared.cfg.rewards, inputs);
        self.last_terms = terms;
        for (s, t) in self.term_sums.iter_mut().zip(&terms) {
            *s += t;
        }
        self.return_sum += reward;
        let cmd_speed = self.command.lin_vel_x_m_s.hypot(self.command.lin_vel_y_m_s);
        self.commanded_m += cmd_speed * dt;
        let v_b = inputs.base_lin_vel;
        self.sq_vel_error_sum += (self.command.lin_vel_x_m_s - v_b[0]).powi(2)
            + (self.command.lin_vel_y_m_s - v_b[1]).powi(2);
        self.prev_action = *act;
        self.prev_torque_nm = self.torque_nm;
        self.prev_joint_vel = *joint_vel_rad_s;
        self.prev_foot_force_n = self.foot_force_n;
        reward
    }

    /// Why the episode ends after this step, if it does: first non-finite state, then a
    /// forbidden contact, a fall (height or tilt), the time-out, leaving the terrain.
    fn end_reason(
        &self,
        finite: bool,
        pose: &Pose,
        base_height_m: f32,
        up_z: f32,
    ) -> Option<EndReason> {
        let cfg = &self.shared.cfg;
        if !finite {
            Some(EndReason::NonFinite)
        } else if self.physics.forbidden_contact() {
            Some(EndReason::ForbiddenContact)
        } else if base_height_m < cfg.episode.fall_height_m
            || up_z.clamp(-1.0, 1.0).acos() > cfg.episode.fall_tilt_rad
        {
            Some(EndReason::Fall)
        } else if self.step_in_episode + self.clock_offset_steps >= cfg.episode_steps() {
            Some(EndReason::TimeOut)
        } else if !self
            .shared
            .terrain
            .contains(pose.translation.x, pose.translation.y)
        {
            Some(EndReason::OutOfBounds)
        } else {
            None
        }
    }

    fn end_episode(&mut self, reason: EndReason) -> Result<EpisodeInfo, EnvError> {
        let xy = self.base_xy();
        let walked = if xy[0].is_finite() && xy[1].is_finite() {
            (xy[0] - self.spawn_xy[0]).hypot(xy[1] - self.spawn_xy[1])
        } else {
            0.0
        };
        let steps = self.step_in_episode.max(1);
        let info = EpisodeInfo {
            length_steps: self.step_in_episode,
            return_sum: self.return_sum,
            term_sums: self.term_sums,
            reason,
            terrain_level: self.level,
            terrain_type: self.tile_type,
            walked_m: walked,
            commanded_m: self.commanded_m,
            rms_lin_vel_error_m_s: (self.sq_vel_error_sum / steps as f32).sqrt(),
            randomization_scale: self.params.randomization_scale,
            command_scale: self.episode_command_scale,
            staggered: self.clock_offset_steps > 0,
        };
        let t = &self.shared.cfg.terrain;
        if t.kind == TerrainKind::Curriculum {
            self.level = terrain::next_level(
                self.level,
                t.levels,
                walked,
                self.commanded_m,
                t.tile_size_m,
                &mut self.rng,
            );
        }
        self.reset()?;
        Ok(info)
    }

    /// The gait signal and velocity command the policy is given now.
    pub fn command_signal(&self) -> keyest_proto::observe::CommandSignal {
        keyest_proto::observe::CommandSignal {
            gait_phase: self.gait_phase,
            gait_frequency_hz: self.command.gait_frequency_hz,
            swing_ratio: self.command.swing_ratio,
            lin_vel_x_m_s: self.command.lin_vel_x_m_s,
            lin_vel_y_m_s: self.command.lin_vel_y_m_s,
            yaw_rate_rad_s: self.command.yaw_rate_rad_s,
        }
    }

    /// Replaces the velocity command and gait signal (evaluation scripts its commands). The
    /// current frame's command block is rewritten at once; the delayed observation is kept.
    /// Commands are still resampled every `commands.resample_interval_s`.
    pub fn set_command(&mut self, c: Command) {
        self.command = c;
        let block = keyest_proto::observe::command_block(&self.command_signal());
        self.frame[frame::COMMAND_OFFSET..].copy_from_slice(&block);
    }

    /// Swing indicators (1 = swing) of the right and left foot at the current gait phase.
    pub fn swing(&self) -> [f32; 2] {
        let w = self.shared.cfg.gait.transition_width;
        let r = self.command.swing_ratio;
        [
            rewards::swing_indicator(self.gait_phase, 0.0, r, w),
            rewards::swing_indicator(self.gait_phase, 0.5, r, w),
        ]
    }

    fn noise(&mut self, amplitude: f32) -> f32 {
        let n = &self.shared.cfg.noise;
        if !n.enabled || amplitude <= 0.0 {
            return 0.0;
        }
        let a = amplitude * n.level;
        self.rng.gen_range(-a..=a)
    }

    /// Builds the frame and the privileged state for the current physics state.
    fn observe(&mut self) {
        let shared = self.shared.clone();
        let cfg = &shared.cfg;
        let nz = cfg.noise.clone();
        let (pose, linvel, angvel) = self.base_state();
        let inv = pose.rotation.inverse();
        let gravity_b = inv * Vector::new(0.0, 0.0, -1.0);
        let w_b = inv * angvel;
        let v_b = inv * linvel;
        let joint = self.physics.joint_state();
        let default = self.default_angles();

        // Proprioception in physical units plus noise, then scaled by the shared builder.
        let mut p = keyest_proto::observe::Proprioception {
            prev_action: self.prev_action,
            ..Default::default()
        };
        for a in 0..3 {
            p.projected_gravity[a] = gravity_b[a] + self.noise(nz.gravity);
            p.base_ang_vel_rad_s[a] = w_b[a] + self.noise(nz.ang_vel_rad_s);
        }
        // One noise draw per joint position then velocity, joint by joint.
        for (k, d) in default.iter().enumerate() {
            p.joint_pos_offset_rad[k] = joint.pos_rad[k] - d + self.noise(nz.joint_pos_rad);
            p.joint_vel_rad_s[k] = joint.vel_rad_s[k] + self.noise(nz.joint_vel_rad_s);
        }
        let o = keyest_proto::observe::observation(&p);
        // Latency: the policy sees the observation `latency_steps` policy steps old.
        self.obs_delay.push_back(o);
        while self.obs_delay.len() > self.params.latency_steps + 1 {
            self.obs_delay.pop_front();
        }
        let mut delayed = self.obs_delay.front().copied().unwrap_or(o);
        if !cfg.randomization.latency_delays_prev_action {
            // Sensors arrive late; the action the policy just chose is known at once.
            let f = obs::FIELDS[obs::PREV_ACTION];
            delayed[f.offset..f.offset + f.len].copy_from_slice(&o[f.offset..f.offset + f.len]);
        }
        let cmd = keyest_proto::observe::command_block(&self.command_signal());
        self.frame = keyest_proto::observe::actor_frame(&delayed, &cmd);

        // Privileged truth: no noise, no delay.
        let p = &privileged::FIELDS;
        let terrain = &shared.terrain;
        for a in 0..3 {
            self.privileged[p[privileged::BASE_LIN_VEL].offset + a] =
                v_b[a] * p[privileged::BASE_LIN_VEL].scale;
        }
        let base = pose.translation;
        self.privileged[p[privileged::BASE_HEIGHT].offset] =
            (base.z - terrain.height_at(base.x, base.y) - privileged::BASE_HEIGHT_REFERENCE_M)
                * p[privileged::BASE_HEIGHT].scale;
        let yaw = Rotation::from_rotation_z(yaw_of(pose.rotation));
        let s = privileged::GRID_SPACING_M;
        let fg = privileged::FOOT_GRID as i32;
        let mut idx = p[privileged::FOOT_HEIGHTMAP].offset;
        for k in 0..2 {
            let c = self.physics.sole_pose(k);
            let sole = c.translation - Vector::Z * SOLE_HALF_THICKNESS_M;
            let foot_yaw = Rotation::from_rotation_z(yaw_of(c.rotation));
            for i in 0..fg {
                for j in 0..fg {
                    let off = foot_yaw
                        * Vector::new((i - fg / 2) as f32 * s, (j - fg / 2) as f32 * s, 0.0);
                    let q = sole + off;
                    self.privileged[idx] = (terrain.height_at(q.x, q.y) - sole.z)
                        * p[privileged::FOOT_HEIGHTMAP].scale;
                    idx += 1;
                }
            }
        }
        let bg = privileged::BASE_GRID as i32;
        for i in 0..bg {
            for j in 0..bg {
                let off = yaw * Vector::new((i - bg / 2) as f32 * s, (j - bg / 2) as f32 * s, 0.0);
                let q = base + off;
                self.privileged[idx] =
                    (base.z - terrain.height_at(q.x, q.y)) * p[privileged::BASE_HEIGHTMAP].scale;
                idx += 1;
            }
        }
        debug_assert_eq!(idx, p[privileged::ROBOT_PARAMS].offset);
        // Scaled to order one: CoM offset in dm, payload in 10 kg, latency in 2 steps.
        let r = &self.params.robot;
        let params = [
            r.base_com_offset_m.x * 10.0,
            r.base_com_offset_m.y * 10.0,
            r.base_com_offset_m.z * 10.0,
            r.payload_kg * 0.1,
            r.friction,
            r.motor_strength,
            r.kp_factor,
            r.kd_factor,
            self.params.latency_steps as f32 * 0.5,
        ];
        self.privileged[idx..idx + params.len()].copy_from_slice(&params);
        idx += params.len();
        // The critic's observation: this step's, without noise or delay.
        let clean = keyest_proto::observe::Proprioception {
            projected_gravity: gravity_b.to_array(),
            base_ang_vel_rad_s: w_b.to_array(),
            joint_pos_offset_rad: std::array::from_fn(|k| joint.pos_rad[k] - default[k]),
            joint_vel_rad_s: joint.vel_rad_s,
            prev_action: self.prev_action,
        };
        let clean = keyest_proto::observe::observation(&clean);
        self.privileged[idx..idx + obs::DIM].copy_from_slice(&clean);
        idx += obs::DIM;
        debug_assert_eq!(idx, privileged::DIM);
    }
}

/// Heading (yaw about world z) of a rotation, rad.
pub fn yaw_of(r: Rotation) -> f32 {
    let x = r * Vector::X;
    x.y.atan2(x.x)
}

/// Base pitch in the heading frame (nose down positive), rad, and the pitch rate, rad/s.
pub fn base_pitch_and_rate(env: &Env) -> (f32, f32) {
    let (pose, _, angvel) = env.base_state();
    let local = Rotation::from_rotation_z(yaw_of(pose.rotation)).inverse() * pose.rotation;
    let x = local * Vector::X;
    let w = pose.rotation.inverse() * angvel;
    ((-x.z).atan2(x.x), w.y)
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env")
            .field("step_in_episode", &self.step_in_episode)
            .field("level", &self.level)
            .field("command", &self.command)
            .finish()
    }
}
