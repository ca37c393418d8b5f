//! Every parameter of the environment, in one TOML-backed type.
//!
//! Defaults come from the paper and `docs/robot.md`; each field's doc names
//! its source. Unknown keys and wrong types are rejected by serde (the message names the key);
//! out-of-range values by [`SimConfig::validate`], which names the field's dotted path.

use keyest_config::{parse_toml, read_toml};
use serde::{Deserialize, Serialize};
use std::path::Path;

pub use keyest_config::ConfigError;

/// The whole environment configuration (`keyest-sim.toml`).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub physics: PhysicsConfig,
    pub control: ControlConfig,
    pub episode: EpisodeConfig,
    pub commands: CommandConfig,
    pub gait: GaitConfig,
    pub terrain: TerrainConfig,
    pub randomization: RandomizationConfig,
    pub initial_state: InitialStateConfig,
    pub pushes: PushConfig,
    pub noise: NoiseConfig,
    pub rewards: RewardConfig,
}

/// Which physics engine steps the robot (`sim/src/physics/`).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// keyest's own articulated-body engine (`physics/native/`), 6–10× faster per core.
    #[default]
    Native,
    /// rapier3d's multibody: the reference the native engine is checked against.
    Rapier,
}

impl Backend {
    pub fn name(self) -> &'static str {
        match self {
            Backend::Native => "native",
            Backend::Rapier => "rapier",
        }
    }
}

/// Integration of the robot's physics.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// The engine: "native" or "rapier" (docs/sim.md).
    pub backend: Backend,
    /// Physics (and PD) step, s. Paper: PD at 1 kHz.
    pub dt_s: f32,
    /// Physics steps per policy step. Paper: policy at 100 Hz = 10 × 1 ms.
    pub substeps: usize,
    /// rapier solver iterations per physics step. Each costs one multibody mass-matrix
    /// factorization (docs/sim.md); 1 holds the robot as 4 does at dt ≤ 2 ms.
    pub solver_iterations: usize,
    /// Reflected rotor inertia added to every leg joint, kg·m². Removes ankle chatter under
    /// explicit PD at 1 ms (docs/sim.md).
    pub armature_kg_m2: f32,
    /// Viscous damping of every leg joint, N·m·s/rad (rapier's default is 0.1; the URDF says 0).
    pub joint_damping_nms: f32,
    /// Collisions between the robot's own links.
    pub self_collisions: bool,
    /// Robot colliders other than the soles take part in collision detection only while
    /// their bounding sphere is within this distance of the terrain below them, checked every
    /// policy step; a link moves a few cm per policy step, so no contact is missed (test
    /// `culling_changes_nothing_but_speed`). 0 keeps every collider active. Ignored with
    /// self-collisions. m.
    pub proximity_culling_m: f32,
    /// A leg joint's limit constraint is built only while the joint is within this, plus twice
    /// the distance it travels in a policy step at its current speed, of a limit (checked every
    /// policy step; rapier otherwise builds every limit row every step). 0 keeps every limit
    /// always built. rad.
    pub joint_limit_margin_rad: f32,
    /// Gravity magnitude, m/s².
    pub gravity_m_s2: f32,
    /// Native engine: contact softness, natural frequency, Hz. 60 makes a rapier-trained
    /// policy fall as often as on rapier (at rapier's own 30 it fell 7 points more often;
    /// docs/sim.md); the soft evaluation ground sets its own.
    pub contact_natural_frequency_hz: f32,
    /// Native engine: contact softness, damping ratio (rapier's contact default: 10).
    pub contact_damping_ratio: f32,
    /// Native engine: penetration left uncorrected, m (0 puts the standing base height within
    /// 1.4 mm of rapier's and MuJoCo's; docs/sim.md).
    pub contact_allowed_penetration_m: f32,
    /// Native engine: projected Gauss–Seidel sweeps over the contact and limit rows per step,
    /// biased, then as many unbiased (docs/sim.md).
    pub contact_iterations: usize,
}

