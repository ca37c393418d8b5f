//! Episode recordings as MCAP, in Foxglove's conventions.
//!
//! Channels (JSON messages with JSON-schema schemas, which Foxglove decodes without plugins):
//! - `/tf` (`foxglove.FrameTransforms`): every body's pose in `world`, one message per step;
//! - `/joint_states`: joint names, positions, velocities, torques and targets;
//! - `/rewards`: the step's reward terms and total;
//! - `/base`: base height, velocity in the base frame, and the command.
//!
//! Log times and stamps are Unix-epoch nanoseconds: the wall clock when the recording began
//! plus the simulated time, so recordings line up with the cluster's other MCAP files.

use crate::env::{Env, StepResult};
use crate::rewards::TERM_NAMES;
use keyest_proto::JOINT_NAMES;
use keyest_record::{object_schema, JsonMcap, RecordError, FRAME_TRANSFORMS_SCHEMA};
use serde_json::json;
use std::path::Path;

/// Writes one env's steps to an MCAP file.
pub struct Recorder {
    mcap: JsonMcap,
    start_unix_ns: u64,
}

/// The channels every recording has.
pub const CHANNELS: [&str; 4] = ["/tf", "/joint_states", "/rewards", "/base"];

impl Recorder {
    /// Creates the file and declares the channels.
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        Self::create_with(path, &[])
    }

    /// Creates the file with `extra` channels `(topic, schema name, JSON schema)` beside the
    /// standard ones, written with [`Recorder::write`].
    pub fn create_with(path: &Path, extra: &[(&str, &str, &str)]) -> Result<Self, RecordError> {
        let joint_states = object_schema(&[
            ("timestamp", "timestamp"),
            ("name", "string[]"),
            ("position_rad", "number[]"),
            ("velocity_rad_s", "number[]"),
            ("torque_nm", "number[]"),
            ("target_rad", "number[]"),
        ]);
        let rewards = object_schema(&[
            ("timestamp", "timestamp"),
            ("terms", "number{}"),
            ("total", "number"),
        ]);
        let base = object_schema(&[
            ("timestamp", "timestamp"),
            ("height_m", "number"),
            ("lin_vel_base_m_s", "number[]"),
            ("cmd_lin_vel_m_s", "number[]"),
            ("cmd_yaw_rate_rad_s", "number"),
            ("foot_force_n", "number[]"),
        ]);
        let mut channels: Vec<(&str, &str, &str)> = vec![
            ("/tf", "foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA),
            ("/joint_states", "keyest.JointStates", &joint_states),
            ("/rewards", "keyest.RewardTerms", &rewards),
            ("/base", "keyest.BaseState", &base),
        ];
        channels.extend_from_slice(extra);
        let mcap = JsonMcap::create(path, &channels)?;
        let start_unix_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        Ok(Self {
            mcap,
            start_unix_ns,
        })
    }

    /// The log time of simulated time `t_s`, Unix-epoch ns.
    pub fn log_time_ns(&self, t_s: f64) -> u64 {
        self.start_unix_ns + (t_s * 1e9).round() as u64
    }

    /// Writes `value` on a declared channel at simulated time `t_s`.
    pub fn write(
        &mut self,
        topic: &str,
        t_s: f64,
        value: &serde_json::Value,
    ) -> Result<(), RecordError> {
        let t_ns = self.log_time_ns(t_s);
        self.mcap.write(topic, t_ns, value)
    }

    /// A Foxglove `timestamp` of simulated time `t_s`.
    pub fn stamp(&self, t_s: f64) -> serde_json::Value {
        let t_ns = self.log_time_ns(t_s);
        json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000})
    }

    /// Records the env's state after a step at simulated time `t_s`.
    pub fn record(
        &mut self,
        env: &Env,
        t_s: f64,
        step: Option<&StepResult>,
    ) -> Result<(), RecordError> {
        let stamp = self.stamp(t_s);
        let transforms: Vec<_> = env
            .link_poses()
            .into_iter()
            .map(|(name, p)| {
                json!({
                    "timestamp": stamp,
                    "parent_frame_id": "world",
                    "child_frame_id": name,
                    "translation": {"x": p.translation.x, "y": p.translation.y, "z": p.translation.z},
                    "rotation": {"x": p.rotation.x, "y": p.rotation.y, "z": p.rotation.z, "w": p.rotation.w},
                })
            })
            .collect();
        self.write("/tf", t_s, &json!({ "transforms": transforms }))?;
        let js = env.joint_state();
        self.write(
            "/joint_states",
            t_s,
            &json!({
                "timestamp": stamp,
                "name": JOINT_NAMES,
                "position_rad": js.pos_rad,
                "velocity_rad_s": js.vel_rad_s,
                "torque_nm": env.torque_nm,
                "target_rad": env.target_rad(),
            }),
        )?;
        let terms: serde_json::Map<_, _> = TERM_NAMES
            .iter()
            .zip(env.last_terms)
            .map(|(n, v)| (n.to_string(), json!(v)))
            .collect();
        self.write(
            "/rewards",
            t_s,
            &json!({"timestamp": stamp, "terms": terms, "total": step.map(|s| s.reward)}),
        )?;
        let (pose, linvel, _) = env.base_state();
        let v_b = pose.rotation.inverse() * linvel;
        let c = env.command;
        let ground = env
            .terrain()
            .height_at(pose.translation.x, pose.translation.y);
        self.write(
            "/base",
            t_s,
            &json!({
                "timestamp": stamp,
                "height_m": pose.translation.z - ground,
                "lin_vel_base_m_s": [v_b.x, v_b.y, v_b.z],
                "cmd_lin_vel_m_s": [c.lin_vel_x_m_s, c.lin_vel_y_m_s],
                "cmd_yaw_rate_rad_s": c.yaw_rate_rad_s,
                "foot_force_n": env.foot_force_n,
            }),
        )?;
        Ok(())
    }

    /// Writes the summary and closes the file.
    pub fn finish(self) -> Result<(), RecordError> {
        self.mcap.finish()
    }
}
