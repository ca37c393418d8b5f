//! What the control loop needs from a robot: its measured state, and a place to send joint
//! targets. Two implementations: [`SimRobot`] (the simulator with its own randomization, the
//! default) and [`ZenohRobot`] (a bridge to a real robot's driver process).

use keyest_net::zenoh::{self, Wait};
use keyest_proto::keys;
use keyest_proto::wire::{JointTargets, RobotState};
use keyest_proto::NUM_JOINTS;
use keyest_sim::config::SimConfig;
use keyest_sim::env::Env;
use keyest_sim::EnvShared;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("robot state is stale ({age_ms:.1} ms old, limit {limit_ms:.1} ms)")]
    Stale { age_ms: f64, limit_ms: f64 },
    #[error("no robot state received yet")]
    NoState,
    #[error("robot interface: {0}")]
    Other(String),
}

pub trait RobotInterface: Send {
    /// The newest measured state.
    fn read_state(&mut self) -> Result<RobotState, RobotError>;
    /// Sends joint targets. The simulated robot advances one policy period here.
    fn send(&mut self, targets: &JointTargets) -> Result<(), RobotError>;
    fn name(&self) -> &'static str;
    /// Malformed states refused so far (a bridge's decoder).
    fn states_refused(&self) -> u64 {
        0
    }
}

/// The simulator as a robot: the same model, PD and randomization as training.
pub struct SimRobot {
    env: Env,
    default_rad: [f32; NUM_JOINTS],
    scale: [f32; NUM_JOINTS],
    sequence: u64,
    t_s: f64,
}

impl SimRobot {
    pub fn new(cfg: SimConfig, seed: u64) -> anyhow::Result<Self> {
        let default_rad = std::array::from_fn(|k| cfg.control.default_angle_rad[k % 6]);
        let scale = std::array::from_fn(|k| cfg.control.action_scale[k % 6]);
        let shared = EnvShared::wukong4(cfg)?;
        let env = Env::new(shared, seed)?;
        Ok(Self {
            env,
            default_rad,
            scale,
            sequence: 0,
            t_s: 0.0,
        })
    }
    pub fn env(&self) -> &Env {
        &self.env
    }
}

impl RobotInterface for SimRobot {
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        let (g, w) = self.env.imu();
        let js = self.env.robot().joint_state(self.env.world());
        self.sequence += 1;
        Ok(RobotState {
            sequence: self.sequence,
            stamp_s: self.t_s,
            base_ang_vel_rad_s: w,
            projected_gravity: g,
            joint_pos_rad: js.pos_rad,
            joint_vel_rad_s: js.vel_rad_s,
        })
    }

    fn send(&mut self, t: &JointTargets) -> Result<(), RobotError> {
        let target = if t.damping {
            // Target = where the joint is: the PD becomes pure damping (τ = −Kd·q̇).
            self.env.robot().joint_state(self.env.world()).pos_rad
        } else {
            t.joint_pos_target_rad
        };
        self.env.step_physics(&target);
        let act: [f32; NUM_JOINTS] =
            std::array::from_fn(|k| (target[k] - self.default_rad[k]) / self.scale[k]);
        // A fall resets the simulated robot (a new episode with new randomization).
        self.env
            .finish_step_with(&act)
            .map_err(|e| RobotError::Other(e.to_string()))?;
        self.t_s += self.env.config().policy_dt_s() as f64;
        Ok(())
    }

    fn name(&self) -> &'static str {
        "sim"
    }
}

/// A real robot's driver over Zenoh: state in on `keyest/robot/<id>/state`, targets out on
/// `keyest/robot/<id>/joint_targets`. A state older than `stale_after` is refused.
pub struct ZenohRobot {
    latest: Arc<Mutex<Option<(RobotState, Instant)>>>,
    /// Malformed states received (refused by the decoder).
    pub malformed: Arc<AtomicU64>,
    publisher: zenoh::pubsub::Publisher<'static>,
    _sub: zenoh::pubsub::Subscriber<()>,
    stale_after: Duration,
}

impl ZenohRobot {
    pub fn new(
        session: &zenoh::Session,
        robot_id: &str,
        stale_after: Duration,
    ) -> anyhow::Result<Self> {
        let latest: Arc<Mutex<Option<(RobotState, Instant)>>> = Arc::new(Mutex::new(None));
        let malformed = Arc::new(AtomicU64::new(0));
        let (l, m) = (latest.clone(), malformed.clone());
        let sub = session
            .declare_subscriber(keys::robot(robot_id, "state"))
            .callback(move |s| match RobotState::decode(&s.payload().to_bytes()) {
                Ok(st) => *l.lock().unwrap_or_else(|p| p.into_inner()) = Some((st, Instant::now())),
                Err(_) => {
                    m.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let publisher = session
            .declare_publisher(keys::robot(robot_id, "joint_targets"))
            .express(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        Ok(Self {
            latest,
            malformed,
            publisher,
            _sub: sub,
            stale_after,
        })
    }
}

impl RobotInterface for ZenohRobot {
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        let g = self.latest.lock().unwrap_or_else(|p| p.into_inner());
        let (s, at) = g.as_ref().ok_or(RobotError::NoState)?;
        let age = at.elapsed();
        if age > self.stale_after {
            return Err(RobotError::Stale {
                age_ms: age.as_secs_f64() * 1e3,
                limit_ms: self.stale_after.as_secs_f64() * 1e3,
            });
        }
        Ok(s.clone())
    }

    fn send(&mut self, t: &JointTargets) -> Result<(), RobotError> {
        self.publisher
            .put(t.encode())
            .wait()
            .map_err(|e| RobotError::Other(e.to_string()))
    }

    fn name(&self) -> &'static str {
        "zenoh-bridge"
    }
    fn states_refused(&self) -> u64 {
        self.malformed.load(Ordering::Relaxed)
    }
}
