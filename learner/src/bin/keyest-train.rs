//! `keyest-train`: trains one variant against the simulator in one process and writes
//! everything of the run under `runs/<name>/`: `train.toml` and `sim.toml` (the full
//! configuration), `metrics.jsonl` (one line per iteration), `checkpoints/` and
//! `policy.safetensors` (the latest weights).

use anyhow::{bail, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use keyest_learner::checkpoint::Resume;
use keyest_learner::metrics::IterationMetrics;
use keyest_learner::train::{self, TrainJob};
use keyest_learner::{Preset, TrainConfig};
use keyest_policy::Variant;
use keyest_sim::config::{SimConfig, TerrainKind};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "Train a key-estimation policy with PPO on the Wukong-IV simulator")]
struct Args {
    /// EstNet, Key1, Key2, FullEst, IrrEst or Implicit.
    #[arg(long, default_value = "Key2")]
    variant: Variant,
    /// Network and PPO sizes: cpu (learns on 2 cores) or paper.
    #[arg(long, value_parser = parse_preset, default_value = "cpu")]
    preset: Preset,
    /// Training config (TOML, every field of TrainConfig); overrides the preset.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Simulator config (TOML); defaults to keyest-sim's.
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// Ground: flat or curriculum (overrides the sim config).
    #[arg(long)]
    terrain: Option<String>,
    /// Run name; everything goes to <runs-dir>/<name>/.
    #[arg(long, default_value = "run")]
    name: String,
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Iterations to train (overrides the config).
    #[arg(long)]
    iterations: Option<usize>,
    /// Parallel environments (overrides the config).
    #[arg(long)]
    num_envs: Option<usize>,
    #[arg(long)]
    seed: Option<u64>,
    /// Continue from the run's latest checkpoint: `--resume` (an error without one) or
    /// `--resume auto` (start fresh when there is none).
    #[arg(long, num_args = 0..=1, default_missing_value = "yes", value_enum, default_value = "no")]
    resume: Resume,
    /// Stop after this many minutes of wall time (checkpointing first).
    #[arg(long)]
    minutes: Option<f64>,
    /// Run the learner on CUDA (needs the `cuda` feature).
    #[arg(long)]
    cuda: bool,
}

fn parse_preset(s: &str) -> Result<Preset, String> {
    match s {
        "cpu" => Ok(Preset::Cpu),
        "paper" => Ok(Preset::Paper),
        _ => Err(format!("unknown preset {s:?}: cpu or paper")),
    }
}

fn main() -> Result<()> {
    keyest_net::init_logging();
    let args = Args::parse();
    let run_dir = args.runs_dir.join(&args.name);
    let mut cfg = match &args.config {
        Some(p) => TrainConfig::from_file(p)?,
        None => TrainConfig::preset(args.preset, args.variant),
    };
    if args.config.is_none() {
        cfg.variant = args.variant;
    }
    if let Some(n) = args.iterations {
        cfg.iterations = n;
    }
    if let Some(n) = args.num_envs {
        cfg.ppo.num_envs = n;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    cfg.validate()?;
    let mut sim = match &args.sim_config {
        Some(p) => SimConfig::from_file(p)?,
        None => SimConfig::default(),
    };
    match args.terrain.as_deref() {
        Some("flat") => sim.terrain.kind = TerrainKind::Flat,
        Some("curriculum") => sim.terrain.kind = TerrainKind::Curriculum,
        Some(other) => bail!("unknown terrain {other:?}: flat or curriculum"),
        None => {}
    }
    let resume = args.resume.resolve(&run_dir.join("checkpoints"));
    let job = TrainJob {
        cfg: cfg.clone(),
        sim,
        run_dir,
        resume,
        minutes: args.minutes,
        cuda: args.cuda,
        stop: Some(keyest_net::stop_on_signals()?),
    };
    let bar = ProgressBar::new(cfg.iterations as u64);
    bar.set_style(ProgressStyle::with_template(
        "{bar:30} {pos}/{len} iterations, {elapsed} elapsed, eta {eta}",
    )?);
    let say = |bar: &ProgressBar, line: String| {
        if bar.is_hidden() {
            println!("{line}");
        } else {
            bar.println(line);
        }
    };
    let out = train::run(
        &job,
        |line, iteration| {
            say(&bar, line.to_string());
            say(&bar, IterationMetrics::header());
            bar.set_position(iteration as u64);
        },
        |m| {
            say(&bar, m.row());
            bar.set_position(m.iteration as u64);
        },
    )?;
    bar.finish();
    if !out.finished {
        println!("stopped before the last iteration (wall-time budget or a signal), checkpointed");
    }
    println!(
        "done: iteration {}, weights {}",
        out.iteration,
        out.weights.display()
    );
    Ok(())
}