/// Joint-level PD control; arrays are per joint type in docs/robot.md order
/// (Hip_Z, Hip_X, Hip_Y, Knee, Ankle_Y, Ankle_X), the same for both legs.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Position gains, N·m/rad (docs/robot.md).
    pub kp_nm_rad: [f32; 6],
    /// Velocity gains, N·m·s/rad (docs/robot.md).
    pub kd_nms_rad: [f32; 6],
    /// Target = default + action_scale × action (docs/robot.md).
    pub action_scale: [f32; 6],
    /// Default joint angles, rad (docs/robot.md).
    pub default_angle_rad: [f32; 6],
    /// Actions are clipped to ±action_clip before use.
    pub action_clip: f32,
}

/// Episode length, start and termination.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Episode time-out, s (docs/robot.md: 20 s).
    pub length_s: f32,
    /// Base height above the terrain at reset, m (docs/robot.md: 0.72).
    pub init_base_height_m: f32,
    /// Base height target used by the height reward, m (docs/robot.md: 0.71).
    pub base_height_target_m: f32,
    /// A fall: base below this height above the terrain, m.
    pub fall_height_m: f32,
    /// A fall: base z axis tilted more than this from vertical, rad.
    pub fall_tilt_rad: f32,
    /// URDF links whose contact with anything ends the episode (docs/robot.md).
    pub forbidden_contact_links: Vec<String>,
    /// Random spawn offset from the tile centre, ±m.
    pub spawn_offset_m: f32,
}

/// Velocity commands, robot frame.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CommandConfig {
    /// Forward velocity range, m/s (docs/robot.md).
    pub lin_vel_x_m_s: [f32; 2],
    /// Lateral velocity range, m/s (docs/robot.md).
    pub lin_vel_y_m_s: [f32; 2],
    /// Yaw rate range, rad/s (docs/robot.md).
    pub yaw_rate_rad_s: [f32; 2],
    /// Commands are resampled this often, s (docs/robot.md: 10 s).
    pub resample_interval_s: f32,
    /// Share of commands drawn along one direction only — forward, backward, lateral or yaw,
    /// each as likely, the other components 0 — instead of uniformly over the ranges' box
    /// (0: the box only). The box gives backward commands 40 % of the forward axis and lateral
    /// ones no axis of their own; a policy that stands still for them loses little reward.
    pub single_axis_fraction: f32,
}

/// The periodic gait signal (paper's ref. gaitSig: periodic reward composition).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GaitConfig {
    /// Gait frequency range, Hz; sampled per command. No paper value; a walking cadence.
    pub frequency_hz: [f32; 2],
    /// Fraction of the cycle a foot swings; < 0.5 gives double support (walking).
    pub swing_ratio: [f32; 2],
    /// Width of the smoothed swing/stance transition, fraction of a cycle.
    pub transition_width: f32,
}

/// Which ground the robot stands on.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum TerrainKind {
    /// One flat plane.
    Flat,
    /// The curriculum grid: rows = difficulty levels, columns = terrain types.
    Curriculum,
    /// Evaluation: 3-step 10 cm stairs.
    EvalStairs,
    /// Evaluation: a 25° slope.
    EvalSlope,
    /// Evaluation: random 4 cm bars.
    EvalBars,
    /// Evaluation: soft uneven ground (stands in for grass).
    EvalSoft,
}

/// Terrain generation and curriculum.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TerrainConfig {
    pub kind: TerrainKind,
    /// Side of a curriculum tile, m (docs/robot.md: 8 m).
    pub tile_size_m: f32,
    /// Difficulty levels (rows of the grid).
    pub levels: usize,
    /// Highest level a new robot may start at.
    pub max_init_level: usize,
    /// Height-grid spacing, m. Steps are aligned to it so stair edges are exact.
    pub resolution_m: f32,
    /// Flat border around the grid, m.
    pub border_m: f32,
    /// Slope at the top level, rad. The evaluation's slope is 25° (0.436 rad); the top
    /// levels go past it (0.5 rad, 28.6°) so the curriculum trains what is judged.
    pub max_slope_rad: f32,
    /// Step height at the top level, m.
    pub max_step_height_m: f32,
    /// Step depth, m.
    pub step_width_m: f32,
    /// Roughness amplitude at the top level, ±m.
    pub max_roughness_m: f32,
    /// Obstacle height at the top level, ±m.
    pub max_obstacle_height_m: f32,
    /// Side of the flat platform at each tile centre, m.
    pub platform_size_m: f32,
    /// Seed of the terrain's own randomness (roughness, obstacles).
    pub seed: u64,
    /// Contact stiffness of soft ground, as rapier's contact natural frequency, Hz.
    pub soft_contact_natural_frequency_hz: f32,
}

