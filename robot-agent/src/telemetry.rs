//! Telemetry off the control loop. The loop hands each tick's [`Sample`] to a bounded queue
//! and goes on (a full queue drops the sample and counts it: the loop never waits for a disk,
//! a network or a viewer); the telemetry thread encodes it as JSON, publishes it on Zenoh
//! (`keyest/<run>/robot/<id>/telemetry`), and logs it to the MCAP file and live Foxglove
//! clients (`/telemetry`) when asked for; on a ROS 2 robot it also publishes the tick as ROS 2
//! messages, and `record_format = "ros2"` records those instead (`ros2_telemetry.rs`).

use crate::config::{AgentConfig, InterfaceKind, RecordFormat};
use crate::ros2_telemetry::Ros2Telemetry;
use anyhow::Result;
use keyest_net::zenoh::{self, Wait};
use keyest_proto::NUM_JOINTS;
use keyest_record::{ChannelSpec, Live, Recording, Sinks};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::Duration;

/// One tick as the telemetry thread receives it.
#[derive(Debug, Clone)]
pub struct Sample {
    /// When the tick ran, Unix-epoch ns (the record's log time).
    pub unix_ns: u64,
    /// Agent clock, s.
    pub t_s: f64,
    pub damping: bool,
    pub reason: String,
    pub policy_version: u64,
    pub joint_target_rad: [f32; NUM_JOINTS],
    pub joint_pos_rad: Option<[f32; NUM_JOINTS]>,
    pub joint_vel_rad_s: Option<[f32; NUM_JOINTS]>,
    /// The policy's base velocity estimate, m/s in the base frame.
    pub base_lin_vel_estimate_m_s: Option<[f32; 3]>,
    pub cmd_vel: [f32; 3],
    pub inference_us: Option<f64>,
}

/// Ticks the queue holds: 2 s at 100 Hz.
const QUEUE_TICKS: usize = 200;

/// The queue's sending end and the thread behind it.
pub struct Telemetry {
    tx: Option<SyncSender<Sample>>,
    thread: Option<std::thread::JoinHandle<()>>,
    counts: Arc<Counts>,
}

#[derive(Default)]
struct Counts {
    dropped: AtomicU64,
    record_errors: AtomicU64,
}

/// The `/telemetry` channel's schema.
fn schema() -> String {
    keyest_record::object_schema(&[
        ("t_s", "number"),
        ("mode", "string"),
        ("reason", "string"),
        ("policy_version", "integer"),
        ("joint_target_rad", "number[]"),
        ("joint_pos_rad", "number[]"),
        ("cmd_vel", "number[]"),
        ("inference_us", "number"),
    ])
}

impl Telemetry {
    /// Opens the recording (the file of `cfg.record`, the live server of `cfg.foxglove`) and
    /// starts the thread; an unwritable file or a taken port fails here, before the loop.
    pub fn start(cfg: &AgentConfig, session: &zenoh::Session) -> Result<Self> {
        let publisher = session
            .declare_publisher(keyest_proto::keys::robot(&cfg.robot_id, "telemetry"))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let live = match &cfg.foxglove {
            Some(addr) => Some(Live::serve(
                addr,
                &format!("keyest agent {}", cfg.robot_id),
            )?),
            None => None,
        };
        let schema = schema();
        let ros = Ros2Telemetry::new(&cfg.ros2)?;
        let specs = match cfg.record_format {
            RecordFormat::Foxglove => vec![ChannelSpec::json(
                "/telemetry",
                "keyest.RobotTelemetry",
                &schema,
            )],
            RecordFormat::Ros2 => ros.specs(),
        };
        let recording = if cfg.record.is_some() || live.is_some() {
            Some(Recording::create(
                Sinks {
                    mcap: cfg.record.as_deref(),
                    live: live.as_ref(),
                },
                &specs,
            )?)
        } else {
            None
        };
        let mut ros_publishers = if cfg.interface == InterfaceKind::Ros2 {
            ros.declare_publishers(session, &cfg.ros2)?
        } else {
            Vec::new()
        };
        let format = cfg.record_format;
        let counts = Arc::new(Counts::default());
        let (tx, rx) = sync_channel::<Sample>(QUEUE_TICKS);
        let thread_counts = counts.clone();
        let thread = std::thread::Builder::new()
            .name("telemetry".into())
            .spawn(move || {
                let mut warn = keyest_net::RateLimitedLog::new(Duration::from_secs(5));
                let ros_recorded = recording.is_some() && format == RecordFormat::Ros2;
                for s in rx {
                    let tele = to_json(&s).to_string();
                    if ros_recorded || !ros_publishers.is_empty() {
                        for (k, topic, cdr) in ros.encode(&s) {
                            if let (true, Some(r)) = (ros_recorded, &recording) {
                                if let Err(e) = r.write_cdr(topic, s.unix_ns, &cdr) {
                                    warn.warn(|| {
                                        format!("robot agent: telemetry record failed: {e}")
                                    });
                                }
                            }
                            if let Some(Some(p)) = ros_publishers.get_mut(k) {
                                let _ = p.put(cdr);
                            }
                        }
                    }
                    let Some(r) = &recording else {
                        let _ = publisher.put(tele).wait();
                        continue;
                    };
                    if format == RecordFormat::Foxglove {
                        if let Err(e) = r.write_json_bytes("/telemetry", s.unix_ns, tele.as_bytes())
                        {
                            warn.warn(|| format!("robot agent: telemetry record failed: {e}"));
                        }
                    }
                    let _ = publisher.put(tele).wait();
                    let lost = r.write_errors();
                    if lost > thread_counts.record_errors.swap(lost, Ordering::Relaxed) {
                        warn.warn(|| format!("robot agent: {lost} telemetry file writes failed"));
                    }
                }
                if let Some(r) = recording {
                    if let Err(e) = r.finish() {
                        tracing::warn!("robot agent: the telemetry recording is incomplete: {e}");
                    }
                }
                drop(live);
            })?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            counts,
        })
    }

    /// Queues a tick's sample without waiting; a full queue drops it (counted).
    pub fn send(&self, s: Sample) {
        if let Some(tx) = &self.tx {
            match tx.try_send(s) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.counts.dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// Samples dropped because the telemetry thread fell behind.
    pub fn dropped(&self) -> u64 {
        self.counts.dropped.load(Ordering::Relaxed)
    }

    /// Records that could not be written (disk full, read-only directory).
    pub fn record_errors(&self) -> u64 {
        self.counts.record_errors.load(Ordering::Relaxed)
    }

    /// Drains the queue, finishes the file and stops the thread.
    pub fn finish(mut self) {
        self.tx.take();
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::warn!("robot agent: the telemetry thread panicked");
            }
        }
    }
}

fn to_json(s: &Sample) -> serde_json::Value {
    serde_json::json!({
        "t_s": s.t_s,
        "mode": if s.damping { "damping" } else { "policy" },
        "reason": s.reason,
        "policy_version": s.policy_version,
        "joint_target_rad": s.joint_target_rad,
        "joint_pos_rad": s.joint_pos_rad,
        "cmd_vel": s.cmd_vel,
        "inference_us": s.inference_us,
    })
}
