//! The fixed-rate control loop, its weights validator and status (telemetry: `telemetry.rs`).

use crate::config::{AgentConfig, InterfaceKind};
use crate::controller::{Controller, Decision};
use crate::interface::{RobotInterface, SimRobot, ZenohRobot};
use crate::stats::{percentiles, Percentiles};
use crate::telemetry::{Sample, Telemetry};
use anyhow::Result;
use keyest_net::zenoh::{self, Wait};
use keyest_policy::{PolicyWeights, Refusal, SingleStepActor, WeightsGate};
use keyest_proto::keys;
use keyest_proto::sign::TrustedKeys;
use keyest_proto::wire::{unix_ns, CmdVel, JointTargets};
use keyest_sim::config::SimConfig;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What the loop measured.
#[derive(Debug, Clone, Default, Serialize)]
pub struct AgentReport {
    pub robot_id: String,
    pub interface: String,
    /// Whether weights from the network must be signed by a trusted key (false only with
    /// `allow_unsigned_weights`).
    pub weights_authenticated: bool,
    pub mode: String,
    pub mode_reason: String,
    pub policy_version: Option<u64>,
    pub ticks: u64,
    pub deadline_misses: u64,
    /// Wake-up lateness against the absolute deadline (timing series cover the last ≤ 20 min).
    pub loop_jitter: Percentiles,
    /// Encoder + backbone per tick.
    pub inference: Percentiles,
    /// Whole tick (swap, state, inference, send, queueing the telemetry).
    pub tick: Percentiles,
    pub weights_swapped: u64,
    /// Ticks that swapped weights in and missed their deadline.
    pub swap_deadline_misses: u64,
    /// Longest time the loop itself spent swapping (taking the validated policy), µs.
    pub swap_in_loop_max_us: f64,
    pub weights_refused: u64,
    /// The same, by reason (`keyest_policy::Refusal::reason`: unsigned, untrusted_signer,
    /// bad_signature, replayed, malformed, bad_file, variant).
    pub weights_refused_by_reason: BTreeMap<String, u64>,
    /// From the learner's publication to swapped in at a tick.
    pub weight_swap_latency: Percentiles,
    pub damping_ticks: u64,
    pub cmd_vel_refused: u64,
    /// Malformed robot states refused (Zenoh bridge).
    pub states_refused: u64,
    /// Falls of the robot: upright to tilted past the training's fall limit in the measured
    /// state, plus those a robot reports itself (the simulated robot, which resets at once).
    pub robot_falls: u64,
    /// Those of them that came while the policy drove (the tick before was not damping): a
    /// robot left damping, waiting for weights or a state, collapses and falls too.
    pub robot_falls_under_policy: u64,
    /// Times the robot started over by itself (the simulated robot's new episodes); each
    /// restarts the policy as a training episode starts.
    pub robot_resets: u64,
    /// Policy periods the simulated robot fell behind the wall clock on its own thread (its
    /// physics, not the agent's loop; 0 for a real robot).
    pub robot_late_steps: u64,
    /// The loop's last command, once stopped, was damping (sent to the robot).
    pub final_damping: bool,
    /// Telemetry records that could not be written (disk full, read-only directory): counted
    /// and logged, never a reason to leave the loop.
    pub record_errors: u64,
    /// Ticks whose telemetry was dropped because the telemetry thread fell behind.
    pub telemetry_dropped: u64,
}

/// Timing samples kept per series: 20 minutes at 100 Hz. Older halves are dropped, so a robot
/// running for days neither grows without bound nor copies megabytes per status query.
const TIMING_WINDOW: usize = 120_000;

fn push_bounded(v: &mut Vec<f32>, x: f32) {
    if v.len() >= TIMING_WINDOW {
        v.drain(..TIMING_WINDOW / 2);
    }
    v.push(x);
}

#[derive(Default)]
struct Timing {
    jitter_us: Vec<f32>,
    inference_us: Vec<f32>,
    tick_us: Vec<f32>,
    swap_us: Vec<f32>,
}

struct Shared {
    report: Mutex<AgentReport>,
    timing: Mutex<Timing>,
    refused: AtomicU64,
    refused_by: Mutex<BTreeMap<String, u64>>,
    cmd_refused: AtomicU64,
}

impl Shared {
    fn new(robot_id: &str, interface: &str, weights_authenticated: bool) -> Self {
        Self {
            report: Mutex::new(AgentReport {
                robot_id: robot_id.to_string(),
                interface: interface.into(),
                weights_authenticated,
                mode: "damping".into(),
                mode_reason: "no weights yet".into(),
                ..Default::default()
            }),
            timing: Mutex::new(Timing::default()),
            refused: AtomicU64::new(0),
            refused_by: Mutex::new(BTreeMap::new()),
            cmd_refused: AtomicU64::new(0),
        }
    }