/// Per-episode domain randomization (paper, Appendix table I).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizationConfig {
    pub enabled: bool,
    /// Base centre-of-mass offset per axis, ±m.
    pub base_com_offset_m: f32,
    /// Share of episodes whose lateral (y) CoM offset is drawn from the outer half of its
    /// range, |y| in [c/2, c] either side, instead of uniformly: the robots whose CoM sits over
    /// one sole, which make most falls (`keyest_sim::randomization`). 0, the default, is
    /// the paper's uniform draw; an evaluation keeps it.
    pub lateral_com_outer_fraction: f32,
    /// Payload added to the base, kg.
    pub payload_kg: [f32; 2],
    /// The robot's friction coefficient, combined with the ground's 1.0 by `friction_combine`
    /// into the coefficient the contact uses.
    pub friction: [f32; 2],
    /// How the drawn coefficient meets the ground's 1.0: `multiply` (the drawn value is the
    /// contact's μ) or `average` (μ = (drawn + 1)/2: PhysX's default combine mode, which
    /// Isaac Gym, the paper's simulator, does not let a user change).
    pub friction_combine: FrictionCombine,
    /// Motor strength factor (scales the torque).
    pub motor_strength: [f32; 2],
    /// Kp factor.
    pub kp_factor: [f32; 2],
    /// Kd factor.
    pub kd_factor: [f32; 2],
    /// Observation latency, policy steps (inclusive range).
    pub latency_steps: [usize; 2],
    /// Whether latency also delays the policy's own previous action in its observation. A
    /// robot agent reads delayed sensors but knows the action it just sent, so false (the
    /// default) builds the frame the agent builds; true reproduces the training frame of
    /// policies trained before the two were told apart (models/key2-flat-2ms and earlier).
    pub latency_delays_prev_action: bool,
}

/// How the robot's drawn friction coefficient and the ground's combine.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum FrictionCombine {
    /// μ = drawn × 1.0: the paper's 0.25 is a true μ of 0.25.
    #[default]
    Multiply,
    /// μ = (drawn + 1.0)/2: the paper's [0.25, 1.25] is an effective [0.625, 1.125].
    Average,
}

impl FrictionCombine {
    /// The ground's own coefficient.
    pub const GROUND: f32 = 1.0;

    /// The contact's coefficient for a drawn robot coefficient.
    pub fn effective(self, drawn: f32) -> f32 {
        match self {
            FrictionCombine::Multiply => drawn * Self::GROUND,
            FrictionCombine::Average => 0.5 * (drawn + Self::GROUND),
        }
    }
}

/// How an episode's robot starts (the paper lists the initial pose among its randomized
/// parameters; legged_gym and Isaac Lab also draw the base velocities). Off: at the default
/// pose, at rest, gait phase 0. Every range is ± about that start, uniform, scaled by the
/// randomization scale; needs the native engine.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct InitialStateConfig {
    pub enabled: bool,
    /// Per joint, ± rad about the default angle (kept inside the joint's limits).
    pub joint_pos_rad: f32,
    /// Base velocity per horizontal axis, ± m/s (world).
    pub base_lin_vel_m_s: f32,
    /// Base angular velocity per axis, ± rad/s (world).
    pub base_ang_vel_rad_s: f32,
    /// Start the gait clock at a uniform phase instead of 0 (so an episode need not begin
    /// with the right foot due to lift).
    pub random_gait_phase: bool,
}

/// Pushes: every `interval_s` the base's velocity changes by a uniform draw (legged_gym's
/// `push_robots`), scaled by the randomization scale; needs the native engine.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PushConfig {
    pub enabled: bool,
    /// Time between pushes, s.
    pub interval_s: f32,
    /// Velocity change per horizontal axis, ± m/s.
    pub lin_vel_m_s: f32,
    /// Angular velocity change per axis, ± rad/s.
    pub ang_vel_rad_s: f32,
}

