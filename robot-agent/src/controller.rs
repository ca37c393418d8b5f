//! One tick's decision without I/O: a measured state and a velocity command in, joint targets
//! (or damping, with the reason) out. The loop in `agent.rs` does the reading, sending and
//! recording around it; this part is what must be right on a robot, so it is tested alone.
//!
//! Damping targets are the measured joint positions: the PD then only resists motion
//! (τ = −Kd·q̇). A non-finite action, or a panic inside the forward pass, latches damping until
//! new weights arrive: the loop outlives any fault of the network it runs. A robot tilted past
//! the training's fall limit (`episode.fall_tilt_rad`) has fallen: it is counted and damped
//! until it stands again.
//!
//! The policy takes over as a training episode starts: a fresh history filled with the first
//! frame, a zero previous action and the gait clock at phase 0 (where every episode starts with
//! `initial_state` off, and one of the phases it draws with it on). The clock stands at 0 while
//! the robot damps, so the first state, leaving damping, and a robot that reset itself
//! ([`Controller::restart`]) all start the stride from its beginning, never in the middle of one.

use keyest_policy::{Histories, SingleStepActor};
use keyest_proto::observe::{
    actor_frame, command_block, observation, CommandSignal, Proprioception,
};
use keyest_proto::wire::{CmdVel, RobotState};
use keyest_proto::NUM_JOINTS;
use keyest_sim::config::SimConfig;
use std::fmt::Display;
use std::time::Instant;

/// What the controller decided for one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub joint_pos_target_rad: [f32; NUM_JOINTS],
    pub damping: bool,
    /// Why the tick damps ("" while the policy drives).
    pub reason: String,
    /// Time in the policy's forward pass, µs (None when it did not run).
    pub inference_us: Option<f64>,
    /// The policy's base velocity estimate, m/s in the base frame (None when it did not run
    /// or its variant does not estimate it).
    pub base_lin_vel_estimate_m_s: Option<[f32; 3]>,
}

/// What one forward pass gave.
struct Inferred {
    targets: [f32; NUM_JOINTS],
    inference_us: f64,
    base_lin_vel_estimate_m_s: Option<[f32; 3]>,
}

/// The policy with the state it carries between ticks, and the training run's constants.
pub struct Controller {
    policy: Option<SingleStepActor>,
    history: Option<Histories>,
    prev_action: [f32; NUM_JOINTS],
    gait_phase: f32,
    /// Why the policy may not drive until new weights arrive (a non-finite action, a panic).
    latched: Option<String>,
    /// Tilt of the base from upright past which the robot has fallen, rad (training's rule).
    fall_tilt_rad: f32,
    /// The last state read was past `fall_tilt_rad`.
    fallen: bool,
    /// Upright-to-fallen transitions seen.
    falls: u64,
    default_rad: [f32; NUM_JOINTS],
    action_scale: [f32; NUM_JOINTS],
    action_clip: f32,
    gait_hz: f32,
    swing_ratio: f32,
    dt_s: f32,
}

impl Controller {
    /// Constants from the simulator config the policy was trained with, ticking at `rate_hz`.
    pub fn new(sim: &SimConfig, rate_hz: f64) -> Self {
        let c = &sim.control;
        Self {
            policy: None,
            history: None,
            prev_action: [0.0; NUM_JOINTS],
            gait_phase: 0.0,
            latched: None,
            fall_tilt_rad: sim.episode.fall_tilt_rad,
            fallen: false,
            falls: 0,
            default_rad: std::array::from_fn(|k| c.default_angle_rad[k % 6]),
            action_scale: std::array::from_fn(|k| c.action_scale[k % 6]),
            action_clip: c.action_clip,
            gait_hz: 0.5 * (sim.gait.frequency_hz[0] + sim.gait.frequency_hz[1]),
            swing_ratio: 0.5 * (sim.gait.swing_ratio[0] + sim.gait.swing_ratio[1]),
            dt_s: (1.0 / rate_hz) as f32,
        }
    }

