//! Episode recordings in Foxglove's conventions, to an MCAP file, to live Foxglove clients, or
//! both (`keyest_record::Recording`).
//!
//! Channels:
//! - `/tf` (`foxglove.FrameTransforms`): every body's pose in `world`, one message per step;
//! - `/robot` (`foxglove.SceneUpdate`): the URDF's collision primitives (boxes, cylinders,
//!   spheres) as one entity per body, locked to the body's frame, so the 3D panel draws the
//!   robot from the recording alone. Sent at the start and once per simulated second, so a
//!   live client that connects late, or a reader that seeks, has it;
//! - `/joint_states`: joint names, positions, velocities, torques and targets;
//! - `/rewards`: the step's reward terms and total;
//! - `/base`: base height, velocity in the base frame, the command and the foot forces.
//!
//! Log times and stamps are Unix-epoch nanoseconds: the wall clock when the recording began
//! plus the simulated time, so recordings line up with the cluster's other MCAP files.

use crate::env::Env;
use crate::model::{Geometry, RobotModel};
use crate::physics::Pose;
use crate::rewards::TERM_NAMES;
use keyest_proto::JOINT_NAMES;
use keyest_record::messages::{
    Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms, Quaternion,
    SceneEntity, SceneUpdate, SpherePrimitive, Vector3,
};
use keyest_record::schema::{json_stamp, stamp};
use keyest_record::{object_schema, ChannelSpec, RecordError, Recording, Sinks};
use serde_json::json;

/// Writes one env's steps to a recording.
pub struct Recorder {
    rec: Recording,
    scene: SceneUpdate,
    start_unix_ns: u64,
    /// Simulated time the body was last sent at.
    scene_sent_s: Option<f64>,
}

/// The channels every recording has.
pub const CHANNELS: [&str; 5] = ["/tf", "/robot", "/joint_states", "/rewards", "/base"];

/// Simulated seconds between resends of the robot's body.
const SCENE_PERIOD_S: f64 = 1.0;

