//! The evaluation protocol of the paper's section III-D, in simulation.
//!
//! Every test runs the policy's deterministic mean action under the run's own training
//! randomization and observation noise, from envs seeded with one fixed evaluation seed, so
//! every policy meets the same robots, frictions and latencies.
//!
//! - **Tracking** (`protocol/tracking.rs`): random constant commands, each held for `tracking_duration_s` on flat ground
//!   from a fresh reset; RMS of commanded minus measured base velocity (base frame), sagittal
//!   (x) and coronal (y) apart and planar together, over every upright step. A trial that falls
//!   ends there; the fall fraction is reported beside the error.
//! - **Orientation**: the template command trajectory ([`template_command`], 60 s of steps and
//!   ramps) on flat ground; RMS of ‖g_b − (0, 0, −1)‖ (projected gravity, noise-free) over
//!   upright steps. The measured velocities are kept at `band_rate_hz` for the figure.
//! - **Traversal**: `traversal_trials` trials on each evaluation strip (stairs, slope, bars,
//!   soft ground; `keyest_sim::terrain::eval`) with a forward command. Success: the base passes
//!   the goal line within the time limit without a fall or forbidden contact
//!   ([`TraversalJudge`]).
//! - **Estimates**: RMS error of each explicit estimate against its privileged truth (physical
//!   units) over the tracking steps.

use crate::driver::Driver;
use crate::AnalysisError;
use keyest_learner::metrics::IterationMetrics;
use keyest_policy::PolicyWeights;
use keyest_proto::privileged;
use keyest_sim::config::{SimConfig, TerrainKind};
use keyest_sim::env::{Command, EndReason};
use keyest_sim::terrain::eval as strip;
use keyest_sim::{EnvShared, VecEnv};
use serde::{Deserialize, Serialize};

mod tracking;
pub use tracking::{tracking, TrackingResult, TrackingTrial, TrialParams, SETTLE_S};

/// Every number of the protocol, with its default and source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Seed of every evaluation env and of the command draw (fixed across policies).
    pub seed: u64,
    /// Envs stepped in parallel.
    pub num_envs: usize,
    /// Random constant commands. Paper III-D: 1024.
    pub tracking_commands: usize,
    /// Duration of each command, s. Paper III-D: 10 s.
    pub tracking_duration_s: f32,
    /// Sagittal command range, m/s: the training range cut at the paper's 1.2 m/s.
    pub tracking_lin_vel_x_m_s: [f32; 2],
    /// Coronal command range, m/s: the training range (FACTS).
    pub tracking_lin_vel_y_m_s: [f32; 2],
    /// Trials of the template trajectory, each a different randomized robot.
    pub template_trials: usize,
    /// Template samples kept per second for the velocity-band figure.
    pub band_rate_hz: f32,
    /// Traversal trials per terrain. Paper III-D: 20.
    pub traversal_trials: usize,
    /// Forward command on the evaluation strips, m/s.
    pub traversal_speed_m_s: f32,
    /// Time allowed to pass the goal line, s (the 10 m from start to goal take 20 s at 0.5 m/s).
    pub traversal_time_limit_s: f32,
    /// Fraction of the sim config's randomization ranges the evaluated robots are drawn from
    /// (`keyest_sim::Env::set_randomization_scale`): 1 is the paper's protocol; a policy
    /// trained with the randomization curriculum is also judged at the scale it reached.
    pub randomization_scale: f32,
    /// Start every trial at a uniform gait phase instead of 0 (still at the default pose, at
    /// rest): a policy a robot agent may hand a stride at any moment is judged from all of them.
    pub random_start_phase: bool,
    /// Draw each tracking trial's robot, start and noise from its own seed (the evaluation
    /// seed and the trial's index) instead of from the env that runs it: two policies then
    /// meet the same robot in every trial, whichever env a trial lands in and whenever the
    /// trials before it fell, and an A/B's difference carries no robot-draw noise. Off by
    /// default: the draws figures were measured with.
    pub paired_trials: bool,
    /// Blend the policy's action with the mirror image of its action on the mirrored history
    /// (`Driver::mirror_weight`): 0 (the default) the policy as a robot runs it, 1 its mirror
    /// image, ½ the symmetric average. Measures what the policy's left–right asymmetry does.
    pub mirror_weight: f32,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            seed: 20_240_917,
            num_envs: 64,
            tracking_commands: 1024,
            tracking_duration_s: 10.0,
            tracking_lin_vel_x_m_s: [-1.0, 1.2],
            tracking_lin_vel_y_m_s: [-0.3, 0.3],
            template_trials: 8,
            band_rate_hz: 10.0,
            traversal_trials: 20,
            traversal_speed_m_s: 0.5,
            traversal_time_limit_s: 30.0,
            randomization_scale: 1.0,
            random_start_phase: false,
            paired_trials: false,
            mirror_weight: 0.0,
        }
    }
}