impl Default for InitialStateConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            joint_pos_rad: 0.1,
            base_lin_vel_m_s: 0.3,
            base_ang_vel_rad_s: 0.3,
            random_gait_phase: true,
        }
    }
}

impl Default for PushConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            interval_s: 8.0,
            lin_vel_m_s: 0.3,
            ang_vel_rad_s: 0.3,
        }
    }
}

/// Uniform observation noise, physical units, ± half-width (docs/robot.md). docs/robot.md's linear
/// velocity and height noise belong to quantities the actor does not observe (they are
/// privileged truths here), so they have no field.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    pub enabled: bool,
    /// Multiplies every noise amplitude.
    pub level: f32,
    pub joint_pos_rad: f32,
    pub joint_vel_rad_s: f32,
    pub ang_vel_rad_s: f32,
    pub gravity: f32,
}

/// A Gaussian kernel G(α, σ)(x) = α·exp(−(x/σ)²).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GaussianTerm {
    pub alpha: f32,
    pub sigma: f32,
}

/// A generalized Cauchy kernel C(α, β, σ)(x) = α / ((x/σ)^(2β) + 1).
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CauchyTerm {
    pub alpha: f32,
    pub beta: u32,
    pub sigma: f32,
}

/// r_p = α·clamp(v·c / ‖c‖², 0, 1) over the planar command c and base velocity v, for
/// ‖c‖ ≥ `min_command_m_s`; α when the command is smaller (standing: the tracking kernel judges
/// it). Linear in the velocity made good, so a robot standing still under any command is paid
/// α/‖c‖ per m/s it moves along it.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ProgressTerm {
    pub alpha: f32,
    /// Planar commands slower than this count as standing, m/s.
    pub min_command_m_s: f32,
}

/// Reward terms of the paper's section II-C, with its printed coefficients as defaults.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// r_v = G(0.1, 0.02)(‖v* − v‖), base linear velocity tracking.
    pub lin_vel: GaussianTerm,
    /// r_ω = G(0.1, 0.02)(‖ω* − ω‖), base angular velocity tracking.
    pub ang_vel: GaussianTerm,
    /// r_r = G(0.1, 0.0025)(1 − R₂₂²), base orientation.
    pub orientation: GaussianTerm,
    /// r_h = G(0.2, 0.02)(|h* − h|), base height.
    pub base_height: GaussianTerm,
    /// r_eVel = C(0.1, 1, 0.08)(Σ Q_v·V), foot speed in stance, m/s. The paper prints
    /// σ = 8 without a unit; on m/s that kernel is flat over every speed a foot reaches
    /// (C ≥ 0.098 up to 1 m/s), so σ is read as 8 cm/s: a stance foot slipping at 8 cm/s
    /// earns half the term.
    pub gait_foot_vel: CauchyTerm,
    /// r_eFrc = C(0.1, 1, 8)(Σ Q_f·F), foot force in swing, N.
    pub gait_foot_force: CauchyTerm,
    /// r_i = C(0.1, 3, 0.2)(‖F_t − F_{t−1}‖ / mg), impact.
    pub impact: CauchyTerm,
    /// r_τ = C(0.1, 2, 160)(‖τ_t − τ_{t−1}‖), torque smoothness, N·m.
    pub torque_smoothness: CauchyTerm,
    /// r_q̇ = C(0.1, 1, 8)(‖q̇_t − q̇_{t−1}‖ / ‖v‖), joint velocity smoothness.
    pub joint_vel_smoothness: CauchyTerm,
    /// r_CoT = C(0.1, 3, 1.6)(Σ|τ·q̇| / (mg‖v‖)), cost of transport.
    pub cost_of_transport: CauchyTerm,
    /// Progress along the planar command, not in the paper (off by default): pays for the
    /// share of the command's speed made good along its direction, so its gradient does not
    /// vanish where the tracking kernel's does (a robot standing still under a −1 m/s command).
    pub lin_vel_progress: ProgressTerm,
    /// ‖v‖ in the q̇-smoothness and CoT denominators is floored here, m/s (standing still
    /// would divide by zero).
    pub speed_floor_m_s: f32,
    /// Foot forces in rewards are clipped here, N (a wedged foot reads 10⁴ N; docs/sim.md).
    pub contact_force_clip_n: f32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            dt_s: 0.001,
            substeps: 10,
            solver_iterations: 1,
            armature_kg_m2: 0.01,
            joint_damping_nms: 0.0,
            self_collisions: false,
            proximity_culling_m: 0.1,
            joint_limit_margin_rad: 0.1,
            gravity_m_s2: 9.81,
            backend: Backend::Native,
            contact_natural_frequency_hz: 60.0,
            contact_damping_ratio: 10.0,
            contact_allowed_penetration_m: 0.0,
            contact_iterations: 2,
        }
    }
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            kp_nm_rad: [100.0, 80.0, 240.0, 240.0, 80.0, 80.0],
            kd_nms_rad: [1.0, 1.0, 2.5, 4.0, 1.6, 1.6],
            action_scale: [0.05, 0.1, 0.35, 0.5, 0.2, 0.1],
            default_angle_rad: [0.0, -0.08, -0.4, 0.95, -0.44, 0.04],
            action_clip: 10.0,
        }
    }
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            length_s: 20.0,
            init_base_height_m: 0.72,
            base_height_target_m: 0.71,
            fall_height_m: 0.40,
            fall_tilt_rad: 1.0,
            forbidden_contact_links: ["TORSO", "UPPERARM_R", "UPPERARM_L", "ILIUM_R", "ILIUM_L"]
                .into_iter()
                .chain(["ISCHIUM_R", "ISCHIUM_L", "THIGH_R", "THIGH_L"])
                .map(String::from)
                .collect(),
            spawn_offset_m: 1.0,
        }
    }
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            lin_vel_x_m_s: [-1.0, 1.5],
            lin_vel_y_m_s: [-0.3, 0.3],
            yaw_rate_rad_s: [-0.4, 0.4],
            resample_interval_s: 10.0,
            single_axis_fraction: 0.0,
        }
    }
}

