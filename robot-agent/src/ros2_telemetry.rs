//! The agent's telemetry as ROS 2 messages, for ROS tools: the commanded and the measured
//! joints as `sensor_msgs/JointState` (the robot's joint names, the policy's order), the
//! policy's base velocity estimate as `geometry_msgs/TwistStamped` (frame `base_link`), and,
//! in a recording, the velocity command as `geometry_msgs/Twist`. The telemetry thread encodes
//! them; on a ROS 2 robot it also publishes them as the agent's node, and `--record-format
//! ros2` writes them to MCAP as rosbag2 does (CDR, `ros2msg` schemas).

use crate::config::Ros2Config;
use crate::ros2_robot::{node, Ros2Publisher};
use crate::telemetry::Sample;
use anyhow::Result;
use keyest_net::zenoh;
use keyest_record::ChannelSpec;
use keyest_ros2::graph::Qos;
use keyest_ros2::msgs::{Header, JointState, Time, Twist, TwistStamped, Vector3};
use keyest_ros2::{Message, TypeName};

/// The message kinds, in the order [`Ros2Telemetry::encode`] yields them.
const KINDS: [(Kind, TypeName); 4] = [
    (Kind::JointTargets, JointState::TYPE),
    (Kind::JointMeasured, JointState::TYPE),
    (Kind::BaseLinVelEstimate, TwistStamped::TYPE),
    (Kind::CmdVel, Twist::TYPE),
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    JointTargets,
    JointMeasured,
    BaseLinVelEstimate,
    CmdVel,
}

/// Topics, joint names and schemas; encodes a tick's sample.
pub struct Ros2Telemetry {
    names: Vec<String>,
    /// Fully qualified topic of each kind.
    topics: [String; 4],
    /// ROS type name and `ros2msg` schema of each kind.
    type_names: [String; 4],
    schemas: [String; 4],
}

impl Ros2Telemetry {
    pub fn new(cfg: &Ros2Config) -> Result<Self> {
        let fq = |t: &str| keyest_ros2::graph::fully_qualified(&cfg.namespace, t);
        let schema = |t: TypeName| {
            t.ros2msg_schema()
                .ok_or_else(|| anyhow::anyhow!("no definition of {}", t.ros_name()))
        };
        Ok(Self {
            names: cfg.joint_names.clone(),
            topics: [
                fq(&cfg.joint_targets_topic),
                fq(&cfg.joint_measured_topic),
                fq(&cfg.base_lin_vel_estimate_topic),
                fq(&cfg.cmd_vel_topic),
            ],
            type_names: KINDS.map(|(_, t)| t.ros_name()),
            schemas: [
                schema(KINDS[0].1)?,
                schema(KINDS[1].1)?,
                schema(KINDS[2].1)?,
                schema(KINDS[3].1)?,
            ],
        })
    }

    /// The recording's channels, one per message kind.
    pub fn specs(&self) -> Vec<ChannelSpec<'_>> {
        (0..KINDS.len())
            .map(|k| ChannelSpec::Ros2 {
                topic: &self.topics[k],
                type_name: &self.type_names[k],
                schema: &self.schemas[k],
            })
            .collect()
    }

    /// The tick's messages as (kind index, topic, CDR bytes): no measured joints without a
    /// state, no estimate without one.
    pub fn encode(&self, s: &Sample) -> Vec<(usize, &str, Vec<u8>)> {
        let header = |frame: &str| Header {
            stamp: Time::from_secs_f64(s.unix_ns as f64 / 1e9),
            frame_id: frame.to_string(),
        };
        let f64s = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<f64>>();
        let mut out = Vec::with_capacity(4);
        for (k, (kind, _)) in KINDS.iter().enumerate() {
            let bytes = match kind {
                Kind::JointTargets => Some(
                    JointState {
                        header: header(""),
                        name: self.names.clone(),
                        position: f64s(&s.joint_target_rad),
                        velocity: vec![],
                        effort: vec![],
                    }
                    .to_cdr(),
                ),
                Kind::JointMeasured => s.joint_pos_rad.zip(s.joint_vel_rad_s).map(|(q, qd)| {
                    JointState {
                        header: header(""),
                        name: self.names.clone(),
                        position: f64s(&q),
                        velocity: f64s(&qd),
                        effort: vec![],
                    }
                    .to_cdr()
                }),
                Kind::BaseLinVelEstimate => s.base_lin_vel_estimate_m_s.map(|v| {
                    TwistStamped {
                        header: header("base_link"),
                        twist: Twist {
                            linear: vector(v),
                            angular: vector([0.0; 3]),
                        },
                    }
                    .to_cdr()
                }),
                Kind::CmdVel => Some(
                    Twist {
                        linear: vector([s.cmd_vel[0], s.cmd_vel[1], 0.0]),
                        angular: vector([0.0, 0.0, s.cmd_vel[2]]),
                    }
                    .to_cdr(),
                ),
            };
            if let Some(b) = bytes {
                out.push((k, self.topics[k].as_str(), b));
            }
        }
        out
    }

    /// Publishers of the telemetry topics (not the velocity command, which is the operator's)
    /// as endpoints of the agent's node.
    pub fn declare_publishers(
        &self,
        session: &zenoh::Session,
        cfg: &Ros2Config,
    ) -> Result<Vec<Option<Ros2Publisher>>> {
        let node = node(session, cfg);
        KINDS
            .iter()
            .zip(&self.topics)
            .enumerate()
            .map(|(k, ((kind, t), topic))| {
                if *kind == Kind::CmdVel {
                    return Ok(None);
                }
                // Entity ids after the robot interface's four.
                Ros2Publisher::declare(session, &node, 5 + k as u64, topic, *t, Qos::DEFAULT)
                    .map(Some)
            })
            .collect()
    }
}

fn vector(v: [f32; 3]) -> Vector3 {
    Vector3 {
        x: f64::from(v[0]),
        y: f64::from(v[1]),
        z: f64::from(v[2]),
    }
}