    /// Puts `actor` in charge from the next tick; returns the one it replaces (the caller
    /// frees it off the loop's thread). New weights clear a latch.
    pub fn swap_in(&mut self, actor: SingleStepActor) -> Option<SingleStepActor> {
        self.latched = None;
        self.policy.replace(actor)
    }

    /// The newest actor frame the policy was given (None before the first, or after damping
    /// cleared the history).
    pub fn latest_frame(&self) -> Option<&[f32]> {
        let h = self.history.as_ref()?.as_slice();
        Some(&h[h.len() - keyest_proto::frame::DIM..])
    }

    /// Falls seen in the measured state (upright to tilted past the training's limit).
    pub fn falls(&self) -> u64 {
        self.falls
    }

    /// The gait phase the next policy tick observes, cycles.
    pub fn gait_phase(&self) -> f32 {
        self.gait_phase
    }

    /// Starts the policy afresh at the next tick, as a training episode starts: the robot
    /// reset itself (a simulated robot after a fall or a time-out).
    pub fn restart(&mut self) {
        self.history = None;
        self.prev_action = [0.0; NUM_JOINTS];
        self.gait_phase = 0.0;
    }

    /// The version driving (0 before any weights).
    pub fn policy_version(&self) -> u64 {
        self.policy.as_ref().map(|p| p.policy_version).unwrap_or(0)
    }

    /// The tick's targets from the state (or the reason it could not be read) and command.
    pub fn decide<E: Display>(
        &mut self,
        state: &Result<RobotState, E>,
        command: &CmdVel,
    ) -> Decision {
        let hold = match state {
            Ok(s) => s.joint_pos_rad,
            Err(_) => self.default_rad,
        };
        if let Ok(s) = state {
            let fallen = tilt_rad(&s.projected_gravity) > self.fall_tilt_rad;
            if fallen && !self.fallen {
                self.falls += 1;
            }
            self.fallen = fallen;
        }
        let outcome = match (state, self.policy.is_some()) {
            (Err(e), _) => Err(format!("state: {e}")),
            (Ok(_), _) if self.fallen => Err(format!(
                "fallen (tilted past {:.2} rad)",
                self.fall_tilt_rad
            )),
            (Ok(_), false) => Err("no weights yet".to_string()),
            (Ok(_), true) if self.latched.is_some() => {
                Err(self.latched.clone().unwrap_or_default())
            }
            (Ok(s), true) => self.infer(s, command),
        };
        let d = match outcome {
            Ok(i) => Decision {
                joint_pos_target_rad: i.targets,
                damping: false,
                reason: String::new(),
                inference_us: Some(i.inference_us),
                base_lin_vel_estimate_m_s: i.base_lin_vel_estimate_m_s,
            },
            Err(reason) => {
                self.restart();
                Decision {
                    joint_pos_target_rad: hold,
                    damping: true,
                    reason,
                    inference_us: None,
                    base_lin_vel_estimate_m_s: None,
                }
            }
        };
        if !d.damping {
            self.gait_phase = (self.gait_phase + self.gait_hz * self.dt_s).rem_euclid(1.0);
        }
        d
    }