impl Default for GaitConfig {
    fn default() -> Self {
        Self {
            frequency_hz: [1.5, 1.5],
            swing_ratio: [0.4, 0.4],
            transition_width: 0.02,
        }
    }
}

impl Default for TerrainConfig {
    fn default() -> Self {
        Self {
            kind: TerrainKind::Curriculum,
            tile_size_m: 8.0,
            levels: 10,
            max_init_level: 3,
            resolution_m: 0.05,
            border_m: 4.0,
            max_slope_rad: 0.5,
            max_step_height_m: 0.15,
            step_width_m: 0.3,
            max_roughness_m: 0.05,
            max_obstacle_height_m: 0.15,
            platform_size_m: 2.0,
            seed: 0,
            soft_contact_natural_frequency_hz: 6.0,
        }
    }
}

impl Default for RandomizationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            base_com_offset_m: 0.15,
            lateral_com_outer_fraction: 0.0,
            payload_kg: [-2.0, 12.5],
            friction: [0.25, 1.25],
            friction_combine: FrictionCombine::Multiply,
            motor_strength: [0.8, 1.2],
            kp_factor: [0.9, 1.1],
            kd_factor: [0.9, 1.1],
            latency_steps: [0, 2],
            latency_delays_prev_action: false,
        }
    }
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            level: 1.0,
            joint_pos_rad: 0.01,
            joint_vel_rad_s: 0.5,
            ang_vel_rad_s: 0.5,
            gravity: 0.05,
        }
    }
}

const fn g(alpha: f32, sigma: f32) -> GaussianTerm {
    GaussianTerm { alpha, sigma }
}
const fn c(alpha: f32, beta: u32, sigma: f32) -> CauchyTerm {
    CauchyTerm { alpha, beta, sigma }
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            lin_vel: g(0.1, 0.02),
            ang_vel: g(0.1, 0.02),
            orientation: g(0.1, 0.0025),
            base_height: g(0.2, 0.02),
            gait_foot_vel: c(0.1, 1, 0.08),
            gait_foot_force: c(0.1, 1, 8.0),
            impact: c(0.1, 3, 0.2),
            torque_smoothness: c(0.1, 2, 160.0),
            joint_vel_smoothness: c(0.1, 1, 8.0),
            cost_of_transport: c(0.1, 3, 1.6),
            lin_vel_progress: ProgressTerm {
                alpha: 0.0,
                min_command_m_s: 0.1,
            },
            speed_floor_m_s: 0.1,
            contact_force_clip_n: 1500.0,
        }
    }
}