impl EvalConfig {
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let bad = |what: &str| Err(AnalysisError::Invalid(format!("eval config: {what}")));
        if self.num_envs == 0 {
            return bad("num_envs must be at least 1");
        }
        if self.tracking_commands == 0 || self.template_trials == 0 || self.traversal_trials == 0 {
            return bad(
                "tracking_commands, template_trials and traversal_trials must be at least 1",
            );
        }
        for (v, name) in [
            (self.tracking_duration_s, "tracking_duration_s"),
            (self.band_rate_hz, "band_rate_hz"),
            (self.traversal_speed_m_s, "traversal_speed_m_s"),
            (self.traversal_time_limit_s, "traversal_time_limit_s"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(&format!("{name} must be a positive number, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.randomization_scale) {
            return bad(&format!(
                "randomization_scale must be in [0, 1], got {}",
                self.randomization_scale
            ));
        }
        if !(0.0..=1.0).contains(&self.mirror_weight) {
            return bad(&format!(
                "mirror_weight must be in [0, 1], got {}",
                self.mirror_weight
            ));
        }
        for (r, name) in [
            (self.tracking_lin_vel_x_m_s, "tracking_lin_vel_x_m_s"),
            (self.tracking_lin_vel_y_m_s, "tracking_lin_vel_y_m_s"),
        ] {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1]) {
                return bad(&format!("{name} must be [low, high] with low <= high"));
            }
        }
        Ok(())
    }
}

/// Version of what [`evaluate`] measures; bump when a metric changes.
pub const PROTOCOL_VERSION: u32 = 1;

/// Length of the template command trajectory, s.
pub const TEMPLATE_DURATION_S: f32 = 60.0;

/// The template command (sagittal, coronal m/s) at time `t_s`: rest, a step to 0.5, a ramp to
/// 1.0, hold, a step to rest, a ramp to −0.5 (backwards), rest, a 0.3 m/s sidestep, rest.
pub fn template_command(t_s: f32) -> [f32; 2] {
    let ramp = |t: f32, t0: f32, t1: f32, v0: f32, v1: f32| v0 + (v1 - v0) * (t - t0) / (t1 - t0);
    match t_s {
        t if t < 5.0 => [0.0, 0.0],
        t if t < 15.0 => [0.5, 0.0],
        t if t < 25.0 => [ramp(t, 15.0, 25.0, 0.5, 1.0), 0.0],
        t if t < 30.0 => [1.0, 0.0],
        t if t < 35.0 => [0.0, 0.0],
        t if t < 45.0 => [ramp(t, 35.0, 45.0, 0.0, -0.5), 0.0],
        t if t < 50.0 => [0.0, 0.0],
        t if t < 55.0 => [0.0, 0.3],
        _ => [0.0, 0.0],
    }
}

/// Root mean square of values pushed one at a time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Rms {
    pub sum_sq: f64,
    pub count: usize,
}

impl Rms {
    pub fn push(&mut self, x: f64) {
        self.sum_sq += x * x;
        self.count += 1;
    }
    pub fn merge(&mut self, o: &Rms) {
        self.sum_sq += o.sum_sq;
        self.count += o.count;
    }
    /// The RMS; 0 with no samples.
    pub fn value(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.sum_sq / self.count as f64).sqrt()
        }
    }
}

/// Orientation fluctuation: distance of the projected gravity from its upright value (0, 0, −1).
pub fn orientation_deviation(projected_gravity: [f32; 3]) -> f64 {
    let [x, y, z] = projected_gravity.map(|v| v as f64);
    (x * x + y * y + (z + 1.0) * (z + 1.0)).sqrt()
}

/// The paper's final reward level: mean return of the last 10 training episodes, read from the
/// run's last iteration; None for an empty run.
pub fn final_reward(metrics: &[IterationMetrics]) -> Option<f64> {
    metrics.last().map(|m| m.mean_return_last10)
}

/// How one traversal trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum TraversalOutcome {
    /// The base passed the goal line after this many seconds.
    Success { time_s: f32 },
    /// The episode failed (fall or forbidden contact) with the base this far along the strip, m.
    Failed { x_m: f32 },
    /// The time limit (or the strip's edge) came first; the farthest point reached, m.
    TimedOut { max_x_m: f32 },
}

