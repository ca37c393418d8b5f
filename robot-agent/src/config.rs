//! The agent's configuration: which robot, which run, which network, and what to record. Its
//! own module so the loop (`agent.rs`) and the telemetry thread (`telemetry.rs`) both read it
//! without reading each other.

use keyest_net::NetConfig;
use keyest_policy::Variant;
use keyest_sim::config::TerrainKind;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Which robot the agent drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InterfaceKind {
    /// The simulator (default).
    Sim,
    /// A real robot's driver over Zenoh.
    ZenohBridge,
    /// A ROS 2 robot over rmw_zenoh: standard messages (`[ros2]`).
    Ros2,
}

/// What a telemetry recording (`record`) holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum RecordFormat {
    /// keyest's own `/telemetry` (JSON with its JSON schema), as the Foxglove layout reads it.
    #[default]
    Foxglove,
    /// ROS 2 messages as rosbag2 writes MCAP (CDR, `ros2msg` schemas): the commanded and
    /// measured joints (`sensor_msgs/JointState`), the base velocity estimate
    /// (`geometry_msgs/TwistStamped`), the velocity command (`geometry_msgs/Twist`), on the
    /// `[ros2]` telemetry topics.
    Ros2,
}

/// The ROS 2 side (`--interface ros2`): the agent is a ROS 2 node on rmw_zenoh. Defaults
/// follow ros2_control: `joint_state_broadcaster`'s `/joint_states`, a forward position
/// controller's `/<controller>/commands`, `/cmd_vel`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// ROS_DOMAIN_ID of the robot's ROS 2 system.
    pub domain_id: u32,
    /// The node's namespace (`/robot`; empty: none); relative topics resolve in it.
    pub namespace: String,
    pub node_name: String,
    /// `sensor_msgs/msg/JointState` in.
    pub joint_states_topic: String,
    /// `sensor_msgs/msg/Imu` in: orientation world←base, angular velocity in the base frame
    /// (an IMU mounted on the base, as Wukong-IV's).
    pub imu_topic: String,
    /// `geometry_msgs/msg/Twist` in: the velocity command (x, y, yaw rate).
    pub cmd_vel_topic: String,
    /// `std_msgs/msg/Float64MultiArray` out: joint position targets, rad, at the policy's rate.
    pub command_topic: String,
    /// The robot's names of the policy's 12 joints, in the policy's action order (default:
    /// the model's joint names); a JointState is matched by these names, not by order.
    pub joint_names: Vec<String>,
    /// The command controller's joint order, names from `joint_names` (default: the policy's
    /// action order).
    pub command_joints: Vec<String>,
    /// Telemetry out, `sensor_msgs/msg/JointState`: the targets the agent commanded
    /// (positions, rad), each tick.
    pub joint_targets_topic: String,
    /// Telemetry out, `sensor_msgs/msg/JointState`: the joints as the agent read them.
    pub joint_measured_topic: String,
    /// Telemetry out, `geometry_msgs/msg/TwistStamped`: the policy's estimate of the base's
    /// linear velocity, m/s in the base frame (variants that estimate it).
    pub base_lin_vel_estimate_topic: String,
}

impl Default for Ros2Config {
    fn default() -> Self {
        let names: Vec<String> = keyest_proto::JOINT_NAMES
            .iter()
            .map(|n| n.to_string())
            .collect();
        Self {
            domain_id: 0,
            namespace: String::new(),
            node_name: "keyest_agent".into(),
            joint_states_topic: "/joint_states".into(),
            imu_topic: "/imu/data".into(),
            cmd_vel_topic: "/cmd_vel".into(),
            command_topic: "/forward_position_controller/commands".into(),
            joint_names: names.clone(),
            command_joints: names,
            joint_targets_topic: "/keyest_agent/joint_targets".into(),
            joint_measured_topic: "/keyest_agent/joint_measured".into(),
            base_lin_vel_estimate_topic: "/keyest_agent/base_lin_vel_estimate".into(),
        }
    }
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
    /// A bridge or ROS 2 state older than this is stale (damping), ms.
    pub stale_after_ms: f64,
    /// The ROS 2 robot's topics, domain and joints (`interface = "ros2"`).
    pub ros2: Ros2Config,
    /// Only accept weights of this variant (any when absent).
    pub variant: Option<Variant>,
    /// Simulator config of the simulated robot and of the control constants (default pose,
    /// action scale, clip, gait): it must match the training run's.
    pub sim_config: Option<PathBuf>,
    /// Ground of the simulated robot, overriding the simulator config's (as the workers'
    /// `terrain`: a robot should walk where its policy trains).
    pub terrain: Option<TerrainKind>,
    pub seed: u64,
    /// Record 100 Hz telemetry to this MCAP file.
    pub record: Option<PathBuf>,
    /// The recording's messages: keyest's JSON (Foxglove) or ROS 2's.
    pub record_format: RecordFormat,
    /// Serve the telemetry live to Foxglove (WebSocket) at this address.
    pub foxglove: Option<keyest_record::LiveAddr>,
    /// Start without weights from a file (else the learner's broadcast).
    pub weights_file: Option<PathBuf>,
    /// Public keys (`*.pub` of `keyest keygen`) whose weights this agent runs; without one
    /// the agent refuses to start unless `allow_unsigned_weights` is set. A `weights_file`
    /// given locally is the operator's and needs no signature.
    pub trusted_keys: Vec<PathBuf>,
    /// Run weights nobody signed (no `trusted_keys`): any peer that can put on the weights key
    /// then drives this robot. Off by default; logged at start and reported in the status.
    pub allow_unsigned_weights: bool,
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
                mode: keyest_net::Mode::Peer,
            },
            interface: InterfaceKind::Sim,
            rate_hz: 100.0,
            seconds: 0.0,
            stale_after_ms: 30.0,
            ros2: Ros2Config::default(),
            variant: None,
            sim_config: None,
            terrain: None,
            seed: 7,
            record: None,
            record_format: RecordFormat::Foxglove,
            foxglove: None,
            weights_file: None,
            trusted_keys: Vec::new(),
            allow_unsigned_weights: false,
            realtime: true,
        }
    }
}