impl Recorder {
    /// Starts a recording of `model`'s robot to `sinks`, with `extra` channels beside the
    /// standard ones (written with [`Recorder::write`]).
    pub fn create(
        sinks: Sinks<'_>,
        model: &RobotModel,
        extra: &[ChannelSpec<'_>],
    ) -> Result<Self, RecordError> {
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
        let mut channels = vec![
            ChannelSpec::FrameTransforms { topic: "/tf" },
            ChannelSpec::SceneUpdate { topic: "/robot" },
            ChannelSpec::json("/joint_states", "keyest.JointStates", &joint_states),
            ChannelSpec::json("/rewards", "keyest.RewardTerms", &rewards),
            ChannelSpec::json("/base", "keyest.BaseState", &base),
        ];
        channels.extend_from_slice(extra);
        let rec = Recording::create(sinks, &channels)?;
        let start_unix_ns = keyest_proto::wire::unix_ns();
        Ok(Self {
            rec,
            scene: robot_scene(model),
            start_unix_ns,
            scene_sent_s: None,
        })
    }

    /// The log time of simulated time `t_s`, Unix-epoch ns.
    pub fn log_time_ns(&self, t_s: f64) -> u64 {
        self.start_unix_ns + (t_s.max(0.0) * 1e9).round() as u64
    }

    /// Writes a JSON `value` on a declared channel at simulated time `t_s`.
    pub fn write(
        &self,
        topic: &str,
        t_s: f64,
        value: &serde_json::Value,
    ) -> Result<(), RecordError> {
        self.rec.write_json(topic, self.log_time_ns(t_s), value)
    }

    /// A Foxglove `timestamp` of simulated time `t_s`.
    pub fn stamp(&self, t_s: f64) -> serde_json::Value {
        json_stamp(self.log_time_ns(t_s))
    }

    /// Records the env's state after a step at simulated time `t_s`, with the step's reward
    /// when known.
    pub fn record(&mut self, env: &Env, t_s: f64, reward: Option<f32>) -> Result<(), RecordError> {
        let t_ns = self.log_time_ns(t_s);
        if self
            .scene_sent_s
            .is_none_or(|s| t_s - s >= SCENE_PERIOD_S || t_s < s)
        {
            for e in &mut self.scene.entities {
                e.timestamp = Some(stamp(t_ns));
            }
            self.rec.write_scene("/robot", t_ns, &self.scene)?;
            self.scene_sent_s = Some(t_s);
        }
        let transforms = env
            .link_poses()
            .into_iter()
            .map(|(name, p)| FrameTransform {
                timestamp: Some(stamp(t_ns)),
                parent_frame_id: "world".into(),
                child_frame_id: name.into(),
                translation: Some(vector(p.translation.x, p.translation.y, p.translation.z)),
                rotation: Some(rotation(&p)),
            })
            .collect();
        self.rec
            .write_transforms("/tf", t_ns, &FrameTransforms { transforms })?;
        let stamp = json_stamp(t_ns);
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
            &json!({"timestamp": stamp, "terms": terms, "total": reward}),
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

    /// File writes lost so far (the recording goes on; [`Recorder::finish`] reports them).
    pub fn write_errors(&self) -> u64 {
        self.rec.write_errors()
    }

    /// Writes the summary and closes the file.
    pub fn finish(self) -> Result<(), RecordError> {
        self.rec.finish()
    }
}

/// The robot's body as Foxglove draws it: per body, its collision primitives in its own frame
/// (entity id and frame id are the body's name; frame-locked, so `/tf` moves them). A lifetime
/// of zero keeps them until replaced.
pub fn robot_scene(model: &RobotModel) -> SceneUpdate {
    let entities = model
        .bodies
        .iter()
        .enumerate()
        .map(|(i, body)| {
            // The base darker than the limbs, so its heading reads at a glance.
            let color = Some(if i == 0 {
                Color {
                    r: 0.25,
                    g: 0.3,
                    b: 0.4,
                    a: 1.0,
                }
            } else {
                Color {
                    r: 0.6,
                    g: 0.68,
                    b: 0.8,
                    a: 1.0,
                }
            });
            let mut e = SceneEntity {
                frame_id: body.name.clone(),
                id: body.name.clone(),
                frame_locked: true,
                ..Default::default()
            };
            for c in &body.collisions {
                let pose = Some(foxglove_pose(&c.pose));
                match c.geometry {
                    Geometry::Box { half_extents: h } => e.cubes.push(CubePrimitive {
                        pose,
                        size: Some(vector(2.0 * h.x, 2.0 * h.y, 2.0 * h.z)),
                        color,
                    }),
                    // URDF's and Foxglove's cylinders both lie along their frame's z.
                    Geometry::Cylinder { radius, length } => e.cylinders.push(CylinderPrimitive {
                        pose,
                        size: Some(vector(2.0 * radius, 2.0 * radius, length)),
                        bottom_scale: 1.0,
                        top_scale: 1.0,
                        color,
                    }),
                    Geometry::Sphere { radius } => e.spheres.push(SpherePrimitive {
                        pose,
                        size: Some(vector(2.0 * radius, 2.0 * radius, 2.0 * radius)),
                        color,
                    }),
                }
            }
            e
        })
        .collect();
    SceneUpdate {
        deletions: vec![],
        entities,
    }
}

fn vector(x: f32, y: f32, z: f32) -> Vector3 {
    Vector3 {
        x: x as f64,
        y: y as f64,
        z: z as f64,
    }
}

fn rotation(p: &Pose) -> Quaternion {
    Quaternion {
        x: p.rotation.x as f64,
        y: p.rotation.y as f64,
        z: p.rotation.z as f64,
        w: p.rotation.w as f64,
    }
}

fn foxglove_pose(p: &Pose) -> keyest_record::messages::Pose {
    keyest_record::messages::Pose {
        position: Some(vector(p.translation.x, p.translation.y, p.translation.z)),
        orientation: Some(rotation(p)),
    }
}
