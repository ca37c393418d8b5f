//! The fixed-rate control loop: set up, then tick (swap, read, decide, act, record) until
//! stopped. Weights intake: `intake.rs`; the report: `report.rs`; telemetry: `telemetry.rs`.

use crate::config::{AgentConfig, InterfaceKind};
use crate::controller::{Controller, Decision};
use crate::intake::WeightsIntake;
use crate::interface::{RobotInterface, SimRobot, ZenohRobot};
use crate::report::{AgentReport, FallBook, Shared, TickTimes};
use crate::ros2_robot::Ros2Robot;
use crate::telemetry::{Sample, Telemetry};
use anyhow::Result;
use keyest_net::zenoh::{self, Wait};
use keyest_proto::keys;
use keyest_proto::sign::TrustedKeys;
use keyest_proto::wire::{unix_ns, CmdVel, JointTargets};
use keyest_sim::config::SimConfig;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// SCHED_FIFO for the calling thread (Linux); `Err` with the OS's reason otherwise.
fn make_realtime() -> std::result::Result<(), String> {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: sched_setscheduler(0, …) only changes the calling thread's policy; the
        // parameter struct is fully initialized.
        let rc = unsafe {
            let param = libc::sched_param { sched_priority: 80 };
            libc::sched_setscheduler(0, libc::SCHED_FIFO, &param)
        };
        if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error().to_string())
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        Err("real-time scheduling is implemented for Linux only".into())
    }
}

