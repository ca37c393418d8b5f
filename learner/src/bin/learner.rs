//! `learner`: the PPO learner as a Zenoh service (trajectory chunks in, weights and metrics
//! out). `keyest up` runs it together with local workers and a robot agent.

use anyhow::Result;
use clap::Parser;
use keyest_learner::checkpoint::Resume;
use keyest_learner::service::{self, ServiceConfig};
use keyest_learner::{Preset, TrainConfig};
use keyest_policy::Variant;
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "keyest learner service: trains on workers' chunks, broadcasts weights")]
struct Args {
    /// Service config (TOML, every field of ServiceConfig); flags and KEYEST_* override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Training config (TOML, as keyest-train's); else --preset and --variant.
    #[arg(long)]
    train_config: Option<PathBuf>,
    #[arg(long, default_value = "Key2")]
    variant: Variant,
    /// cpu or paper.
    #[arg(long, default_value = "cpu")]
    preset: String,
    #[arg(long)]
    run: Option<String>,
    /// Zenoh endpoint(s) to listen on (default tcp/127.0.0.1:7447).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoint(s) to connect to (a router).
    #[arg(long)]
    connect: Vec<String>,
    #[arg(long)]
    iterations: Option<usize>,
    /// Samples per iteration = num_envs × steps_per_env of the training config.
    #[arg(long)]
    num_envs: Option<usize>,
    #[arg(long)]
    max_policy_lag: Option<u64>,
    #[arg(long)]
    checkpoint_every: Option<usize>,
    #[arg(long)]
    runs_dir: Option<PathBuf>,
    /// Continue from the run's latest checkpoint: `--resume` (an error without one) or
    /// `--resume auto` (start fresh when there is none).
    #[arg(long, num_args = 0..=1, default_missing_value = "yes", value_enum, default_value = "no")]
    resume: Resume,
    #[arg(long)]
    minutes: Option<f64>,
}

fn main() -> Result<()> {
    keyest_net::init_logging();
    let a = Args::parse();
    let mut cfg = match &a.config {
        Some(p) => keyest_sim::config::read_toml::<ServiceConfig>(p)?,
        None => ServiceConfig::default(),
    };
    cfg.train = match &a.train_config {
        Some(p) => TrainConfig::from_file(p)?,
        None => {
            let preset = match a.preset.as_str() {
                "cpu" => Preset::Cpu,
                "paper" => Preset::Paper,
                other => anyhow::bail!("unknown preset {other:?}: cpu or paper"),
            };
            TrainConfig::preset(preset, a.variant)
        }
    };
    if let Some(v) = a.run.or_else(|| std::env::var("KEYEST_RUN").ok()) {
        cfg.run = v;
    }
    if !a.listen.is_empty() {
        cfg.net.listen = a.listen;
    }
    if !a.connect.is_empty() {
        cfg.net.connect = a.connect;
    }
    cfg.net = cfg.net.with_env();
    if let Some(v) = a.iterations {
        cfg.train.iterations = v;
    }
    if let Some(v) = a.num_envs {
        cfg.train.ppo.num_envs = v;
    }
    if let Some(v) = a.max_policy_lag {
        cfg.max_policy_lag = v;
    }
    if let Some(v) = a.checkpoint_every {
        cfg.train.checkpoint_every = v;
    }
    if let Some(v) = a.runs_dir {
        cfg.runs_dir = v;
    }
    if let Some(v) = a.minutes {
        cfg.minutes = v;
    }
    cfg.resume |= a
        .resume
        .resolve(&cfg.runs_dir.join(&cfg.run).join("checkpoints"));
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