    /// The actor frame into the history, the policy's action, targets `default + scale·a`.
    fn infer(&mut self, s: &RobotState, command: &CmdVel) -> Result<Inferred, String> {
        let prop = Proprioception {
            projected_gravity: s.projected_gravity,
            base_ang_vel_rad_s: s.base_ang_vel_rad_s,
            joint_pos_offset_rad: std::array::from_fn(|j| s.joint_pos_rad[j] - self.default_rad[j]),
            joint_vel_rad_s: s.joint_vel_rad_s,
            prev_action: self.prev_action,
        };
        let signal = CommandSignal {
            gait_phase: self.gait_phase,
            gait_frequency_hz: self.gait_hz,
            swing_ratio: self.swing_ratio,
            lin_vel_x_m_s: command.lin_vel_x_m_s,
            lin_vel_y_m_s: command.lin_vel_y_m_s,
            yaw_rate_rad_s: command.yaw_rate_rad_s,
        };
        let frame = actor_frame(&observation(&prop), &command_block(&signal));
        let history = match &mut self.history {
            Some(h) => {
                h.push(&frame, &[false]);
                h
            }
            None => self.history.insert(Histories::filled(&frame)),
        };
        let policy = self.policy.as_mut().ok_or("no weights yet")?;
        let t0 = Instant::now();
        let action = match guarded(|| policy.act(history.as_slice())) {
            Ok(Ok(a)) => a,
            Ok(Err(e)) => return Err(format!("inference failed: {e}")),
            Err(panic) => {
                let why = format!("inference panicked: {panic}");
                self.latched = Some(why.clone());
                return Err(why);
            }
        };
        let us = t0.elapsed().as_secs_f64() * 1e6;
        if !action.iter().all(|x| x.is_finite()) {
            let why = "non-finite action".to_string();
            self.latched = Some(why.clone());
            return Err(why);
        }
        let clip = self.action_clip;
        let a: [f32; NUM_JOINTS] = std::array::from_fn(|j| action[j].clamp(-clip, clip));
        self.prev_action = a;
        let targets = std::array::from_fn(|j| self.default_rad[j] + self.action_scale[j] * a[j]);
        Ok(Inferred {
            targets,
            inference_us: us,
            base_lin_vel_estimate_m_s: policy.base_lin_vel_estimate_m_s(),
        })
    }
}

/// Angle between the base's up axis and the world's, rad, from the gravity direction in the
/// base frame (upright: (0, 0, −1)).
pub fn tilt_rad(projected_gravity: &[f32; 3]) -> f32 {
    (-projected_gravity[2]).clamp(-1.0, 1.0).acos()
}