struct Check<'a>(&'a mut Vec<ConfigError>);

impl Check<'_> {
    fn that(&mut self, ok: bool, field: &str, value: impl std::fmt::Debug, why: &str) {
        if !ok {
            self.0.push(ConfigError::OutOfRange {
                field: field.to_string(),
                value: format!("{value:?}"),
                why: why.to_string(),
            });
        }
    }
    fn positive(&mut self, v: f32, field: &str) {
        self.that(
            v.is_finite() && v > 0.0,
            field,
            v,
            "must be a finite number > 0",
        );
    }
    fn non_negative(&mut self, v: f32, field: &str) {
        self.that(
            v.is_finite() && v >= 0.0,
            field,
            v,
            "must be a finite number ≥ 0",
        );
    }
    fn range(&mut self, r: [f32; 2], field: &str) {
        self.that(
            r[0].is_finite() && r[1].is_finite() && r[0] <= r[1],
            field,
            r,
            "must be [low, high] with low ≤ high",
        );
    }
    fn gaussian(&mut self, t: GaussianTerm, field: &str) {
        self.non_negative(t.alpha, &format!("{field}.alpha"));
        self.positive(t.sigma, &format!("{field}.sigma"));
    }
    fn cauchy(&mut self, t: CauchyTerm, field: &str) {
        self.non_negative(t.alpha, &format!("{field}.alpha"));
        self.positive(t.sigma, &format!("{field}.sigma"));
        self.that(t.beta >= 1, &format!("{field}.beta"), t.beta, "must be ≥ 1");
    }
}

impl SimConfig {
    /// Parses and validates TOML text; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: SimConfig = parse_toml(text, origin)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The config file's, or the built-in defaults without one.
    pub fn from_file_or_default(path: Option<&Path>) -> Result<Self, ConfigError> {
        path.map_or_else(|| Ok(Self::default()), Self::from_file)
    }

    /// Reads and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let cfg: SimConfig = read_toml(path)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The configuration as TOML (every field, defaults included).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// The control constants a policy trained in this configuration must be driven with
    /// (per joint: the six of a leg, for both legs).
    pub fn control_constants(&self) -> keyest_proto::control::ControlConstants {
        let legs = |v: &[f32; 6]| std::array::from_fn(|k| v[k % 6]);
        let c = &self.control;
        keyest_proto::control::ControlConstants {
            default_angle_rad: legs(&c.default_angle_rad),
            action_scale: legs(&c.action_scale),
            kp_nm_rad: legs(&c.kp_nm_rad),
            kd_nms_rad: legs(&c.kd_nms_rad),
            action_clip: c.action_clip,
            policy_hz: 1.0 / self.policy_dt_s(),
            pd_hz: 1.0 / self.physics.dt_s,
            gait_frequency_hz: self.gait.frequency_hz,
            swing_ratio: self.gait.swing_ratio,
            layout_sha256: keyest_proto::control::layout_sha256(),
        }
    }

    /// Policy step, s.
    pub fn policy_dt_s(&self) -> f32 {
        self.physics.dt_s * self.physics.substeps as f32
    }

    /// Episode length in policy steps.
    pub fn episode_steps(&self) -> usize {
        (self.episode.length_s / self.policy_dt_s()).round() as usize
    }

