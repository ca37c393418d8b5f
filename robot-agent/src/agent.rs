//! The fixed-rate control loop, its weights validator, telemetry and status.

use crate::interface::{RobotInterface, SimRobot, ZenohRobot};
use crate::stats::{percentiles, Percentiles};
use anyhow::Result;
use keyest_net::zenoh::{self, Wait};
use keyest_net::NetConfig;
use keyest_policy::{Histories, PolicyWeights, Refusal, SingleStepActor, Variant, WeightsGate};
use keyest_proto::observe::{
    actor_frame, command_block, observation, CommandSignal, Proprioception,
};
use keyest_proto::sign::TrustedKeys;
use keyest_proto::wire::{unix_ns, CmdVel, JointTargets};
use keyest_proto::{keys, NUM_JOINTS};
use keyest_sim::config::SimConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Which robot the agent drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InterfaceKind {
    /// The simulator (default).
    Sim,
    /// A real robot's driver over Zenoh.
    ZenohBridge,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// The training run whose weights to follow.
    pub run: String,
    pub robot_id: String,
    pub net: NetConfig,
    pub interface: InterfaceKind,
    /// Control rate, Hz (the paper's policy rate: 100).
    pub rate_hz: f64,
    /// Stop after this long (0: run until stopped), s.
    pub seconds: f64,
    /// A bridge state older than this is stale (damping), ms.
    pub stale_after_ms: f64,
    /// Only accept weights of this variant (any when absent).
    pub variant: Option<Variant>,
    /// Simulator config of the simulated robot and of the control constants (default pose,
    /// action scale, clip, gait): it must match the training run's.
    pub sim_config: Option<PathBuf>,
    pub seed: u64,
    /// Record 100 Hz telemetry to this MCAP file.
    pub record: Option<PathBuf>,
    /// Start without weights from a file (else the learner's broadcast).
    pub weights_file: Option<PathBuf>,
    /// Public keys (`*.pub` of `keyest keygen`) whose weights this agent runs; empty: weights
    /// are not authenticated. A `weights_file` given locally is the operator's and needs none.
    pub trusted_keys: Vec<PathBuf>,
    /// Ask for real-time scheduling (SCHED_FIFO) for the loop thread; without the privilege
    /// the loop runs at normal priority and says so.
    pub realtime: bool,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            run: "local".into(),
            robot_id: "sim0".into(),
            net: NetConfig {
                listen: vec![],
                connect: vec![keyest_net::DEFAULT_LEARNER_ENDPOINT.into()],
                zenoh_config: None,
            },
            interface: InterfaceKind::Sim,
            rate_hz: 100.0,
            seconds: 0.0,
            stale_after_ms: 30.0,
            variant: None,
            sim_config: None,
            seed: 7,
            record: None,
            weights_file: None,
            trusted_keys: Vec::new(),
            realtime: true,
        }
    }
}

