//! Watching a policy: one robot driven by a weights file through a command script, recorded
//! to MCAP for Foxglove and, when asked, served live at real time (`keyest play`).
//!
//! Beside the simulator's channels (`/tf`, `/robot`, `/joint_states`, `/rewards`, `/base`) a
//! play recording has `/command` (what the policy was asked) and `/estimates` (each explicit
//! estimate beside its privileged truth, physical units), so an estimator's error can be
//! watched as the robot walks.

use crate::driver::Driver;
use crate::AnalysisError;
use keyest_policy::PolicyWeights;
use keyest_record::{ChannelSpec, Sinks};
use keyest_sim::config::SimConfig;
use keyest_sim::env::Command;
use keyest_sim::record::Recorder;
use keyest_sim::{EnvShared, VecEnv};
use serde::Serialize;
use serde_json::json;
use std::time::{Duration, Instant};

/// `/command`: the planar velocity and yaw rate asked, and whether the robot fell this step.
const COMMAND_SCHEMA: &str = concat!(
    r#"{"type":"object","properties":{"timestamp":"#,
    r#"{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"#,
    r#""lin_vel_x_m_s":{"type":"number"},"lin_vel_y_m_s":{"type":"number"},"#,
    r#""yaw_rate_rad_s":{"type":"number"},"fell":{"type":"boolean"}}}"#
);

/// `/estimates`: per explicit estimate, its values and the privileged truth (physical units).
const ESTIMATES_SCHEMA: &str = concat!(
    r#"{"type":"object","properties":{"timestamp":"#,
    r#"{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"#,
    r#""estimates":{"type":"object","additionalProperties":{"type":"object","properties":"#,
    r#"{"estimate":{"type":"array","items":{"type":"number"}},"#,
    r#""truth":{"type":"array","items":{"type":"number"}}}}}}}"#
);

/// One segment of a command script: from `at_s` on, this planar velocity and yaw rate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScriptedCommand {
    pub at_s: f32,
    pub lin_vel_x_m_s: f32,
    pub lin_vel_y_m_s: f32,
    pub yaw_rate_rad_s: f32,
}

impl std::str::FromStr for ScriptedCommand {
    type Err = String;
    /// `VX,VY,YAW` (m/s, m/s, rad/s) from the start, or `VX,VY,YAW@T` from `T` s on.
    fn from_str(s: &str) -> Result<Self, String> {
        let (v, at) = match s.split_once('@') {
            Some((v, t)) => (v, t.trim().parse::<f32>().map_err(|_| bad(s))?),
            None => (s, 0.0),
        };
        let x: Vec<f32> = v
            .split(',')
            .map(|p| p.trim().parse::<f32>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad(s))?;
        let c = match x[..] {
            [vx, vy, yaw] => Self {
                at_s: at,
                lin_vel_x_m_s: vx,
                lin_vel_y_m_s: vy,
                yaw_rate_rad_s: yaw,
            },
            _ => return Err(bad(s)),
        };
        let finite = [c.at_s, c.lin_vel_x_m_s, c.lin_vel_y_m_s, c.yaw_rate_rad_s]
            .iter()
            .all(|v| v.is_finite());
        if !finite || c.at_s < 0.0 {
            return Err(format!("{s:?}: values must be finite and the time ≥ 0"));
        }
        Ok(c)
    }
}

fn bad(s: &str) -> String {
    format!("{s:?}: expected VX,VY,YAW or VX,VY,YAW@T_S (m/s, m/s, rad/s, s)")
}

/// The command in force at `t_s` (the last segment begun by then; standing before the first).
pub fn command_at(script: &[ScriptedCommand], t_s: f32) -> [f32; 3] {
    script
        .iter()
        .filter(|c| c.at_s <= t_s)
        .max_by(|a, b| a.at_s.total_cmp(&b.at_s))
        .map_or([0.0; 3], |c| {
            [c.lin_vel_x_m_s, c.lin_vel_y_m_s, c.yaw_rate_rad_s]
        })
}

/// What one play did.
#[derive(Debug, Clone, Serialize)]
pub struct PlayReport {
    pub policy_steps: usize,
    pub falls: usize,
    /// RMS of commanded minus measured planar velocity while upright, m/s.
    pub rms_planar_error_m_s: f64,
    pub seconds: f32,
}

/// One robot under `weights` on `sim`'s ground, checked to be what the weights were
/// trained for, with episodes long enough for `seconds` and no command resampling.
fn play_driver(
    weights: &PolicyWeights,
    sim: &SimConfig,
    seconds: f32,
    seed: u64,
    randomization_scale: f32,
) -> Result<Driver, AnalysisError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(AnalysisError::Invalid(format!(
            "seconds = {seconds}: must be > 0"
        )));
    }
    keyest_policy::accept::check_control(weights, Some(&sim.control_constants())).map_err(|e| {
        AnalysisError::Invalid(format!(
            "the weights' control constants differ from the simulator config's: {e}"
        ))
    })?;
    let mut sim = sim.clone();
    sim.episode.length_s = sim.episode.length_s.max(seconds + 1.0);
    // The script, not the simulator's resampling, sets the commands.
    sim.commands.resample_interval_s = 10.0 * sim.episode.length_s;
    let mut env = VecEnv::new(EnvShared::wukong4(sim)?, 1, seed)?;
    env.set_randomization_scale(randomization_scale);
    env.envs_mut()[0].reset()?;
    Ok(Driver::new(weights.clone(), env))
}

