//! The tracking test: random constant commands, each from a fresh reset, every env running
//! trials one after another until each command has been tried; the trials' errors pooled over
//! their upright steps, the explicit estimates' errors beside them.

use super::{base_velocity, command, driver, eval_sim, EvalConfig, Rms};
use crate::driver::Driver;
use crate::AnalysisError;
use keyest_policy::{Estimate, PolicyWeights};
use keyest_proto::privileged;
use keyest_sim::config::{SimConfig, TerrainKind};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

/// The randomized robot a trial ran (so falls can be binned by factor).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TrialParams {
    /// Offset of the base's centre of mass, base frame, m.
    pub base_com_offset_m: [f32; 3],
    pub payload_kg: f32,
    /// The contact's friction coefficient (after `randomization.friction_combine`).
    pub friction: f32,
    pub motor_strength: f32,
    pub kp_factor: f32,
    pub kd_factor: f32,
    /// Observation delay, policy steps.
    pub latency_steps: usize,
}

impl TrialParams {
    fn of(p: &keyest_sim::env::EpisodeParams) -> Self {
        let r = &p.robot;
        Self {
            base_com_offset_m: r.base_com_offset_m.to_array(),
            payload_kg: r.payload_kg,
            friction: r.friction,
            motor_strength: r.motor_strength,
            kp_factor: r.kp_factor,
            kd_factor: r.kd_factor,
            latency_steps: p.latency_steps,
        }
    }
}

/// One constant-command trial.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrackingTrial {
    /// Commanded (sagittal, coronal) velocity, m/s.
    pub command_m_s: [f32; 2],
    pub upright_s: f32,
    pub fell: bool,
    pub rms_sagittal_m_s: f64,
    pub rms_coronal_m_s: f64,
    pub rms_planar_m_s: f64,
    /// Mean base velocity (sagittal, coronal) over the upright steps after the first
    /// [`SETTLE_S`], m/s: what the robot walks at once it is under way (absent in
    /// evaluations written before it was recorded, and for a trial that fell before).
    #[serde(default)]
    pub settled_velocity_m_s: Option<[f64; 2]>,
    /// The robot the trial drew (absent in evaluations written before it was recorded).
    #[serde(default)]
    pub params: Option<TrialParams>,
}

/// Time a trial's robot gets to reach its command before its mean velocity is taken, s.
pub const SETTLE_S: f32 = 2.0;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrackingResult {
    pub trials: Vec<TrackingTrial>,
    pub rms_sagittal_m_s: f64,
    pub rms_coronal_m_s: f64,
    pub rms_planar_m_s: f64,
    pub fall_fraction: f64,
    /// RMS error of each explicit estimate, physical units (m/s, m), by name.
    pub estimate_rms: Vec<(String, f64)>,
}

/// The seed of tracking trial `i`'s robot, start and noise under `paired_trials`.
fn trial_seed(cfg: &EvalConfig, i: usize) -> u64 {
    keyest_sim::vec_env::seed_for(cfg.seed ^ 0x9A12_ED00, i)
}

/// The tracking protocol's constant commands (sagittal, coronal), m/s: uniform in the
/// configured ranges, from the evaluation's seed.
fn tracking_commands(cfg: &EvalConfig) -> Vec<[f32; 2]> {
    let mut rng = Pcg64::seed_from_u64(cfg.seed ^ 0x7_2AC4);
    let draw = |rng: &mut Pcg64, r: [f32; 2]| {
        if r[1] > r[0] {
            rng.gen_range(r[0]..=r[1])
        } else {
            r[0]
        }
    };
    (0..cfg.tracking_commands)
        .map(|_| {
            [
                draw(&mut rng, cfg.tracking_lin_vel_x_m_s),
                draw(&mut rng, cfg.tracking_lin_vel_y_m_s),
            ]
        })
        .collect()
}

/// A tracking trial under way in one env: its command's index, upright steps, and the
/// velocity errors of those steps.
#[derive(Clone, Copy, Default)]
struct TrialUnderWay {
    index: usize,
    params: TrialParams,
    steps: usize,
    sagittal: Rms,
    coronal: Rms,
    /// Sums of the base velocity (sagittal, coronal) after [`SETTLE_S`], and their count.
    settled_sum: [f64; 2],
    settled_steps: usize,
}

impl TrialUnderWay {
    fn new(index: usize, params: TrialParams) -> Self {
        Self {
            index,
            params,
            ..Default::default()
        }
    }

    fn finish(&self, command_m_s: [f32; 2], fell: bool, dt: f32) -> TrackingTrial {
        let mut planar = self.sagittal;
        planar.merge(&self.coronal);
        planar.count = self.sagittal.count;
        TrackingTrial {
            command_m_s,
            upright_s: self.steps as f32 * dt,
            fell,
            rms_sagittal_m_s: self.sagittal.value(),
            rms_coronal_m_s: self.coronal.value(),
            rms_planar_m_s: planar.value(),
            settled_velocity_m_s: (self.settled_steps > 0).then(|| {
                let n = self.settled_steps as f64;
                [self.settled_sum[0] / n, self.settled_sum[1] / n]
            }),
            params: Some(self.params),
        }
    }
}