/// Sleeps until `deadline`: the OS sleep to within 300 µs, then a spin.
fn sleep_until(deadline: Instant) {
    const SPIN: Duration = Duration::from_micros(300);
    let now = Instant::now();
    if deadline > now + SPIN {
        std::thread::sleep(deadline - now - SPIN);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

/// Runs the agent on the robot its config names until `seconds` or `stop`.
pub fn run(cfg: AgentConfig, stop: &AtomicBool) -> Result<AgentReport> {
    keys::check_chunk("run name", &cfg.run).map_err(anyhow::Error::msg)?;
    keys::check_chunk("robot id", &cfg.robot_id).map_err(anyhow::Error::msg)?;
    if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0 && cfg.rate_hz <= 1000.0) {
        anyhow::bail!("rate_hz = {} must be in (0, 1000]", cfg.rate_hz);
    }
    // Refused before the robot is touched: an agent that would run anyone's weights.
    TrustedKeys::for_receiver("robot agent", &cfg.trusted_keys, cfg.allow_unsigned_weights)?;
    let mut sim = SimConfig::from_file_or_default(cfg.sim_config.as_deref())?;
    if let Some(kind) = cfg.terrain {
        sim.terrain.kind = kind;
    }
    let session = keyest_net::open(&cfg.net)?;
    let robot: Box<dyn RobotInterface> = match cfg.interface {
        InterfaceKind::Sim => Box::new(SimRobot::new(sim.clone(), cfg.seed)?),
        InterfaceKind::ZenohBridge => Box::new(ZenohRobot::new(
            &session,
            &cfg.robot_id,
            Duration::from_secs_f64(cfg.stale_after_ms / 1e3),
        )?),
        InterfaceKind::Ros2 => Box::new(Ros2Robot::new(
            &session,
            &cfg.ros2,
            Duration::from_secs_f64(cfg.stale_after_ms / 1e3),
        )?),
    };
    run_with(cfg, sim, robot, session, stop)
}

/// Runs the loop on a given robot and session: set up (weights intake and validator,
/// commands, status, telemetry), then tick — swap, read, decide, act, record — until `stop`
/// or `seconds`, and leave the robot damping.
pub fn run_with(
    cfg: AgentConfig,
    sim: SimConfig,
    mut robot: Box<dyn RobotInterface>,
    session: zenoh::Session,
    stop: &AtomicBool,
) -> Result<AgentReport> {
    // What this robot drives a policy with: the config's constants at the agent's own rate.
    let mut control = sim.control_constants();
    control.policy_hz = cfg.rate_hz as f32;
    let shared = Arc::new(Shared::new(
        &cfg.robot_id,
        robot.name(),
        !cfg.trusted_keys.is_empty(),
    ));
    let intake = WeightsIntake::start(&cfg, &session, control, &shared)?;
    let links = Links::declare(&cfg, &session, &shared)?;
    let telemetry = Telemetry::start(&cfg, &session)?;
    let mut controller = Controller::new(&sim, cfg.rate_hz);
    request_realtime(&cfg.robot_id, cfg.realtime);
    let mut clock = TickClock::new(cfg.rate_hz);
    let mut mode = ModeLog::new(&cfg.robot_id);
    let mut resets_seen = robot.resets();
    let mut falls = FallBook::default();
    while !stop.load(Ordering::Relaxed) && (cfg.seconds <= 0.0 || clock.elapsed_s() < cfg.seconds) {
        let (deadline, woke) = clock.wait();
        let swap_us = intake.swap_into(&mut controller, &shared);
        let state = robot.read_state();
        // A robot that started over (counted with the state just read) starts the policy
        // over: the new episode's state never meets the old one's history.
        let resets = robot.resets();
        if resets != resets_seen {
            resets_seen = resets;
            controller.restart();
        }
        let command = robot.command().unwrap_or_else(|| links.command());
        let d = controller.decide(&state, &command);
        let msg = JointTargets {
            sequence: clock.k,
            stamp_s: clock.stamp_s(woke),
            joint_pos_target_rad: d.joint_pos_target_rad,
            damping: d.damping,
            policy_version: controller.policy_version(),
        };
        if let Err(e) = robot.send(&msg) {
            tracing::warn!("robot agent: send failed: {e}");
        }
        mode.note(&d);
        telemetry.send(Sample {
            unix_ns: unix_ns(),
            t_s: msg.stamp_s,
            damping: d.damping,
            reason: d.reason.clone(),
            policy_version: msg.policy_version,
            joint_target_rad: msg.joint_pos_target_rad,
            joint_pos_rad: state.as_ref().ok().map(|s| s.joint_pos_rad),
            joint_vel_rad_s: state.as_ref().ok().map(|s| s.joint_vel_rad_s),
            base_lin_vel_estimate_m_s: d.base_lin_vel_estimate_m_s,
            cmd_vel: [
                command.lin_vel_x_m_s,
                command.lin_vel_y_m_s,
                command.yaw_rate_rad_s,
            ],
            inference_us: d.inference_us,
        });
        let tick = TickTimes {
            jitter_us: (woke - deadline).as_secs_f64() * 1e6,
            tick_us: woke.elapsed().as_secs_f64() * 1e6,
            inference_us: d.inference_us,
            swap_us,
            missed: Instant::now() > deadline + clock.period,
        };
        falls.note(controller.falls() + robot.falls(), &d);
        shared.count_tick(&tick, &d, robot.as_ref(), &telemetry, &falls);
        clock.advance();
    }
    let final_damping = leave_damping(robot.as_mut(), &sim, &controller, &clock);
    shared
        .report
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .final_damping = final_damping;
    intake.stop();
    telemetry.finish();
    Ok(shared.snapshot())
}

/// The loop's deadlines: tick `k` is due at `start + k·period`; after an overrun the deadlines
/// already past are skipped instead of bursting to catch up.
struct TickClock {
    start: Instant,
    period: Duration,
    k: u64,
}

impl TickClock {
    fn new(rate_hz: f64) -> Self {
        Self {
            start: Instant::now(),
            period: Duration::from_secs_f64(1.0 / rate_hz),
            k: 0,
        }
    }

    fn elapsed_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Sleeps until this tick's deadline; the deadline and the wake-up.
    fn wait(&self) -> (Instant, Instant) {
        let deadline = self.start + self.period.mul_f64(self.k as f64);
        sleep_until(deadline);
        (deadline, Instant::now())
    }

    fn stamp_s(&self, t: Instant) -> f64 {
        t.duration_since(self.start).as_secs_f64()
    }

    fn advance(&mut self) {
        self.k += 1;
        let due = (self.elapsed_s() / self.period.as_secs_f64()).floor() as u64;
        self.k = self.k.max(due);
    }
}

/// Logs each change of mode (policy, or damping and why) once, not every tick.
struct ModeLog {
    robot_id: String,
    mode: (&'static str, String),
}

impl ModeLog {
    fn new(robot_id: &str) -> Self {
        Self {
            robot_id: robot_id.to_string(),
            mode: ("damping", "no weights yet".to_string()),
        }
    }

    /// Logs `d` when its mode or the kind of its reason changed: the reason's figures (a stale
    /// state's age) change every tick and are not a new reason.
    fn note(&mut self, d: &Decision) {
        let new_mode = if d.damping { "damping" } else { "policy" };
        if new_mode != self.mode.0
            || (d.damping && reason_kind(&d.reason) != reason_kind(&self.mode.1))
        {
            let why = if d.damping {
                format!(" ({})", d.reason)
            } else {
                String::new()
            };
            tracing::info!("robot agent {}: mode {new_mode}{why}", self.robot_id);
            self.mode = (new_mode, d.reason.clone());
        }
    }
}

/// A damping reason without its figures ("state: robot state is stale (34.5 ms old, …)" is
/// "state: robot state is stale").
fn reason_kind(reason: &str) -> &str {
    reason.split(" (").next().unwrap_or_default()
}

/// SCHED_FIFO for the loop's thread when asked, saying what it got.
fn request_realtime(robot_id: &str, realtime: bool) {
    if !realtime {
        return;
    }
    match make_realtime() {
        Ok(()) => tracing::info!("robot agent {robot_id}: loop thread runs SCHED_FIFO"),
        Err(e) => tracing::warn!(
            "robot agent {robot_id}: no real-time scheduling ({e}); jitter will follow the load"
        ),
    }
}

/// Stopped (a signal, `seconds`, or the caller): the robot is left in damping at its measured
/// pose, never at the policy's last target. Whether the robot took the command.
fn leave_damping(
    robot: &mut dyn RobotInterface,
    sim: &SimConfig,
    controller: &Controller,
    clock: &TickClock,
) -> bool {
    let hold = match robot.read_state() {
        Ok(s) => s.joint_pos_rad,
        Err(_) => std::array::from_fn(|j| sim.control.default_angle_rad[j % 6]),
    };
    let last = JointTargets {
        sequence: clock.k,
        stamp_s: clock.elapsed_s(),
        joint_pos_target_rad: hold,
        damping: true,
        policy_version: controller.policy_version(),
    };
    match robot.send(&last) {
        Ok(()) => true,
        Err(e) => {
            tracing::warn!("robot agent: final damping command failed: {e}");
            false
        }
    }
}

/// The agent's Zenoh side besides weights: velocity commands in, status answered, telemetry
/// out, and its liveliness token (`keyest/<run>/status/robot/<id>`).
struct Links {
    cmd: Arc<Mutex<CmdVel>>,
    _cmd_sub: zenoh::pubsub::Subscriber<()>,
    _status_q: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Links {
    fn declare(cfg: &AgentConfig, session: &zenoh::Session, shared: &Arc<Shared>) -> Result<Self> {
        let cmd = Arc::new(Mutex::new(CmdVel {
            lin_vel_x_m_s: 0.0,
            lin_vel_y_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
        }));
        let _cmd_sub = declare_commands(session, &cfg.robot_id, &cmd, shared)?;
        let shared_q = shared.clone();
        let _status_q = session
            .declare_queryable(keys::robot(&cfg.robot_id, "status"))
            .callback(move |q| {
                let body = serde_json::to_string(&shared_q.snapshot()).unwrap_or_default();
                let _ = q.reply(q.key_expr().clone(), body).wait();
            })
            .wait()
            .map_err(zenoh_error)?;
        let _token = session
            .liveliness()
            .declare_token(keys::status(&cfg.run, "robot", &cfg.robot_id))
            .wait()
            .map_err(zenoh_error)?;
        Ok(Self {
            cmd,
            _cmd_sub,
            _status_q,
            _token,
        })
    }

    /// The newest velocity command.
    fn command(&self) -> CmdVel {
        *self.cmd.lock().unwrap_or_else(|p| p.into_inner())
    }
}

fn zenoh_error(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// Velocity commands: a malformed one is counted and the last good one stays.
fn declare_commands(
    session: &zenoh::Session,
    robot_id: &str,
    cmd: &Arc<Mutex<CmdVel>>,
    shared: &Arc<Shared>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let (cmd_cb, shared_cb) = (cmd.clone(), shared.clone());
    session
        .declare_subscriber(keys::robot(robot_id, "cmd_vel"))
        .callback(move |s| match CmdVel::decode(&s.payload().to_bytes()) {
            Ok(c) => *cmd_cb.lock().unwrap_or_else(|p| p.into_inner()) = c,
            Err(e) => {
                shared_cb.cmd_refused.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("robot agent: cmd_vel refused: {e}");
            }
        })
        .wait()
        .map_err(zenoh_error)
}