impl TraversalOutcome {
    pub fn is_success(&self) -> bool {
        matches!(self, TraversalOutcome::Success { .. })
    }
}

/// The success criterion, fed one policy step at a time.
#[derive(Debug, Clone)]
pub struct TraversalJudge {
    pub goal_x_m: f32,
    pub time_limit_s: f32,
    pub policy_dt_s: f32,
    steps: usize,
    max_x_m: f32,
}

impl TraversalJudge {
    pub fn new(goal_x_m: f32, time_limit_s: f32, policy_dt_s: f32) -> Self {
        Self {
            goal_x_m,
            time_limit_s,
            policy_dt_s,
            steps: 0,
            max_x_m: f32::NEG_INFINITY,
        }
    }

    /// One step: the base's position along the strip after it (m), and why the episode ended
    /// there if it did. Returns the outcome once the trial is decided.
    pub fn observe(&mut self, x_m: f32, ended: Option<EndReason>) -> Option<TraversalOutcome> {
        self.steps += 1;
        let t = self.steps as f32 * self.policy_dt_s;
        match ended {
            Some(EndReason::Fall | EndReason::ForbiddenContact | EndReason::NonFinite) => {
                return Some(TraversalOutcome::Failed { x_m });
            }
            Some(EndReason::TimeOut | EndReason::OutOfBounds) => {
                return Some(TraversalOutcome::TimedOut {
                    max_x_m: self.max_x_m.max(x_m),
                });
            }
            None => {}
        }
        self.max_x_m = self.max_x_m.max(x_m);
        if x_m >= self.goal_x_m {
            Some(TraversalOutcome::Success { time_s: t })
        } else if t >= self.time_limit_s {
            Some(TraversalOutcome::TimedOut {
                max_x_m: self.max_x_m,
            })
        } else {
            None
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TemplateResult {
    pub rms_orientation: f64,
    /// The same per trial (the box plot's samples).
    pub rms_orientation_per_trial: Vec<f64>,
    /// Time each trial stayed up, s (the template's length when it never fell).
    pub upright_s: Vec<f32>,
    /// Sample times of the band, s.
    pub t_s: Vec<f32>,
    /// Template command at those times, sagittal and coronal, m/s.
    pub command_m_s: Vec<[f32; 2]>,
    /// Measured sagittal velocity per trial at those times (None after a fall), m/s.
    pub measured_x_m_s: Vec<Vec<Option<f32>>>,
}

/// A body's world position, for the snapshot figure.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LinkPoint {
    pub name: String,
    pub position_m: [f32; 3],
}

/// The robot on a strip: its links at trial 0's farthest point, the strip's centre-line profile.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Snapshot {
    pub links: Vec<LinkPoint>,
    /// The base's up axis (world), for the torso in the drawing.
    pub base_up: [f32; 3],
    /// (x along the strip, height) of the centre line, m.
    pub profile_m: Vec<[f32; 2]>,
    pub strip_origin_m: [f32; 2],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TraversalResult {
    pub terrain: String,
    pub outcomes: Vec<TraversalOutcome>,
    pub success_rate: f64,
    pub snapshot: Snapshot,
}

/// Everything the protocol measured for one weights file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Evaluation {
    /// [`PROTOCOL_VERSION`] of the code that measured it (a cached evaluation of another
    /// version is measured again).
    #[serde(default)]
    pub protocol_version: u32,
    pub variant: String,
    pub weights_sha256: String,
    pub policy_version: u64,
    pub config: EvalConfig,
    /// Mean return of the last 10 training episodes, when the run's metrics were given.
    pub final_reward: Option<f64>,
    pub tracking: TrackingResult,
    pub template: TemplateResult,
    pub traversal: Vec<TraversalResult>,
    pub wall_s: f64,
}

/// The evaluation strips and their names in the table (paper: stair, slope, metal, grass).
pub const EVAL_TERRAINS: [(TerrainKind, &str); 4] = [
    (TerrainKind::EvalStairs, "stairs"),
    (TerrainKind::EvalSlope, "slope"),
    (TerrainKind::EvalBars, "bars"),
    (TerrainKind::EvalSoft, "soft"),
];

/// The run's sim config made fit for evaluation on `kind`: no command resampling, episodes
/// longer than any test.
fn eval_sim(base: &SimConfig, cfg: &EvalConfig, kind: TerrainKind) -> SimConfig {
    let mut s = base.clone();
    s.terrain.kind = kind;
    let longest = cfg
        .tracking_duration_s
        .max(cfg.traversal_time_limit_s)
        .max(TEMPLATE_DURATION_S);
    s.episode.length_s = longest + 1.0;
    s.commands.resample_interval_s = 10.0 * s.episode.length_s;
    // Every trial starts at the default pose, at rest, at gait phase 0 (or a uniform one when
    // asked), and is never pushed: one start for every policy, whatever its training drew.
    s.initial_state = keyest_sim::config::InitialStateConfig {
        enabled: cfg.random_start_phase,
        joint_pos_rad: 0.0,
        base_lin_vel_m_s: 0.0,
        base_ang_vel_rad_s: 0.0,
        random_gait_phase: true,
    };
    s.pushes.enabled = false;
    s
}

fn driver(
    weights: &PolicyWeights,
    sim: SimConfig,
    cfg: &EvalConfig,
    n: usize,
    seed: u64,
) -> Result<Driver, AnalysisError> {
    let shared = EnvShared::wukong4(sim)?;
    let mut env = VecEnv::new(shared, n, seed)?;
    if cfg.randomization_scale < 1.0 {
        // The robots of construction were drawn from the full ranges: draw them again.
        env.set_randomization_scale(cfg.randomization_scale);
        for e in env.envs_mut() {
            e.reset()?;
        }
    }
    let mut d = Driver::new(weights.clone(), env);
    d.mirror_weight = cfg.mirror_weight;
    Ok(d)
}

fn command(env: &keyest_sim::Env, v: [f32; 2]) -> Command {
    Command {
        lin_vel_x_m_s: v[0],
        lin_vel_y_m_s: v[1],
        yaw_rate_rad_s: 0.0,
        ..env.command
    }
}

/// Measured base-frame planar velocity of an env, m/s (the privileged truth, unscaled).
fn base_velocity(env: &keyest_sim::Env) -> [f32; 2] {
    let f = &privileged::FIELDS[privileged::BASE_LIN_VEL];
    let p = env.privileged();
    [p[f.offset] / f.scale, p[f.offset + 1] / f.scale]
}

/// Orientation fluctuation on the template trajectory.
pub fn template(
    weights: &PolicyWeights,
    base: &SimConfig,
    cfg: &EvalConfig,
) -> Result<TemplateResult, AnalysisError> {
    let sim = eval_sim(base, cfg, TerrainKind::Flat);
    let dt = sim.policy_dt_s();
    let steps = (TEMPLATE_DURATION_S / dt).round() as usize;
    let every = ((1.0 / cfg.band_rate_hz) / dt).round().max(1.0) as usize;
    let n = cfg.template_trials;
    let mut d = driver(weights, sim, cfg, n, cfg.seed ^ 0x7E3F)?;
    let mut up = vec![true; n];
    let mut upright_s = vec![TEMPLATE_DURATION_S; n];
    let mut rms = vec![Rms::default(); n];
    let mut out = TemplateResult {
        rms_orientation: 0.0,
        rms_orientation_per_trial: Vec::new(),
        upright_s: Vec::new(),
        t_s: Vec::new(),
        command_m_s: Vec::new(),
        measured_x_m_s: vec![Vec::new(); n],
    };
    for k in 0..steps {
        let t = k as f32 * dt;
        let c = template_command(t);
        for e in 0..n {
            let cmd = command(&d.env.envs()[e], c);
            d.set_command(e, cmd);
        }
        let (_, s) = d.step(false)?;
        let sample = k % every == 0;
        if sample {
            out.t_s.push(t);
            out.command_m_s.push(c);
        }
        for e in 0..n {
            if up[e] && s.terminated[e] {
                up[e] = false;
                upright_s[e] = k as f32 * dt;
            }
            let env = &d.env.envs()[e];
            if up[e] {
                rms[e].push(orientation_deviation(env.imu().0));
            }
            if sample {
                out.measured_x_m_s[e].push(up[e].then(|| base_velocity(env)[0]));
            }
        }
        if up.iter().all(|u| !u) {
            break;
        }
    }
    let mut pooled = Rms::default();
    for r in &rms {
        pooled.merge(r);
    }
    out.rms_orientation = pooled.value();
    out.rms_orientation_per_trial = rms.iter().map(Rms::value).collect();
    out.upright_s = upright_s;
    Ok(out)
}

impl Snapshot {
    /// The robot's pose in `env`: base up vector and link positions.
    fn pose_of(&mut self, env: &keyest_sim::Env) {
        let (pose, _, _) = env.base_state();
        let up = pose.rotation * rapier3d::math::Vector::Z;
        self.base_up = [up.x, up.y, up.z];
        self.links = env
            .link_poses()
            .into_iter()
            .map(|(name, p)| LinkPoint {
                name: name.to_string(),
                position_m: [p.translation.x, p.translation.y, p.translation.z],
            })
            .collect();
    }

