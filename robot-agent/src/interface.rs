//! What the control loop needs from a robot: its measured state, and a place to send joint
//! targets. Three implementations: [`SimRobot`] (the simulator with its own randomization, on
//! a thread of its own; the default), [`ZenohRobot`] (a bridge to a real robot's driver
//! process) and `Ros2Robot` (`ros2_robot.rs`: a ROS 2 robot over rmw_zenoh). Either way the robot moves on its own clock and the loop only samples it.

use keyest_net::zenoh::{self, Wait};
use keyest_proto::keys;
use keyest_proto::wire::{JointTargets, RobotState};
use keyest_proto::NUM_JOINTS;
use keyest_sim::config::SimConfig;
use keyest_sim::env::Env;
use keyest_sim::EnvShared;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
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
    /// Sends joint targets.
    fn send(&mut self, targets: &JointTargets) -> Result<(), RobotError>;
    fn name(&self) -> &'static str;
    /// Malformed states refused so far (a bridge's decoder).
    fn states_refused(&self) -> u64 {
        0
    }
    /// The same by reason, where the interface tells them apart (ROS 2).
    fn states_refused_by_reason(&self) -> std::collections::BTreeMap<String, u64> {
        Default::default()
    }
    /// The velocity command the robot's side supplies (ROS 2's `cmd_vel`); `None`: the
    /// agent's own `keyest/robot/<id>/cmd_vel`.
    fn command(&self) -> Option<keyest_proto::wire::CmdVel> {
        None
    }
    /// Policy periods the robot itself fell behind the wall clock (the simulated robot on a
    /// busy machine; 0 for a real one, whose physics never waits).
    fn late_steps(&self) -> u64 {
        0
    }
    /// Times the robot started over by itself (a simulated robot's new episode after a fall
    /// or a time-out) up to the last state read; the controller then restarts its policy as
    /// training starts an episode.
    fn resets(&self) -> u64 {
        0
    }
    /// Falls the robot itself reports (the simulated robot resets at once, so the agent never
    /// sees it tilted); 0 where only the measured state tells.
    fn falls(&self) -> u64 {
        0
    }
}

/// The simulator as a robot: the same model, PD and randomization as training, advancing in
/// real time on a thread of its own, as a real robot's body and driver do beside its
/// controller. The agent's loop only reads the newest state and leaves targets; a policy
/// period whose physics runs long (many contacts once the robot lies on the ground, a machine
/// busy with training) delays the simulated robot, counted in [`RobotInterface::late_steps`],
/// never the controller's deadline. Targets that arrive during a step take effect at the next
/// one: 0–1 policy steps of latency, inside the 0–2 steps training randomizes.
pub struct SimRobot {
    plant: Arc<Plant>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// The plant's reset count when the last state was read.
    resets_at_read: u64,
}

/// What the agent and the simulated robot's thread share.
struct Plant {
    state: Mutex<RobotState>,
    targets: Mutex<Option<JointTargets>>,
    stop: AtomicBool,
    late_steps: AtomicU64,
    resets: AtomicU64,
    falls: AtomicU64,
    failed: Mutex<Option<String>>,
}

/// The simulated robot's own side: its env, and the mapping from targets to the env's action.
struct SimBody {
    env: Env,
    default_rad: [f32; NUM_JOINTS],
    scale: [f32; NUM_JOINTS],
    sequence: u64,
    t_s: f64,
}

impl SimBody {
    fn state(&mut self) -> RobotState {
        let (g, w) = self.env.imu();
        let js = self.env.joint_state();
        self.sequence += 1;
        RobotState {
            sequence: self.sequence,
            stamp_s: self.t_s,
            base_ang_vel_rad_s: w,
            projected_gravity: g,
            joint_pos_rad: js.pos_rad,
            joint_vel_rad_s: js.vel_rad_s,
        }
    }

    /// One policy period of physics toward `t` (damping, or no targets yet: hold where the
    /// joints are, so the PD becomes pure damping, τ = −Kd·q̇); whether the episode ended, and
    /// whether by a fall.
    fn step(&mut self, t: Option<&JointTargets>) -> Result<Option<bool>, String> {
        let target = match t {
            Some(t) if !t.damping => t.joint_pos_target_rad,
            _ => self.env.joint_state().pos_rad,
        };
        self.env.step_physics(&target);
        let act: [f32; NUM_JOINTS] =
            std::array::from_fn(|k| (target[k] - self.default_rad[k]) / self.scale[k]);
        // A fall resets the simulated robot (a new episode with new randomization).
        let r = self.env.finish_step_with(&act).map_err(|e| e.to_string())?;
        self.t_s += self.env.config().policy_dt_s() as f64;
        Ok(r.episode.is_some().then_some(r.terminated))
    }
}

