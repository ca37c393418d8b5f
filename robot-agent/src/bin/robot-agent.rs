//! `robot-agent`: the 100 Hz policy loop on a simulated robot (default) or a real robot's
//! driver over Zenoh; follows the learner's weights and prints its timing report at the end.

use anyhow::Result;
use clap::Parser;
use keyest_robot_agent::{AgentConfig, InterfaceKind};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "keyest robot agent: runs the policy at 100 Hz with weight hot-swap")]
struct Args {
    /// Agent config (TOML, every field of AgentConfig); flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    run: Option<String>,
    #[arg(long)]
    id: Option<String>,
    #[arg(long)]
    connect: Vec<String>,
    /// sim or zenoh-bridge.
    #[arg(long)]
    interface: Option<String>,
    /// Stop after this many seconds (0: forever).
    #[arg(long)]
    seconds: Option<f64>,
    /// Record telemetry to an MCAP file.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Start from a weights file instead of waiting for the learner.
    #[arg(long)]
    weights: Option<PathBuf>,
}

fn main() -> Result<()> {
    keyest_net::init_logging();
    let a = Args::parse();
    let mut cfg = match &a.config {
        Some(p) => keyest_sim::config::read_toml::<AgentConfig>(p)?,
        None => AgentConfig::default(),
    };
    if let Some(v) = a.run.or_else(|| std::env::var("KEYEST_RUN").ok()) {
        cfg.run = v;
    }
    if let Some(v) = a.id {
        cfg.robot_id = v;
    }
    if !a.connect.is_empty() {
        cfg.net.connect = a.connect;
    }
    cfg.net = cfg.net.with_env();
    match a.interface.as_deref() {
        Some("sim") => cfg.interface = InterfaceKind::Sim,
        Some("zenoh-bridge") => cfg.interface = InterfaceKind::ZenohBridge,
        Some(other) => anyhow::bail!("unknown interface {other:?}: sim or zenoh-bridge"),
        None => {}
    }
    if let Some(v) = a.seconds {
        cfg.seconds = v;
    }
    if a.record.is_some() {
        cfg.record = a.record;
    }
    if a.weights.is_some() {
        cfg.weights_file = a.weights;
    }
    let stop = keyest_net::stop_on_signals()?;
    let report = keyest_robot_agent::run(cfg, &stop)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