/// What the loop measured.
#[derive(Debug, Clone, Default, Serialize)]
pub struct AgentReport {
    pub robot_id: String,
    pub interface: String,
    pub mode: String,
    pub mode_reason: String,
    pub policy_version: Option<u64>,
    pub ticks: u64,
    pub deadline_misses: u64,
    /// Wake-up lateness against the absolute deadline (timing series cover the last ≤ 20 min).
    pub loop_jitter: Percentiles,
    /// Encoder + backbone per tick.
    pub inference: Percentiles,
    /// Whole tick (state, inference, send, telemetry).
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
    /// The loop's last command, once stopped, was damping (sent to the robot).
    pub final_damping: bool,
    /// Telemetry records that could not be written (disk full, read-only directory): counted
    /// and logged, never a reason to leave the loop.
    pub record_errors: u64,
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
    let sim = SimConfig::from_file_or_default(cfg.sim_config.as_deref())?;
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

/// Runs the loop on a given robot and session.
pub fn run_with(
    cfg: AgentConfig,
    sim: SimConfig,
    mut robot: Box<dyn RobotInterface>,
    session: zenoh::Session,
    stop: &AtomicBool,
) -> Result<AgentReport> {
    let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
    // What this robot drives a policy with: the config's constants at the agent's own rate.
    let mut control = sim.control_constants();
    control.policy_hz = cfg.rate_hz as f32;
    let shared = Arc::new(Shared {
        report: Mutex::new(AgentReport {
            robot_id: cfg.robot_id.clone(),
            interface: robot.name().into(),
            mode: "damping".into(),
            mode_reason: "no weights yet".into(),
            ..Default::default()
        }),
        timing: Mutex::new(Timing::default()),
        refused: AtomicU64::new(0),
        refused_by: Mutex::new(BTreeMap::new()),
        cmd_refused: AtomicU64::new(0),
    });

    // Weights: the subscriber only queues bytes; the validator thread does the work.
    let ready: Arc<Mutex<Option<Ready>>> = Arc::new(Mutex::new(None));
    // The payload travels as Zenoh's own buffer: the one contiguous copy happens on the
    // validator thread, not in Zenoh's callback.
    let (tx, rx) = mpsc::sync_channel::<zenoh::bytes::ZBytes>(4);
    let tx_sub = tx.clone();
    let _weights_sub = session
        .declare_subscriber(keys::weights(&cfg.run))
        .callback(move |s| {
            let _ = tx_sub.try_send(s.payload().clone());
        })
        .wait()
        .map_err(z)?;
    let trusted = TrustedKeys::load(&cfg.trusted_keys)?;
    if !trusted.enforced() {
        tracing::warn!(
            "robot agent {}: no trusted_keys: weights are not authenticated (any peer can supply them)",
            cfg.robot_id
        );
    }
    let validator_done = Arc::new(AtomicBool::new(false));
    // Replaced policies are freed here too, not on the loop's thread (megabytes to unmap).
    let (retire, retired) = mpsc::channel::<SingleStepActor>();
    let validator = {
        let (ready, shared, done) = (ready.clone(), shared.clone(), validator_done.clone());
        let mut gate = WeightsGate::new(trusted, cfg.variant).expect_control(control.clone());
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
    };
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

    // Velocity commands.
    let cmd = Arc::new(Mutex::new(CmdVel {
        lin_vel_x_m_s: 0.0,
        lin_vel_y_m_s: 0.0,
        yaw_rate_rad_s: 0.0,
    }));
    let (cmd_cb, shared_cb) = (cmd.clone(), shared.clone());
    let _cmd_sub = session
        .declare_subscriber(keys::robot(&cfg.robot_id, "cmd_vel"))
        .callback(move |s| match CmdVel::decode(&s.payload().to_bytes()) {
            Ok(c) => *cmd_cb.lock().unwrap_or_else(|p| p.into_inner()) = c,
            Err(e) => {
                shared_cb.cmd_refused.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("robot agent: cmd_vel refused: {e}");
            }
        })
        .wait()
        .map_err(z)?;
    let shared_q = shared.clone();
    let _status_q = session
        .declare_queryable(keys::robot(&cfg.robot_id, "status"))
        .callback(move |q| {
            let body = serde_json::to_string(&shared_q.snapshot()).unwrap_or_default();
            let _ = q.reply(q.key_expr().clone(), body).wait();
        })
        .wait()
        .map_err(z)?;
    let telemetry = session
        .declare_publisher(keys::robot(&cfg.robot_id, "telemetry"))
        .wait()
        .map_err(z)?;
    let _token = session
        .liveliness()
        .declare_token(keys::status(&cfg.run, "robot", &cfg.robot_id))
        .wait()
        .map_err(z)?;
    let mut recorder = match &cfg.record {
        Some(p) => Some(keyest_sim::record::JsonMcap::create(
            p,
            &[(
                "/telemetry",
                "keyest.RobotTelemetry",
                keyest_sim::record::OBJECT_SCHEMA_JSON,
            )],
        )?),
        None => None,
    };

    // Control constants: the training run's.
    let c = &sim.control;
    let default_rad: [f32; NUM_JOINTS] = std::array::from_fn(|k| c.default_angle_rad[k % 6]);
    let scale: [f32; NUM_JOINTS] = std::array::from_fn(|k| c.action_scale[k % 6]);
    let clip = c.action_clip;
    let gait_hz = 0.5 * (sim.gait.frequency_hz[0] + sim.gait.frequency_hz[1]);
    let swing_ratio = 0.5 * (sim.gait.swing_ratio[0] + sim.gait.swing_ratio[1]);
    let dt = 1.0 / cfg.rate_hz;
    let period = Duration::from_secs_f64(dt);

    if cfg.realtime {
        match make_realtime() {
            Ok(()) => tracing::info!("robot agent {}: loop thread runs SCHED_FIFO", cfg.robot_id),
            Err(e) => tracing::warn!(
                "robot agent {}: no real-time scheduling ({e}); jitter will follow the load",
                cfg.robot_id
            ),
        }
    }
    let mut record_errors = 0u64;
    let mut record_warn = keyest_net::RateLimitedLog::new(Duration::from_secs(5));
    let mut policy: Option<SingleStepActor> = None;
    let mut nan_latched = false;
    let mut prev_action = [0.0f32; NUM_JOINTS];
    let mut history: Option<Histories> = None;
    let mut gait_phase = 0.0f32;
    let mut mode = ("damping", "no weights yet".to_string());
    let start = Instant::now();
    let mut k: u64 = 0;
    while !stop.load(Ordering::Relaxed)
        && (cfg.seconds <= 0.0 || start.elapsed().as_secs_f64() < cfg.seconds)
    {
        let deadline = start + period.mul_f64(k as f64);
        sleep_until(deadline);
        let woke = Instant::now();
        let jitter_us = (woke - deadline).as_secs_f64() * 1e6;

        // Swap in validated weights between ticks.
        let mut swap_us = None;
        let swap_started = Instant::now();
        if let Ok(mut slot) = ready.try_lock() {
            if let Some(r) = slot.take() {
                swap_us = Some(unix_ns().saturating_sub(r.published_unix_ns) as f64 / 1e3);
                let v = r.actor.policy_version;
                if let Some(old) = policy.replace(r.actor) {
                    let _ = retire.send(old);
                }
                nan_latched = false;
                let in_loop_us = swap_started.elapsed().as_secs_f64() * 1e6;
                let mut rep = shared.report.lock().unwrap_or_else(|p| p.into_inner());
                rep.policy_version = Some(v);
                rep.weights_swapped += 1;
                rep.swap_in_loop_max_us = rep.swap_in_loop_max_us.max(in_loop_us);
            }
        }

        let state = robot.read_state();
        let command = *cmd.lock().unwrap_or_else(|p| p.into_inner());
        let mut infer_us = None;
        let (targets, damping, reason) = match (&state, &mut policy) {
            (Err(e), _) => (None, true, format!("state: {e}")),
            (Ok(_), None) => (None, true, "no weights yet".to_string()),
            (Ok(_), Some(_)) if nan_latched => (None, true, "non-finite action".to_string()),
            (Ok(s), Some(p)) => {
                let prop = Proprioception {
                    projected_gravity: s.projected_gravity,
                    base_ang_vel_rad_s: s.base_ang_vel_rad_s,
                    joint_pos_offset_rad: std::array::from_fn(|j| {
                        s.joint_pos_rad[j] - default_rad[j]
                    }),
                    joint_vel_rad_s: s.joint_vel_rad_s,
                    prev_action,
                };
                let signal = CommandSignal {
                    gait_phase,
                    gait_frequency_hz: gait_hz,
                    swing_ratio,
                    lin_vel_x_m_s: command.lin_vel_x_m_s,
                    lin_vel_y_m_s: command.lin_vel_y_m_s,
                    yaw_rate_rad_s: command.yaw_rate_rad_s,
                };
                let frame = actor_frame(&observation(&prop), &command_block(&signal));
                match &mut history {
                    Some(h) => h.push(&frame, &[false]),
                    None => history = Some(Histories::filled(&frame)),
                }
                let t0 = Instant::now();
                let hist = history.as_ref().map(|h| h.as_slice()).unwrap_or(&[]);
                let action = p.act(hist);
                infer_us = Some(t0.elapsed().as_secs_f64() * 1e6);
                match action {
                    Ok(a) if a.iter().all(|x| x.is_finite()) => {
                        let a: [f32; NUM_JOINTS] = std::array::from_fn(|j| a[j].clamp(-clip, clip));
                        prev_action = a;
                        let t: [f32; NUM_JOINTS] =
                            std::array::from_fn(|j| default_rad[j] + scale[j] * a[j]);
                        (Some(t), false, String::new())
                    }
                    Ok(_) => {
                        nan_latched = true;
                        (None, true, "non-finite action".to_string())
                    }
                    Err(e) => (None, true, format!("inference failed: {e}")),
                }
            }
        };
        if damping {
            // A restart from damping begins a fresh history and action memory.
            history = None;
            prev_action = [0.0; NUM_JOINTS];
        }
        let hold = match &state {
            Ok(s) => s.joint_pos_rad,
            Err(_) => default_rad,
        };
        let targets_rad = targets.unwrap_or(hold);
        let msg = JointTargets {
            sequence: k,
            stamp_s: woke.duration_since(start).as_secs_f64(),
            joint_pos_target_rad: targets_rad,
            damping,
            policy_version: policy.as_ref().map(|p| p.policy_version).unwrap_or(0),
        };
        if let Err(e) = robot.send(&msg) {
            tracing::warn!("robot agent: send failed: {e}");
        }
        gait_phase = (gait_phase + gait_hz * dt as f32).rem_euclid(1.0);
        let new_mode = if damping { "damping" } else { "policy" };
        if new_mode != mode.0 || (damping && reason != mode.1) {
            tracing::info!(
                "robot agent {}: mode {new_mode}{}",
                cfg.robot_id,
                if damping {
                    format!(" ({reason})")
                } else {
                    String::new()
                }
            );
            mode = (new_mode, reason.clone());
        }
        let tele = serde_json::json!({
            "t_s": msg.stamp_s,
            "mode": new_mode,
            "reason": reason,
            "policy_version": msg.policy_version,
            "joint_target_rad": targets_rad,
            "joint_pos_rad": state.as_ref().ok().map(|s| s.joint_pos_rad),
            "cmd_vel": [command.lin_vel_x_m_s, command.lin_vel_y_m_s, command.yaw_rate_rad_s],
            "inference_us": infer_us,
        });
        let _ = telemetry.put(tele.to_string()).wait();
        if let Some(r) = &mut recorder {
            if let Err(e) = r.write("/telemetry", unix_ns(), &tele) {
                record_errors += 1;
                record_warn.warn(|| format!("robot agent: telemetry record failed: {e}"));
            }
        }
        let tick_us = woke.elapsed().as_secs_f64() * 1e6;
        {
            let mut t = shared.timing.lock().unwrap_or_else(|p| p.into_inner());
            push_bounded(&mut t.jitter_us, jitter_us as f32);
            push_bounded(&mut t.tick_us, tick_us as f32);
            if let Some(i) = infer_us {
                push_bounded(&mut t.inference_us, i as f32);
            }
            if let Some(s) = swap_us {
                push_bounded(&mut t.swap_us, s as f32);
            }
        }
        {
            let mut rep = shared.report.lock().unwrap_or_else(|p| p.into_inner());
            rep.ticks += 1;
            rep.states_refused = robot.states_refused();
            rep.record_errors = record_errors;
            rep.mode = new_mode.into();
            rep.mode_reason = reason;
            if damping {
                rep.damping_ticks += 1;
            }
            if Instant::now() > deadline + period {
                rep.deadline_misses += 1;
                if swap_us.is_some() {
                    rep.swap_deadline_misses += 1;
                }
            }
        }
        k += 1;
        // After an overrun, skip the deadlines already past instead of bursting to catch up.
        let due = (start.elapsed().as_secs_f64() / dt).floor() as u64;
        if due > k {
            k = due;
        }
    }
    // Stopped (a signal, `seconds`, or the caller): the robot is left in damping, never at the
    // policy's last target.
    let hold = robot
        .read_state()
        .map(|s| s.joint_pos_rad)
        .unwrap_or(default_rad);
    let last = JointTargets {
        sequence: k,
        stamp_s: start.elapsed().as_secs_f64(),
        joint_pos_target_rad: hold,
        damping: true,
        policy_version: policy.as_ref().map(|p| p.policy_version).unwrap_or(0),
    };
    let final_damping = match robot.send(&last) {
        Ok(()) => true,
        Err(e) => {
            tracing::warn!("robot agent: final damping command failed: {e}");
            false
        }
    };
    shared
        .report
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .final_damping = final_damping;
    validator_done.store(true, Ordering::Relaxed);
    let _ = validator.join();
    if let Some(r) = recorder {
        if let Err(e) = r.finish() {
            tracing::warn!("robot agent: the telemetry recording could not be finished: {e}");
        }
    }
    Ok(shared.snapshot())
}
