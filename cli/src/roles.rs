//! `keyest learner`, `keyest worker`, `keyest agent`: each role of the cluster as its own
//! process (or container), connected to the others by Zenoh endpoints.

use crate::args::{self, NetArgs, PolicyLag, RunName, RunsDir, SimArgs, TrainArgs, TrustArgs};
use anyhow::Result;
use clap::{Args, ValueEnum};
use keyest_actor_worker::WorkerConfig;
use keyest_learner::service::{self, ServiceConfig};
use keyest_robot_agent::{AgentConfig, InterfaceKind, RecordFormat};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct Learner {
    /// Service config (TOML, every field of ServiceConfig optional).
    #[arg(long, env = "KEYEST_LEARNER_CONFIG")]
    config: Option<PathBuf>,
    #[command(flatten)]
    run: RunName,
    #[command(flatten)]
    runs_dir: RunsDir,
    #[command(flatten)]
    net: NetArgs,
    #[command(flatten)]
    train: TrainArgs,
    /// The workers' simulator: the control constants every weights version carries.
    #[command(flatten)]
    sim: SimArgs,
    #[command(flatten)]
    policy_lag: PolicyLag,
    /// Checkpoint every this many iterations [training config: checkpoint_every].
    #[arg(long)]
    checkpoint_every: Option<usize>,
    /// Ed25519 key that signs every weights version (`keyest keygen`) [config: signing_key].
    #[arg(long, env = "KEYEST_SIGNING_KEY")]
    signing_key: Option<PathBuf>,
    /// Threads of the learner's pool (0: one per core) [config: threads].
    #[arg(long)]
    threads: Option<usize>,
    /// The metrics live in Foxglove.
    #[command(flatten)]
    live: args::LiveArgs,
    /// Print the resolved service config as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

pub fn learner(a: Learner) -> Result<()> {
    let mut cfg: ServiceConfig = args::read_config(a.config.as_deref())?;
    cfg.train = a.train.resolve(None)?;
    if let Some(v) = a.run.run {
        cfg.run = v;
    }
    if let Some(v) = a.runs_dir.runs_dir {
        cfg.runs_dir = v;
    }
    // A learner told only where to connect (a router) listens nowhere unless told: its
    // built-in loopback listener would be a second, unsecured way in beside the router.
    if a.net.listen.is_empty()
        && !a.net.connect.is_empty()
        && cfg.net.listen == ServiceConfig::default().net.listen
    {
        cfg.net.listen.clear();
    }
    a.net.apply(&mut cfg.net);
    a.policy_lag.apply(&mut cfg);
    if let Some(v) = a.checkpoint_every {
        cfg.train.checkpoint_every = v;
    }
    if let Some(v) = a.threads {
        cfg.threads = v;
    }
    if let Some(v) = a.train.device {
        cfg.device = v.into();
    }
    if a.signing_key.is_some() {
        cfg.signing_key = a.signing_key;
    }
    if a.sim.terrain.is_some() {
        anyhow::bail!("keyest learner runs no simulator: --terrain is the workers' flag");
    }
    if a.sim.sim_config.is_some() {
        cfg.sim_config = a.sim.sim_config;
    }
    if let Some(v) = a.train.minutes {
        cfg.minutes = v;
    }
    if a.live.foxglove.is_some() {
        cfg.foxglove = a.live.foxglove;
    }
    if a.print_config {
        #[derive(serde::Serialize)]
        struct Resolved<'a> {
            service: &'a ServiceConfig,
            train: &'a keyest_learner::TrainConfig,
        }
        return args::print_config(&Resolved {
            service: &cfg,
            train: &cfg.train,
        });
    }
    cfg.resume |= a
        .train
        .resume(&cfg.runs_dir.join(&cfg.run).join("checkpoints"));
    let stop = keyest_net::stop_on_signals()?;
    let s = service::run(cfg, &stop)?;
    println!(
        "learner: done at iteration {} (weights v{}), run dir {}",
        s.iterations,
        s.policy_version,
        s.run_dir.display()
    );
    Ok(())
}

