//! What the agent measured and reports (`keyest/robot/<id>/status`, the final report): the
//! report's fields, the bounded timing windows, and the per-tick bookkeeping.

use crate::controller::Decision;
use crate::interface::RobotInterface;
use crate::stats::{percentiles, Percentiles};
use crate::telemetry::Telemetry;
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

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
    /// Robot states refused (Zenoh bridge: malformed; ROS 2: any sample refused).
    pub states_refused: u64,
    /// The same by reason (ROS 2: malformed, wrong_type, missing_joints, unknown_joints,
    /// wrong_length, non_finite, implausible, cmd_vel).
    pub states_refused_by_reason: BTreeMap<String, u64>,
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
pub(crate) const TIMING_WINDOW: usize = 120_000;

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

/// The report as the loop, the validator thread and the status query share it.
pub(crate) struct Shared {
    pub(crate) report: Mutex<AgentReport>,
    timing: Mutex<Timing>,
    pub(crate) refused: AtomicU64,
    pub(crate) refused_by: Mutex<BTreeMap<String, u64>>,
    pub(crate) cmd_refused: AtomicU64,
}

impl Shared {
    pub(crate) fn new(robot_id: &str, interface: &str, weights_authenticated: bool) -> Self {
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

    pub(crate) fn snapshot(&self) -> AgentReport {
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

/// The robot's falls, and which of them came while the policy drove.
#[derive(Default)]
pub(crate) struct FallBook {
    total: u64,
    under_policy: u64,
    /// The last tick's decision was the policy's.
    driving: bool,
}

impl FallBook {
    /// This tick's fall count (the measured state's and the robot's own) and decision.
    pub(crate) fn note(&mut self, total: u64, d: &Decision) {
        if self.driving {
            self.under_policy += total.saturating_sub(self.total);
        }
        self.total = total;
        self.driving = !d.damping;
    }
}

/// One tick's timings.
pub(crate) struct TickTimes {
    pub(crate) jitter_us: f64,
    pub(crate) tick_us: f64,
    pub(crate) inference_us: Option<f64>,
    pub(crate) swap_us: Option<f64>,
    pub(crate) missed: bool,
}

impl Shared {
    /// One tick into the timing windows and the report.
    pub(crate) fn count_tick(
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
        let refused = robot.states_refused();
        if refused != rep.states_refused {
            rep.states_refused = refused;
            rep.states_refused_by_reason = robot.states_refused_by_reason();
        }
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