    fn snapshot(&self) -> AgentReport {
        let mut r = self
            .report
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        let t = {
            let g = self.timing.lock().unwrap_or_else(|p| p.into_inner());
            (
                g.jitter_us.clone(),
                g.inference_us.clone(),
                g.tick_us.clone(),
                g.swap_us.clone(),
            )
        };
        r.loop_jitter = percentiles(&t.0);
        r.inference = percentiles(&t.1);
        r.tick = percentiles(&t.2);
        r.weight_swap_latency = percentiles(&t.3);
        r.weights_refused = self.refused.load(Ordering::Relaxed);
        r.weights_refused_by_reason = self
            .refused_by
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        r.cmd_vel_refused = self.cmd_refused.load(Ordering::Relaxed);
        r
    }
}

/// A validated policy waiting to be swapped in, already in the loop's single-step form.
struct Ready {
    actor: SingleStepActor,
    published_unix_ns: u64,
}

fn ready(w: &PolicyWeights, published_unix_ns: u64) -> Result<Ready, String> {
    Ok(Ready {
        actor: SingleStepActor::new(w).map_err(|e| e.to_string())?,
        published_unix_ns,
    })
}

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
        let command = links.command();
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

/// The robot's falls, and which of them came while the policy drove.
#[derive(Default)]
struct FallBook {
    total: u64,
    under_policy: u64,
    /// The last tick's decision was the policy's.
    driving: bool,
}

impl FallBook {
    /// This tick's fall count (the measured state's and the robot's own) and decision.
    fn note(&mut self, total: u64, d: &Decision) {
        if self.driving {
            self.under_policy += total.saturating_sub(self.total);
        }
        self.total = total;
        self.driving = !d.damping;
    }
}

/// One tick's timings.
struct TickTimes {
    jitter_us: f64,
    tick_us: f64,
    inference_us: Option<f64>,
    swap_us: Option<f64>,
    missed: bool,
}

impl Shared {
    /// One tick into the timing windows and the report.
    fn count_tick(
        &self,
        t: &TickTimes,
        d: &Decision,
        robot: &dyn RobotInterface,
        telemetry: &Telemetry,
        falls: &FallBook,
    ) {
        {
            let mut w = self.timing.lock().unwrap_or_else(|p| p.into_inner());
            push_bounded(&mut w.jitter_us, t.jitter_us as f32);
            push_bounded(&mut w.tick_us, t.tick_us as f32);
            if let Some(i) = t.inference_us {
                push_bounded(&mut w.inference_us, i as f32);
            }
            if let Some(s) = t.swap_us {
                push_bounded(&mut w.swap_us, s as f32);
            }
        }
        let mut rep = self.report.lock().unwrap_or_else(|p| p.into_inner());
        rep.ticks += 1;
        rep.states_refused = robot.states_refused();
        rep.robot_late_steps = robot.late_steps();
        rep.robot_falls = falls.total;
        rep.robot_falls_under_policy = falls.under_policy;
        rep.robot_resets = robot.resets();
        rep.record_errors = telemetry.record_errors();
        rep.telemetry_dropped = telemetry.dropped();
        rep.mode = if d.damping { "damping" } else { "policy" }.into();
        rep.mode_reason = d.reason.clone();
        if d.damping {
            rep.damping_ticks += 1;
        }
        if t.missed {
            rep.deadline_misses += 1;
            if t.swap_us.is_some() {
                rep.swap_deadline_misses += 1;
            }
        }
    }
}