impl SimRobot {
    pub fn new(cfg: SimConfig, seed: u64) -> anyhow::Result<Self> {
        let default_rad = std::array::from_fn(|k| cfg.control.default_angle_rad[k % 6]);
        let scale = std::array::from_fn(|k| cfg.control.action_scale[k % 6]);
        let period = Duration::from_secs_f64(cfg.policy_dt_s() as f64);
        let shared = EnvShared::wukong4(cfg)?;
        let mut body = SimBody {
            env: Env::new(shared, seed)?,
            default_rad,
            scale,
            sequence: 0,
            t_s: 0.0,
        };
        let plant = Arc::new(Plant {
            state: Mutex::new(body.state()),
            targets: Mutex::new(None),
            stop: AtomicBool::new(false),
            late_steps: AtomicU64::new(0),
            resets: AtomicU64::new(0),
            falls: AtomicU64::new(0),
            failed: Mutex::new(None),
        });
        let p = plant.clone();
        let thread = std::thread::Builder::new()
            .name("sim-robot".into())
            .spawn(move || advance_in_real_time(body, &p, period))?;
        Ok(Self {
            plant,
            thread: Some(thread),
            resets_at_read: 0,
        })
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The simulated robot's loop: one policy period of physics every period of wall time, toward
/// the newest targets; after a step that ran past its period the deadlines already past are
/// skipped (the robot falls behind the wall clock, it does not burst). Once stopped it takes
/// one more step, so the agent's last command (damping) reaches the physics.
fn advance_in_real_time(mut body: SimBody, plant: &Plant, period: Duration) {
    let start = Instant::now();
    let mut k: u64 = 1;
    loop {
        let deadline = start + period.mul_f64(k as f64);
        if let Some(wait) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let stopping = plant.stop.load(Ordering::Relaxed);
        let targets = lock(&plant.targets).clone();
        let ended = match body.step(targets.as_ref()) {
            Ok(ended) => ended,
            Err(e) => {
                *lock(&plant.failed) = Some(e);
                return;
            }
        };
        // The reset is counted under the state's lock, so a reader that sees the new
        // episode's state also sees its reset.
        let mut state = lock(&plant.state);
        if let Some(fell) = ended {
            plant.falls.fetch_add(u64::from(fell), Ordering::Relaxed);
            plant.resets.fetch_add(1, Ordering::Relaxed);
        }
        *state = body.state();
        drop(state);
        if stopping {
            return;
        }
        let due = (start.elapsed().as_secs_f64() / period.as_secs_f64()).floor() as u64;
        if due > k {
            plant.late_steps.fetch_add(due - k, Ordering::Relaxed);
        }
        k = (k + 1).max(due);
    }
}

impl RobotInterface for SimRobot {
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        if let Some(e) = lock(&self.plant.failed).as_ref() {
            return Err(RobotError::Other(format!("simulated robot stopped: {e}")));
        }
        let state = lock(&self.plant.state);
        self.resets_at_read = self.plant.resets.load(Ordering::Relaxed);
        Ok(state.clone())
    }

    fn send(&mut self, t: &JointTargets) -> Result<(), RobotError> {
        if let Some(e) = lock(&self.plant.failed).as_ref() {
            return Err(RobotError::Other(format!("simulated robot stopped: {e}")));
        }
        *lock(&self.plant.targets) = Some(t.clone());
        Ok(())
    }

    fn name(&self) -> &'static str {
        "sim"
    }

    fn late_steps(&self) -> u64 {
        self.plant.late_steps.load(Ordering::Relaxed)
    }

    fn resets(&self) -> u64 {
        self.resets_at_read
    }

    fn falls(&self) -> u64 {
        self.plant.falls.load(Ordering::Relaxed)
    }
}

impl Drop for SimRobot {
    fn drop(&mut self) {
        self.plant.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::warn!("the simulated robot's thread panicked");
            }
        }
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