    /// The strip's height profile along its centre line, every 5 cm.
    fn profile_of(&mut self, terrain: &keyest_sim::terrain::Terrain, border: f32) {
        let mut x = 0.0;
        while x <= strip::LENGTH_M {
            self.profile_m
                .push([x, terrain.height_at(border + x, self.strip_origin_m[1])]);
            x += 0.05;
        }
    }
}

/// Traversal success on each evaluation strip.
pub fn traversal(
    weights: &PolicyWeights,
    base: &SimConfig,
    cfg: &EvalConfig,
) -> Result<Vec<TraversalResult>, AnalysisError> {
    let mut results = Vec::new();
    for (kind, name) in EVAL_TERRAINS {
        let sim = eval_sim(base, cfg, kind);
        let dt = sim.policy_dt_s();
        let border = sim.terrain.border_m;
        let n = cfg.traversal_trials;
        let mut d = driver(weights, sim, cfg, n, cfg.seed ^ 0x5_7A1E)?;
        for e in 0..n {
            let c = command(&d.env.envs()[e], [cfg.traversal_speed_m_s, 0.0]);
            d.set_command(e, c);
        }
        let mut judges: Vec<TraversalJudge> = (0..n)
            .map(|_| TraversalJudge::new(strip::GOAL_X_M, cfg.traversal_time_limit_s, dt))
            .collect();
        let mut outcomes: Vec<Option<TraversalOutcome>> = vec![None; n];
        let mut snapshot = Snapshot {
            strip_origin_m: [border, border + strip::WIDTH_M * 0.5],
            ..Default::default()
        };
        let mut best_x = f32::NEG_INFINITY;
        while outcomes.iter().any(Option::is_none) {
            // Trial 0's pose at its farthest point so far: read before a fall resets it.
            let env0 = &d.env.envs()[0];
            let x0 = env0.base_xy()[0] - border;
            if outcomes[0].is_none() && x0 > best_x {
                best_x = x0;
                snapshot.pose_of(env0);
            }
            // The pre-step positions of failing envs: a failed episode has already reset.
            let before: Vec<f32> = d
                .env
                .envs()
                .iter()
                .map(|e| e.base_xy()[0] - border)
                .collect();
            let (_, s) = d.step(false)?;
            let ended: Vec<Option<EndReason>> = {
                let mut v = vec![None; n];
                for (e, ep) in &s.episodes {
                    v[*e] = Some(ep.reason);
                }
                v
            };
            for e in 0..n {
                if outcomes[e].is_some() {
                    continue;
                }
                let x = if ended[e].is_some() {
                    before[e]
                } else {
                    d.env.envs()[e].base_xy()[0] - border
                };
                outcomes[e] = judges[e].observe(x, ended[e]);
            }
        }
        snapshot.profile_of(d.env.envs()[0].terrain(), border);
        let outcomes: Vec<TraversalOutcome> = outcomes.into_iter().flatten().collect();
        let success_rate =
            outcomes.iter().filter(|o| o.is_success()).count() as f64 / outcomes.len() as f64;
        results.push(TraversalResult {
            terrain: name.to_string(),
            outcomes,
            success_rate,
            snapshot,
        });
    }
    Ok(results)
}

/// The whole protocol for one weights file, with the run's sim config and (when given) its
/// training metrics for the final reward level.
pub fn evaluate(
    weights: &PolicyWeights,
    weights_sha256: String,
    base: &SimConfig,
    cfg: &EvalConfig,
    metrics: Option<&[IterationMetrics]>,
) -> Result<Evaluation, AnalysisError> {
    cfg.validate()?;
    let t0 = std::time::Instant::now();
    let tracking = tracking(weights, base, cfg)?;
    let template = template(weights, base, cfg)?;
    let traversal = traversal(weights, base, cfg)?;
    Ok(Evaluation {
        protocol_version: PROTOCOL_VERSION,
        variant: weights.model.variant.name().to_string(),
        weights_sha256,
        policy_version: weights.policy_version,
        config: cfg.clone(),
        final_reward: metrics.and_then(final_reward),
        tracking,
        template,
        traversal,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}
