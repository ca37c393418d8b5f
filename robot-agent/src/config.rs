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
    /// Ground of the simulated robot, overriding the simulator config's (as the workers'
    /// `terrain`: a robot should walk where its policy trains).
    pub terrain: Option<TerrainKind>,
    pub seed: u64,
    /// Record 100 Hz telemetry to this MCAP file.
    pub record: Option<PathBuf>,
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
            variant: None,
            sim_config: None,
            terrain: None,
            seed: 7,
            record: None,
            foxglove: None,
            weights_file: None,
            trusted_keys: Vec::new(),
            allow_unsigned_weights: false,
            realtime: true,
        }
    }
}