/// Runs `f`, turning a panic inside it into `Err` with the panic's message: a fault in the
/// network's code (a shape the loader missed, an arithmetic panic) ends in damping, not in
/// an aborted loop that leaves the robot's last targets standing.
pub fn guarded<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|p| {
        p.downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(no message)".to_string())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
    use keyest_proto::{frame, privileged};

    fn actor() -> SingleStepActor {
        let w = PolicyWeights {
            model: ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), 1, &Device::Cpu).unwrap(),
            frame_norm: RunningNorm::new(frame::DIM),
            privileged_norm: RunningNorm::new(privileged::DIM),
            policy_version: 7,
            control: None,
        };
        SingleStepActor::new(&w).unwrap()
    }

    fn standing(c: &Controller) -> RobotState {
        RobotState {
            sequence: 0,
            stamp_s: 0.0,
            base_ang_vel_rad_s: [0.0; 3],
            projected_gravity: [0.0, 0.0, -1.0],
            joint_pos_rad: c.default_rad,
            joint_vel_rad_s: [0.0; NUM_JOINTS],
        }
    }

    const STILL: CmdVel = CmdVel {
        lin_vel_x_m_s: 0.0,
        lin_vel_y_m_s: 0.0,
        yaw_rate_rad_s: 0.0,
    };

    /// The largest difference between the observation part of the agent's frames and the
    /// simulator's over 30 ticks, where the agent reads the sensors the env had
    /// `latency_steps` = 2 steps earlier (a robot's delayed state) and the env delays its
    /// observation by the same 2 steps.
    fn frame_mismatch(latency_delays_prev_action: bool) -> f32 {
        use keyest_proto::obs;
        use keyest_sim::env::{Env, EnvShared};
        let mut sim = SimConfig::default();
        sim.terrain.kind = keyest_sim::config::TerrainKind::Flat;
        sim.noise.enabled = false;
        let r = &mut sim.randomization;
        r.base_com_offset_m = 0.0;
        r.payload_kg = [0.0, 0.0];
        r.friction = [1.0, 1.0];
        r.motor_strength = [1.0, 1.0];
        r.kp_factor = [1.0, 1.0];
        r.kd_factor = [1.0, 1.0];
        r.latency_steps = [2, 2];
        r.latency_delays_prev_action = latency_delays_prev_action;
        let mut env = Env::new(EnvShared::wukong4(sim.clone()).unwrap(), 3).unwrap();
        assert_eq!(env.params().latency_steps, 2);
        let mut c = Controller::new(&sim, 100.0);
        c.swap_in(actor());
        let mut states = Vec::new();
        let mut worst = 0.0f32;
        for _ in 0..30 {
            let (gravity, ang_vel) = env.imu();
            let joint = env.joint_state();
            states.push(RobotState {
                sequence: states.len() as u64,
                stamp_s: 0.0,
                base_ang_vel_rad_s: ang_vel,
                projected_gravity: gravity,
                joint_pos_rad: joint.pos_rad,
                joint_vel_rad_s: joint.vel_rad_s,
            });
            let delayed = states[states.len().saturating_sub(3)].clone();
            let d = c.decide::<String>(&Ok(delayed), &STILL);
            assert!(!d.damping, "{d:?}");
            let agent = c.latest_frame().unwrap();
            let sim = env.frame();
            for (a, b) in agent.iter().zip(sim.iter()).take(obs::DIM) {
                worst = worst.max((a - b).abs());
            }
            let action: Vec<f32> = (0..NUM_JOINTS)
                .map(|j| (d.joint_pos_target_rad[j] - c.default_rad[j]) / c.action_scale[j])
                .collect();
            let step = env.step(&action).unwrap();
            assert!(step.episode.is_none(), "the episode ended early");
        }
        worst
    }

    #[test]
    fn the_agent_builds_the_frame_training_builds_for_the_same_delayed_sensors() {
        let same = frame_mismatch(false);
        assert!(same < 1e-4, "agent and simulator frames differ by {same}");
        // The frame of policies trained before the two were matched: the previous action
        // arrives two steps late, which the agent never does.
        let old = frame_mismatch(true);
        assert!(old > 1e-2, "the delayed previous action should show: {old}");
    }

    #[test]
    fn damps_without_weights_and_on_a_lost_state_holding_the_measured_pose() {
        let mut c = Controller::new(&SimConfig::default(), 100.0);
        let mut s = standing(&c);
        s.joint_pos_rad[3] += 0.2;
        let d = c.decide::<String>(&Ok(s.clone()), &STILL);
        assert!(d.damping);
        assert_eq!(d.reason, "no weights yet");
        assert_eq!(d.joint_pos_target_rad, s.joint_pos_rad);
        c.swap_in(actor());
        let d = c.decide::<String>(&Err("stale for 80 ms".into()), &STILL);
        assert!(d.damping && d.reason.contains("stale"), "{d:?}");
        assert_eq!(d.joint_pos_target_rad, c.default_rad);
    }

    #[test]
    fn drives_with_weights_within_the_action_clip() {
        let mut c = Controller::new(&SimConfig::default(), 100.0);
        assert!(c.swap_in(actor()).is_none());
        assert_eq!(c.policy_version(), 7);
        let s = standing(&c);
        for _ in 0..3 {
            let d = c.decide::<String>(&Ok(s.clone()), &STILL);
            assert!(!d.damping, "{d:?}");
            assert!(d.inference_us.is_some());
            for j in 0..NUM_JOINTS {
                let off = (d.joint_pos_target_rad[j] - c.default_rad[j]).abs();
                assert!(
                    off <= c.action_scale[j] * c.action_clip + 1e-6,
                    "joint {j}: {off}"
                );
            }
        }
        assert!(
            c.swap_in(actor()).is_some(),
            "the replaced actor comes back"
        );
    }

    #[test]
    fn a_non_finite_action_latches_damping_until_new_weights() {
        let mut c = Controller::new(&SimConfig::default(), 100.0);
        c.swap_in(actor());
        let mut bad = standing(&c);
        bad.joint_vel_rad_s[0] = f32::NAN;
        let d = c.decide::<String>(&Ok(bad), &STILL);
        assert!(d.damping && d.reason == "non-finite action", "{d:?}");
        // A good state does not clear it; new weights do.
        let good = standing(&c);
        assert!(c.decide::<String>(&Ok(good.clone()), &STILL).damping);
        c.swap_in(actor());
        assert!(!c.decide::<String>(&Ok(good), &STILL).damping);
    }

    /// The gait phase in the command block of the newest frame the policy saw, cycles.
    fn observed_phase(c: &Controller) -> f32 {
        let scale = keyest_proto::command::FIELDS[keyest_proto::command::GAIT_PHASE].scale;
        let block = &c.latest_frame().unwrap()[frame::COMMAND_OFFSET..];
        let tau = std::f32::consts::TAU;
        (block[0] / scale).atan2(block[1] / scale).rem_euclid(tau) / tau
    }

    #[test]
    fn the_policy_takes_over_at_the_episode_start_phase_however_long_it_damped() {
        let mut c = Controller::new(&SimConfig::default(), 100.0);
        let s = standing(&c);
        // 37 ticks without weights: a running clock would stand at 37 · f · dt.
        for _ in 0..37 {
            assert!(c.decide::<String>(&Ok(s.clone()), &STILL).damping);
        }
        assert_eq!(c.gait_phase(), 0.0);
        c.swap_in(actor());
        assert!(!c.decide::<String>(&Ok(s.clone()), &STILL).damping);
        assert!(observed_phase(&c).abs() < 1e-5, "{}", observed_phase(&c));
        for _ in 0..20 {
            c.decide::<String>(&Ok(s.clone()), &STILL);
        }
        let expected = (20.0 * c.gait_hz * c.dt_s).rem_euclid(1.0);
        assert!((observed_phase(&c) - expected).abs() < 1e-4);
        // A lost state damps; the next good one starts the stride again.
        assert!(
            c.decide::<String>(&Err("stale".to_string()), &STILL)
                .damping
        );
        assert!(!c.decide::<String>(&Ok(s.clone()), &STILL).damping);
        assert!(observed_phase(&c).abs() < 1e-5);
        // So does a robot that reset itself.
        c.decide::<String>(&Ok(s.clone()), &STILL);
        c.restart();
        c.decide::<String>(&Ok(s), &STILL);
        assert!(observed_phase(&c).abs() < 1e-5);
    }

    #[test]
    fn a_robot_tilted_past_the_fall_limit_is_counted_once_and_damped_until_it_stands() {
        let mut c = Controller::new(&SimConfig::default(), 100.0);
        c.swap_in(actor());
        let up = standing(&c);
        let limit = SimConfig::default().episode.fall_tilt_rad;
        let mut down = up.clone();
        let a = limit + 0.1;
        down.projected_gravity = [a.sin(), 0.0, -a.cos()];
        assert!((tilt_rad(&down.projected_gravity) - a).abs() < 1e-5);
        assert!(!c.decide::<String>(&Ok(up.clone()), &STILL).damping);
        for _ in 0..5 {
            let d = c.decide::<String>(&Ok(down.clone()), &STILL);
            assert!(d.damping && d.reason.starts_with("fallen"), "{d:?}");
            assert_eq!(d.joint_pos_target_rad, down.joint_pos_rad);
        }
        assert_eq!(c.falls(), 1);
        assert!(!c.decide::<String>(&Ok(up.clone()), &STILL).damping);
        c.decide::<String>(&Ok(down), &STILL);
        assert_eq!(c.falls(), 2);
        // Tilted just inside the limit is upright.
        let mut leaning = up;
        let b = limit - 0.05;
        leaning.projected_gravity = [0.0, b.sin(), -b.cos()];
        assert!(!c.decide::<String>(&Ok(leaning), &STILL).damping);
        assert_eq!(c.falls(), 2);
    }

    #[test]
    fn a_panic_inside_the_guard_comes_back_as_its_message() {
        assert_eq!(guarded(|| 3), Ok(3));
        let slice: &[f32] = &[1.0, 2.0];
        let i = slice.len() + 1;
        let e = guarded(|| slice[i]).unwrap_err();
        assert!(e.contains("index out of bounds"), "{e}");
        let e = guarded(|| -> u8 { panic!("layer {} has no weights", 2) }).unwrap_err();
        assert_eq!(e, "layer 2 has no weights");
    }
}