/// Weights in: the subscriber only queues Zenoh's buffers; a validator thread decodes,
/// checks (signature, replay, hash, file, variant, control constants) and builds the
/// single-step actor; the loop swaps a ready one in between ticks by moving one pointer.
struct WeightsIntake {
    ready: Arc<Mutex<Option<Ready>>>,
    /// Replaced policies are freed on the validator thread too (megabytes to unmap).
    retire: mpsc::Sender<SingleStepActor>,
    done: Arc<AtomicBool>,
    validator: std::thread::JoinHandle<()>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

/// The validator thread: decodes, verifies and checks each weights message off the control
/// loop, builds the actor of the accepted ones for the loop to swap in, counts refusals by
/// reason, and drops the actors the loop retired (their memory is freed here, not in a tick).
fn spawn_validator(
    mut gate: WeightsGate,
    rx: mpsc::Receiver<zenoh::bytes::ZBytes>,
    retired: mpsc::Receiver<SingleStepActor>,
    ready: Arc<Mutex<Option<Ready>>>,
    shared: Arc<Shared>,
    done: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while !done.load(Ordering::Relaxed) {
            while retired.try_recv().is_ok() {}
            let Ok(bytes) = rx.recv_timeout(Duration::from_millis(20)) else {
                continue;
            };
            let accepted = gate.accept(&bytes.to_bytes()).and_then(|a| {
                a.map(|(msg, w)| self::ready(&w, msg.published_unix_ns))
                    .transpose()
                    .map_err(Refusal::File)
            });
            match accepted {
                Ok(Some(r)) => *ready.lock().unwrap_or_else(|p| p.into_inner()) = Some(r),
                Ok(None) => {}
                Err(e) => {
                    shared.refused.fetch_add(1, Ordering::Relaxed);
                    *shared
                        .refused_by
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .entry(e.reason().to_string())
                        .or_default() += 1;
                    tracing::warn!("robot agent: weights refused: {e}");
                }
            }
        }
    })
}

impl WeightsIntake {
    fn start(
        cfg: &AgentConfig,
        session: &zenoh::Session,
        control: keyest_proto::control::ControlConstants,
        shared: &Arc<Shared>,
    ) -> Result<Self> {
        let ready: Arc<Mutex<Option<Ready>>> = Arc::new(Mutex::new(None));
        let (tx, rx) = mpsc::sync_channel::<zenoh::bytes::ZBytes>(4);
        let tx_sub = tx.clone();
        let sub = session
            .declare_subscriber(keys::weights(&cfg.run))
            .callback(move |s| {
                let _ = tx_sub.try_send(s.payload().clone());
            })
            .wait()
            .map_err(zenoh_error)?;
        let trusted = TrustedKeys::for_receiver(
            "robot agent",
            &cfg.trusted_keys,
            cfg.allow_unsigned_weights,
        )?;
        if !trusted.enforced() {
            tracing::warn!(
                "robot agent {}: allow_unsigned_weights: weights are not authenticated (any peer can supply them)",
                cfg.robot_id
            );
        }
        let done = Arc::new(AtomicBool::new(false));
        let (retire, retired) = mpsc::channel::<SingleStepActor>();
        let gate = WeightsGate::new(trusted, cfg.variant).expect_control(control.clone());
        let validator = spawn_validator(
            gate,
            rx,
            retired,
            ready.clone(),
            shared.clone(),
            done.clone(),
        );
        if let Some(p) = &cfg.weights_file {
            let w = PolicyWeights::load(p, &candle_core::Device::Cpu, None)?;
            keyest_policy::accept::check_control(&w, Some(&control)).map_err(|e| {
                anyhow::anyhow!(
                    "{}: control constants differ from this robot's: {e}",
                    p.display()
                )
            })?;
            let r = self::ready(&w, unix_ns()).map_err(anyhow::Error::msg)?;
            *ready.lock().unwrap_or_else(|p| p.into_inner()) = Some(r);
        } else if let Ok(replies) = session
            .get(keys::weights_latest(&cfg.run))
            .timeout(Duration::from_secs(2))
            .wait()
        {
            // A late joiner takes the learner's cached newest weights.
            while let Ok(r) = replies.recv() {
                if let Ok(s) = r.result() {
                    let _ = tx.try_send(s.payload().clone());
                }
            }
        }
        Ok(Self {
            ready,
            retire,
            done,
            validator,
            _sub: sub,
        })
    }

    /// Swaps validated weights in, if any are ready (never waits for the validator): the
    /// latency from publication in µs when it did.
    fn swap_into(&self, controller: &mut Controller, shared: &Shared) -> Option<f64> {
        let swap_started = Instant::now();
        let r = self.ready.try_lock().ok()?.take()?;
        let latency_us = unix_ns().saturating_sub(r.published_unix_ns) as f64 / 1e3;
        let v = r.actor.policy_version;
        if let Some(old) = controller.swap_in(r.actor) {
            let _ = self.retire.send(old);
        }
        let in_loop_us = swap_started.elapsed().as_secs_f64() * 1e6;
        let mut rep = shared.report.lock().unwrap_or_else(|p| p.into_inner());
        rep.policy_version = Some(v);
        rep.weights_swapped += 1;
        rep.swap_in_loop_max_us = rep.swap_in_loop_max_us.max(in_loop_us);
        Some(latency_us)
    }

    fn stop(self) {
        self.done.store(true, Ordering::Relaxed);
        let _ = self.validator.join();
    }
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