/// What one play runs: the command script, its length, the robot's draw, and whether the
/// simulated clock is held to the wall clock (a live view's pace).
#[derive(Debug, Clone)]
pub struct PlaySettings {
    pub script: Vec<ScriptedCommand>,
    pub seconds: f32,
    pub seed: u64,
    /// Fraction of the randomization ranges the robot is drawn from (0: the nominal robot).
    pub randomization_scale: f32,
    pub realtime: bool,
}

/// Drives one robot with `weights` for `seconds` on `sim`'s ground, following the script,
/// and records everything to `sinks`. A fall resets the robot and the play goes on.
pub fn play(
    weights: &PolicyWeights,
    sim: &SimConfig,
    settings: &PlaySettings,
    sinks: Sinks<'_>,
) -> Result<PlayReport, AnalysisError> {
    let PlaySettings {
        ref script,
        seconds,
        seed,
        randomization_scale,
        realtime,
    } = *settings;
    let mut d = play_driver(weights, sim, seconds, seed, randomization_scale)?;
    let mut rec = Recorder::create(
        sinks,
        d.env.envs()[0].model(),
        &[
            ChannelSpec::json("/command", "keyest.Command", COMMAND_SCHEMA),
            ChannelSpec::json("/estimates", "keyest.Estimates", ESTIMATES_SCHEMA),
        ],
    )?;
    let started = Instant::now();
    let dt = d.env.envs()[0].config().policy_dt_s();
    let steps = (seconds / dt).round() as usize;
    let estimates = weights.model.variant.estimates();
    let (mut falls, mut sq, mut n) = (0usize, 0f64, 0usize);
    for k in 0..steps {
        if realtime {
            // Tick k is due at k·dt of wall time; a late tick runs at once.
            let due = started + Duration::from_secs_f64(k as f64 * dt as f64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let [vx, vy, yaw] = command_at(script, k as f32 * dt);
        let c = Command {
            lin_vel_x_m_s: vx,
            lin_vel_y_m_s: vy,
            yaw_rate_rad_s: yaw,
            ..d.env.envs()[0].command
        };
        d.set_command(0, c);
        let truth = *d.env.envs()[0].privileged();
        let (p, s) = d.step(false)?;
        let t_s = ((k + 1) as f32 * dt) as f64;
        let env = &d.env.envs()[0];
        let fell = s.terminated[0];
        if fell {
            falls += 1;
        } else {
            let (pose, linvel, _) = env.base_state();
            let v = pose.rotation.inverse() * linvel;
            sq += ((vx - v.x).powi(2) + (vy - v.y).powi(2)) as f64;
            n += 1;
        }
        rec.record(env, t_s, Some(s.rewards[0]))?;
        let stamp = rec.stamp(t_s);
        rec.write(
            "/command",
            t_s,
            &json!({"timestamp": stamp, "lin_vel_x_m_s": vx, "lin_vel_y_m_s": vy,
                    "yaw_rate_rad_s": yaw, "fell": fell}),
        )?;
        let by_name = estimates_against_truth(estimates, &p.estimates, &truth);
        rec.write(
            "/estimates",
            t_s,
            &json!({"timestamp": stamp, "estimates": by_name}),
        )?;
    }
    rec.finish()?;
    Ok(PlayReport {
        policy_steps: steps,
        falls,
        rms_planar_error_m_s: if n > 0 {
            (sq / n as f64).sqrt()
        } else {
            f64::NAN
        },
        seconds,
    })
}

/// Each estimate of one step beside its privileged truth, unscaled: `{name: {estimate, truth}}`.
fn estimates_against_truth(
    estimates: &[keyest_policy::Estimate],
    predicted: &[f32],
    truth: &[f32],
) -> serde_json::Map<String, serde_json::Value> {
    let mut by_name = serde_json::Map::new();
    let mut off = 0;
    for est in estimates {
        let f = est.field();
        let value: Vec<f32> = (0..f.len).map(|j| predicted[off + j] / f.scale).collect();
        let real: Vec<f32> = (0..f.len).map(|j| truth[f.offset + j] / f.scale).collect();
        by_name.insert(est.name().into(), json!({"estimate": value, "truth": real}));
        off += f.len;
    }
    by_name
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_command_script_parses_and_switches_at_its_times() {
        let script: Vec<ScriptedCommand> = ["0.5,0,0", "-0.3,0.1,0.2@4"]
            .iter()
            .map(|s| s.parse().unwrap())
            .collect();
        assert_eq!(command_at(&script, 0.0), [0.5, 0.0, 0.0]);
        assert_eq!(command_at(&script, 3.99), [0.5, 0.0, 0.0]);
        assert_eq!(command_at(&script, 4.0), [-0.3, 0.1, 0.2]);
        assert_eq!(command_at(&[], 1.0), [0.0; 3]);
        for bad in ["1,2", "a,b,c", "1,2,3@-1", "NaN,0,0", "1,2,3@x"] {
            assert!(bad.parse::<ScriptedCommand>().is_err(), "{bad}");
        }
    }
}