/// Velocity tracking over random constant commands: each env runs trials one after another
/// (a trial ends with a fall or after `tracking_duration_s`) until every command is tried.
pub fn tracking(
    weights: &PolicyWeights,
    base: &SimConfig,
    cfg: &EvalConfig,
) -> Result<TrackingResult, AnalysisError> {
    let sim = eval_sim(base, cfg, TerrainKind::Flat);
    let dt = sim.policy_dt_s();
    let trial_steps = (cfg.tracking_duration_s / dt).round() as usize;
    let settle_steps = (SETTLE_S / dt).round() as usize;
    let commands = tracking_commands(cfg);
    let n = cfg.num_envs.min(commands.len());
    let mut d = driver(weights, sim, cfg, n, cfg.seed)?;
    let estimates = weights.model.variant.estimates();
    let mut est_rms = vec![Rms::default(); estimates.len()];
    let mut active: Vec<Option<TrialUnderWay>> = vec![None; n];
    let mut next = 0;
    let mut trials: Vec<Option<TrackingTrial>> = vec![None; commands.len()];
    let start = |d: &mut Driver, e: usize, i: usize| -> Result<TrialUnderWay, AnalysisError> {
        d.reset_env(e, cfg.paired_trials.then(|| trial_seed(cfg, i)))?;
        let c = command(&d.env.envs()[e], commands[i]);
        d.set_command(e, c);
        Ok(TrialUnderWay::new(
            i,
            TrialParams::of(d.env.envs()[e].params()),
        ))
    };
    for (e, slot) in active.iter_mut().enumerate() {
        *slot = Some(start(&mut d, e, next)?);
        next += 1;
    }
    while active.iter().any(Option::is_some) {
        let truth: Vec<[f32; privileged::DIM]> =
            d.env.envs().iter().map(|e| *e.privileged()).collect();
        let (p, s) = d.step(false)?;
        let est_dim = weights.model.variant.estimate_dim();
        for e in 0..n {
            let Some(trial) = active[e].as_mut() else {
                continue;
            };
            push_estimate_errors(
                &mut est_rms,
                estimates,
                &p.estimates[e * est_dim..(e + 1) * est_dim],
                &truth[e],
            );
            let fell = s.terminated[e];
            let c = commands[trial.index];
            if !fell {
                let v = base_velocity(&d.env.envs()[e]);
                trial.sagittal.push((c[0] - v[0]) as f64);
                trial.coronal.push((c[1] - v[1]) as f64);
                trial.steps += 1;
                if trial.steps > settle_steps {
                    trial.settled_sum[0] += v[0] as f64;
                    trial.settled_sum[1] += v[1] as f64;
                    trial.settled_steps += 1;
                }
            }
            if fell || trial.steps >= trial_steps {
                trials[trial.index] = Some(trial.finish(c, fell, dt));
                active[e] = if next < commands.len() {
                    next += 1;
                    Some(start(&mut d, e, next - 1)?)
                } else {
                    None
                };
            }
        }
    }
    let trials: Vec<TrackingTrial> = trials.into_iter().flatten().collect();
    Ok(tracking_result(trials, estimates, &est_rms, dt))
}

/// One env's estimate errors (unscaled) into each estimate's RMS.
fn push_estimate_errors(
    est_rms: &mut [Rms],
    estimates: &[Estimate],
    predicted: &[f32],
    truth: &[f32; privileged::DIM],
) {
    let mut off = 0;
    for (k, est) in estimates.iter().enumerate() {
        let f = est.field();
        for j in 0..f.len {
            est_rms[k].push(((predicted[off + j] - truth[f.offset + j]) / f.scale) as f64);
        }
        off += f.len;
    }
}

/// The trials' errors pooled over every upright step of every trial, and the fall fraction.
fn tracking_result(
    trials: Vec<TrackingTrial>,
    estimates: &[Estimate],
    est_rms: &[Rms],
    dt: f32,
) -> TrackingResult {
    let pooled = |f: &dyn Fn(&TrackingTrial) -> f64| {
        let (mut sum, mut count) = (0.0, 0.0);
        for t in &trials {
            let steps = (t.upright_s / dt).round() as f64;
            sum += f(t).powi(2) * steps;
            count += steps;
        }
        if count > 0.0 {
            (sum / count).sqrt()
        } else {
            0.0
        }
    };
    TrackingResult {
        rms_sagittal_m_s: pooled(&|t| t.rms_sagittal_m_s),
        rms_coronal_m_s: pooled(&|t| t.rms_coronal_m_s),
        rms_planar_m_s: pooled(&|t| t.rms_planar_m_s),
        fall_fraction: trials.iter().filter(|t| t.fell).count() as f64 / trials.len() as f64,
        estimate_rms: estimates
            .iter()
            .zip(est_rms)
            .map(|(e, r)| (e.name().to_string(), r.value()))
            .collect(),
        trials,
    }
}