#[derive(Args, Debug)]
pub struct Worker {
    /// Worker config (TOML, every field of WorkerConfig optional).
    #[arg(long, env = "KEYEST_WORKER_CONFIG")]
    config: Option<PathBuf>,
    #[command(flatten)]
    run: RunName,
    /// This worker's id, unique in the run (`[A-Za-z0-9_-]`) [config: worker_id].
    #[arg(long, env = "KEYEST_WORKER_ID")]
    id: Option<String>,
    /// Take the id from the host name (a scaled container's), and the seed from the id unless
    /// --seed is given.
    #[arg(long, conflicts_with = "id")]
    id_from_hostname: bool,
    #[command(flatten)]
    net: NetArgs,
    /// Parallel environments [config: num_envs].
    #[arg(long, env = "KEYEST_NUM_ENVS")]
    num_envs: Option<usize>,
    /// Policy steps per env per chunk (the learner's steps per iteration) [config:
    /// steps_per_chunk].
    #[arg(long)]
    steps_per_chunk: Option<usize>,
    /// Seed of the envs and the action noise [config: seed].
    #[arg(long, env = "KEYEST_SEED")]
    seed: Option<u64>,
    #[command(flatten)]
    sim: SimArgs,
    #[command(flatten)]
    trust: TrustArgs,
    /// Threads of the worker's pool (0: one per core) [config: threads].
    #[arg(long)]
    threads: Option<usize>,
    /// Print the resolved worker config as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

pub fn worker(a: Worker) -> Result<()> {
    let mut cfg: WorkerConfig = args::read_config(a.config.as_deref())?;
    if let Some(v) = a.run.run {
        cfg.run = v;
    }
    if let Some(v) = a.id {
        cfg.worker_id = v;
    }
    if a.id_from_hostname {
        cfg.worker_id = hostname_id()?;
        if a.seed.is_none() {
            cfg.seed = cfg
                .worker_id
                .bytes()
                .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                    (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
                })
                >> 1; // FNV-1a, kept below 2^63 so that TOML can hold it
        }
    }
    a.net.apply(&mut cfg.net);
    if let Some(v) = a.num_envs {
        cfg.num_envs = v;
    }
    if let Some(v) = a.steps_per_chunk {
        cfg.steps_per_chunk = v;
    }
    if let Some(v) = a.seed {
        cfg.seed = v;
    }
    if a.sim.sim_config.is_some() {
        cfg.sim_config = a.sim.sim_config;
    }
    if a.sim.terrain.is_some() {
        cfg.terrain = a.sim.terrain;
    }
    if let Some(v) = a.threads {
        cfg.threads = v;
    }
    a.trust
        .apply(&mut cfg.trusted_keys, &mut cfg.allow_unsigned_weights);
    if a.print_config {
        return args::print_config(&cfg);
    }
    let stop = keyest_net::stop_on_signals()?;
    keyest_actor_worker::run(cfg, &stop)?;
    Ok(())
}

/// `--interface`.
#[derive(Copy, Clone, Debug, ValueEnum)]
enum Interface {
    /// The simulated robot.
    Sim,
    /// A real robot's driver over Zenoh (`keyest/<run>/robot/<id>/state` in, `command` out).
    ZenohBridge,
    /// A ROS 2 robot over rmw_zenoh: JointState, Imu and cmd_vel in, Float64MultiArray out
    /// (docs/robot.md; topics and joints in the config's `[ros2]`).
    Ros2,
}

/// `--record-format`.
#[derive(Copy, Clone, Debug, ValueEnum)]
enum RecordFormatArg {
    /// keyest's `/telemetry` as JSON.
    Foxglove,
    /// sensor_msgs/JointState, geometry_msgs/TwistStamped and Twist as CDR.
    Ros2,
}

