//! `actor-worker`: simulates with the newest weights and publishes trajectory chunks.

use anyhow::Result;
use clap::Parser;
use keyest_actor_worker::WorkerConfig;
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "keyest actor worker: rollouts of the current policy, published over Zenoh")]
struct Args {
    /// Worker config (TOML, every field of WorkerConfig); flags and KEYEST_* variables override it.
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    run: Option<String>,
    #[arg(long)]
    id: Option<String>,
    /// Zenoh endpoint(s) of the learner or a router, e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    connect: Vec<String>,
    #[arg(long)]
    num_envs: Option<usize>,
    #[arg(long)]
    steps_per_chunk: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// flat or curriculum.
    #[arg(long)]
    terrain: Option<String>,
}

fn main() -> Result<()> {
    keyest_net::init_logging();
    let a = Args::parse();
    let mut cfg = match &a.config {
        Some(p) => WorkerConfig::from_file(p)?,
        None => WorkerConfig::default(),
    };
    if let Some(v) = a.run {
        cfg.run = v;
    }
    if let Some(v) = a.id {
        cfg.worker_id = v;
    }
    if !a.connect.is_empty() {
        cfg.net.connect = a.connect;
    }
    if let Some(v) = a.num_envs {
        cfg.num_envs = v;
    }
    if let Some(v) = a.steps_per_chunk {
        cfg.steps_per_chunk = v;
    }
    if let Some(v) = a.seed {
        cfg.seed = v;
    }
    if a.sim_config.is_some() {
        cfg.sim_config = a.sim_config;
    }
    if a.terrain.is_some() {
        cfg.terrain = a.terrain;
    }
    let cfg = cfg.with_env().map_err(anyhow::Error::msg)?;
    let stop = keyest_net::stop_on_signals()?;
    keyest_actor_worker::run(cfg, &stop)?;
    Ok(())
}