    /// Checks every range; the first error names its field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut errors = Vec::new();
        let mut ck = Check(&mut errors);
        let p = &self.physics;
        ck.that(
            p.dt_s.is_finite() && p.dt_s > 0.0 && p.dt_s <= 0.01,
            "physics.dt_s",
            p.dt_s,
            "must be in (0, 0.01] s",
        );
        ck.that(
            p.substeps >= 1,
            "physics.substeps",
            p.substeps,
            "must be ≥ 1",
        );
        ck.that(
            (1..=64).contains(&p.solver_iterations),
            "physics.solver_iterations",
            p.solver_iterations,
            "must be in 1..=64",
        );
        ck.non_negative(p.armature_kg_m2, "physics.armature_kg_m2");
        ck.non_negative(p.joint_damping_nms, "physics.joint_damping_nms");
        ck.positive(p.gravity_m_s2, "physics.gravity_m_s2");
        ck.non_negative(p.proximity_culling_m, "physics.proximity_culling_m");
        ck.non_negative(p.joint_limit_margin_rad, "physics.joint_limit_margin_rad");
        ck.positive(
            p.contact_natural_frequency_hz,
            "physics.contact_natural_frequency_hz",
        );
        ck.positive(p.contact_damping_ratio, "physics.contact_damping_ratio");
        ck.non_negative(
            p.contact_allowed_penetration_m,
            "physics.contact_allowed_penetration_m",
        );
        ck.that(
            (1..=64).contains(&p.contact_iterations),
            "physics.contact_iterations",
            p.contact_iterations,
            "must be in 1..=64",
        );
        let c = &self.control;
        for i in 0..6 {
            ck.non_negative(c.kp_nm_rad[i], &format!("control.kp_nm_rad[{i}]"));
            ck.non_negative(c.kd_nms_rad[i], &format!("control.kd_nms_rad[{i}]"));
            ck.non_negative(c.action_scale[i], &format!("control.action_scale[{i}]"));
            ck.that(
                c.default_angle_rad[i].is_finite(),
                &format!("control.default_angle_rad[{i}]"),
                c.default_angle_rad[i],
                "must be finite",
            );
        }
        ck.positive(c.action_clip, "control.action_clip");
        let e = &self.episode;
        ck.positive(e.length_s, "episode.length_s");
        ck.positive(e.init_base_height_m, "episode.init_base_height_m");
        ck.positive(e.base_height_target_m, "episode.base_height_target_m");
        ck.non_negative(e.fall_height_m, "episode.fall_height_m");
        ck.positive(e.fall_tilt_rad, "episode.fall_tilt_rad");
        ck.non_negative(e.spawn_offset_m, "episode.spawn_offset_m");
        let m = &self.commands;
        ck.range(m.lin_vel_x_m_s, "commands.lin_vel_x_m_s");
        ck.range(m.lin_vel_y_m_s, "commands.lin_vel_y_m_s");
        ck.range(m.yaw_rate_rad_s, "commands.yaw_rate_rad_s");
        ck.positive(m.resample_interval_s, "commands.resample_interval_s");
        ck.that(
            (0.0..=1.0).contains(&m.single_axis_fraction),
            "commands.single_axis_fraction",
            m.single_axis_fraction,
            "must be in [0, 1]",
        );
        let gc = &self.gait;
        ck.range(gc.frequency_hz, "gait.frequency_hz");
        ck.positive(gc.frequency_hz[0], "gait.frequency_hz[0]");
        ck.range(gc.swing_ratio, "gait.swing_ratio");
        ck.that(
            gc.swing_ratio[0] > 0.0 && gc.swing_ratio[1] < 1.0,
            "gait.swing_ratio",
            gc.swing_ratio,
            "must lie inside (0, 1)",
        );
        ck.positive(gc.transition_width, "gait.transition_width");
        let t = &self.terrain;
        ck.positive(t.tile_size_m, "terrain.tile_size_m");
        ck.that(t.levels >= 1, "terrain.levels", t.levels, "must be ≥ 1");
        ck.that(
            t.max_init_level < t.levels.max(1),
            "terrain.max_init_level",
            t.max_init_level,
            "must be below terrain.levels",
        );
        ck.that(
            t.resolution_m.is_finite() && t.resolution_m >= 0.01 && t.resolution_m <= 0.5,
            "terrain.resolution_m",
            t.resolution_m,
            "must be in [0.01, 0.5] m",
        );
        ck.non_negative(t.border_m, "terrain.border_m");
        ck.that(
            (0.0..1.2).contains(&t.max_slope_rad),
            "terrain.max_slope_rad",
            t.max_slope_rad,
            "must be in [0, 1.2) rad",
        );
        ck.non_negative(t.max_step_height_m, "terrain.max_step_height_m");
        ck.positive(t.step_width_m, "terrain.step_width_m");
        ck.non_negative(t.max_roughness_m, "terrain.max_roughness_m");
        ck.non_negative(t.max_obstacle_height_m, "terrain.max_obstacle_height_m");
        ck.that(
            t.platform_size_m >= 0.0 && t.platform_size_m < t.tile_size_m,
            "terrain.platform_size_m",
            t.platform_size_m,
            "must be in [0, tile_size_m)",
        );
        ck.positive(
            t.soft_contact_natural_frequency_hz,
            "terrain.soft_contact_natural_frequency_hz",
        );
        let r = &self.randomization;
        ck.non_negative(r.base_com_offset_m, "randomization.base_com_offset_m");
        ck.that(
            (0.0..=1.0).contains(&r.lateral_com_outer_fraction),
            "randomization.lateral_com_outer_fraction",
            r.lateral_com_outer_fraction,
            "must be in [0, 1]",
        );
        ck.range(r.payload_kg, "randomization.payload_kg");
        ck.range(r.friction, "randomization.friction");
        ck.that(
            r.friction[0] >= 0.0,
            "randomization.friction",
            r.friction,
            "must be ≥ 0",
        );
        for (v, name) in [
            (r.motor_strength, "randomization.motor_strength"),
            (r.kp_factor, "randomization.kp_factor"),
            (r.kd_factor, "randomization.kd_factor"),
        ] {
            ck.range(v, name);
            ck.that(v[0] >= 0.0, name, v, "must be ≥ 0");
        }
        ck.that(
            r.latency_steps[0] <= r.latency_steps[1] && r.latency_steps[1] <= 10,
            "randomization.latency_steps",
            r.latency_steps,
            "must be [low, high] with low ≤ high ≤ 10",
        );
        let i = &self.initial_state;
        ck.non_negative(i.joint_pos_rad, "initial_state.joint_pos_rad");
        ck.non_negative(i.base_lin_vel_m_s, "initial_state.base_lin_vel_m_s");
        ck.non_negative(i.base_ang_vel_rad_s, "initial_state.base_ang_vel_rad_s");
        let u = &self.pushes;
        ck.positive(u.interval_s, "pushes.interval_s");
        ck.non_negative(u.lin_vel_m_s, "pushes.lin_vel_m_s");
        ck.non_negative(u.ang_vel_rad_s, "pushes.ang_vel_rad_s");
        for (on, name) in [
            (i.enabled, "initial_state.enabled"),
            (u.enabled, "pushes.enabled"),
        ] {
            ck.that(
                !on || p.backend == Backend::Native,
                name,
                on,
                "needs physics.backend = \"native\" (rapier's reference cannot write its state)",
            );
        }
        let n = &self.noise;
        for (v, name) in [
            (n.level, "noise.level"),
            (n.joint_pos_rad, "noise.joint_pos_rad"),
            (n.joint_vel_rad_s, "noise.joint_vel_rad_s"),
            (n.ang_vel_rad_s, "noise.ang_vel_rad_s"),
            (n.gravity, "noise.gravity"),
        ] {
            ck.non_negative(v, name);
        }
        let w = &self.rewards;
        ck.gaussian(w.lin_vel, "rewards.lin_vel");
        ck.gaussian(w.ang_vel, "rewards.ang_vel");
        ck.gaussian(w.orientation, "rewards.orientation");
        ck.gaussian(w.base_height, "rewards.base_height");
        ck.cauchy(w.gait_foot_vel, "rewards.gait_foot_vel");
        ck.cauchy(w.gait_foot_force, "rewards.gait_foot_force");
        ck.cauchy(w.impact, "rewards.impact");
        ck.cauchy(w.torque_smoothness, "rewards.torque_smoothness");
        ck.cauchy(w.joint_vel_smoothness, "rewards.joint_vel_smoothness");
        ck.cauchy(w.cost_of_transport, "rewards.cost_of_transport");
        ck.non_negative(w.lin_vel_progress.alpha, "rewards.lin_vel_progress.alpha");
        ck.positive(
            w.lin_vel_progress.min_command_m_s,
            "rewards.lin_vel_progress.min_command_m_s",
        );
        ck.positive(w.speed_floor_m_s, "rewards.speed_floor_m_s");
        ck.positive(w.contact_force_clip_n, "rewards.contact_force_clip_n");
        match errors.into_iter().next() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}