#[derive(Args, Debug)]
pub struct Agent {
    /// Agent config (TOML, every field of AgentConfig optional).
    #[arg(long, env = "KEYEST_AGENT_CONFIG")]
    config: Option<PathBuf>,
    #[command(flatten)]
    run: RunName,
    /// This robot's id, unique in the run [config: robot_id].
    #[arg(long, env = "KEYEST_ROBOT_ID")]
    id: Option<String>,
    #[command(flatten)]
    net: NetArgs,
    /// The robot driven [config: interface; default: sim].
    #[arg(long, value_enum)]
    interface: Option<Interface>,
    /// The simulated robot's simulator and the control constants; they must match the
    /// training run's [config: sim_config, terrain].
    #[command(flatten)]
    sim: SimArgs,
    /// Stop after this many seconds (0: run until stopped) [config: seconds].
    #[arg(long)]
    seconds: Option<f64>,
    /// The ROS 2 robot's ROS_DOMAIN_ID [config: ros2.domain_id; default: 0].
    #[arg(long, env = "ROS_DOMAIN_ID")]
    ros_domain_id: Option<u32>,
    /// A robot state older than this is stale and the agent damps, ms (bridge and ROS 2)
    /// [config: stale_after_ms; default: 30].
    #[arg(long)]
    stale_after_ms: Option<f64>,
    /// Record 100 Hz telemetry to this MCAP file [config: record].
    #[arg(long)]
    record: Option<PathBuf>,
    /// What the recording holds: keyest's JSON telemetry (Foxglove's layout) or ROS 2
    /// messages as rosbag2 writes MCAP [config: record_format; default: foxglove].
    #[arg(long, value_enum)]
    record_format: Option<RecordFormatArg>,
    /// Start from this weights file (`--weights`) or model directory's newest checkpoint
    /// (`--model`, with its sim.toml) instead of waiting for the learner [config:
    /// weights_file; the simulator config, when none is given, is the one nearest the weights].
    #[command(flatten)]
    policy: args::PolicyArgs,
    #[command(flatten)]
    trust: TrustArgs,
    /// The telemetry live in Foxglove.
    #[command(flatten)]
    live: args::LiveArgs,
    /// Print the resolved agent config as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

pub fn agent(a: Agent) -> Result<()> {
    let mut cfg: AgentConfig = args::read_config(a.config.as_deref())?;
    if let Some(v) = a.run.run {
        cfg.run = v;
    }
    if let Some(v) = a.id {
        cfg.robot_id = v;
    }
    a.net.apply(&mut cfg.net);
    match a.interface {
        Some(Interface::Sim) => cfg.interface = InterfaceKind::Sim,
        Some(Interface::ZenohBridge) => cfg.interface = InterfaceKind::ZenohBridge,
        Some(Interface::Ros2) => cfg.interface = InterfaceKind::Ros2,
        None => {}
    }
    if a.sim.sim_config.is_some() {
        cfg.sim_config = a.sim.sim_config;
    }
    if a.sim.terrain.is_some() {
        cfg.terrain = a.sim.terrain;
    }
    if let Some(v) = a.seconds {
        cfg.seconds = v;
    }
    if let Some(v) = a.ros_domain_id {
        cfg.ros2.domain_id = v;
    }
    if let Some(v) = a.stale_after_ms {
        cfg.stale_after_ms = v;
    }
    if a.record.is_some() {
        cfg.record = a.record;
    }
    match a.record_format {
        Some(RecordFormatArg::Foxglove) => cfg.record_format = RecordFormat::Foxglove,
        Some(RecordFormatArg::Ros2) => cfg.record_format = RecordFormat::Ros2,
        None => {}
    }
    if a.policy.weights.is_some() || a.policy.model.is_some() {
        cfg.weights_file = Some(a.policy.weights_path()?);
        if cfg.sim_config.is_none() {
            cfg.sim_config = a.policy.sim_config_path(None)?;
        }
    }
    if let (None, Some(w)) = (&cfg.sim_config, &cfg.weights_file) {
        cfg.sim_config = args::sim_config_near(w);
    }
    if a.live.foxglove.is_some() {
        cfg.foxglove = a.live.foxglove;
    }
    a.trust
        .apply(&mut cfg.trusted_keys, &mut cfg.allow_unsigned_weights);
    if a.print_config {
        return args::print_config(&cfg);
    }
    let stop = keyest_net::stop_on_signals()?;
    let report = keyest_robot_agent::run(cfg, &stop)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// This host's name as a worker id (`[A-Za-z0-9_-]`, other characters become `-`).
pub fn hostname_id() -> Result<String> {
    let raw = std::env::var("HOSTNAME")
        .ok()
        .or_else(|| std::fs::read_to_string("/etc/hostname").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .ok_or_else(|| anyhow::anyhow!("--id-from-hostname: no HOSTNAME and no /etc/hostname"))?;
    let id: String = raw
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '-'
            }
        })
        .take(keyest_proto::wire::MAX_ID_LEN)
        .collect();
    Ok(id)
}
