//! `keyest-train`: trains one variant against the simulator in one process and writes
//! everything of the run under `runs/<name>/`: `train.toml` and `sim.toml` (the full
//! configuration), `metrics.jsonl` (one line per iteration), `checkpoints/` and
//! `policy.safetensors` (the latest weights).

use anyhow::{bail, Context, Result};
use clap::Parser;
use indicatif::{ProgressBar, ProgressStyle};
use keyest_learner::metrics::IterationMetrics;
use keyest_learner::{Preset, Runner, TrainConfig};
use keyest_policy::Variant;
use keyest_sim::config::{SimConfig, TerrainKind};
use keyest_sim::{EnvShared, VecEnv};
use std::io::Write;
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
    /// Continue from the run's latest checkpoint.
    #[arg(long)]
    resume: bool,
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
    sim.validate()?;
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    std::fs::write(run_dir.join("train.toml"), cfg.to_toml())?;
    std::fs::write(run_dir.join("sim.toml"), sim.to_toml())?;
    let policy_dt = sim.policy_dt_s() as f64;
    let shared = EnvShared::wukong4(sim)?;
    let env = VecEnv::new(shared, cfg.ppo.num_envs, cfg.seed)?;
    let device = keyest_learner::ppo::device(args.cuda)?;
    let mut runner = if args.resume {
        Runner::resume(
            cfg.clone(),
            env,
            &device,
            policy_dt,
            &run_dir.join("checkpoints"),
        )
        .context("resuming (use a run name that has checkpoints, or drop --resume)")?
    } else {
        Runner::new(cfg.clone(), env, &device, policy_dt)?
    };
    println!(
        "{} {} parameters, {} envs × {} steps = {} samples per iteration; run dir {}",
        cfg.variant,
        runner.ppo.model.num_parameters(),
        cfg.ppo.num_envs,
        cfg.ppo.steps_per_env,
        cfg.batch_size(),
        run_dir.display()
    );
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run_dir.join("metrics.jsonl"))?;
    let bar = ProgressBar::new(cfg.iterations as u64);
    bar.set_style(ProgressStyle::with_template(
        "{bar:30} {pos}/{len} iterations, {elapsed} elapsed, eta {eta}",
    )?);
    bar.set_position(runner.iteration as u64);
    let say = |bar: &ProgressBar, line: String| {
        if bar.is_hidden() {
            println!("{line}");
        } else {
            bar.println(line);
        }
    };
    say(&bar, IterationMetrics::header());
    let started = std::time::Instant::now();
    while runner.iteration < cfg.iterations {
        let m = runner.iterate(Some(&run_dir))?;
        say(&bar, m.row());
        writeln!(log, "{}", serde_json::to_string(m)?)?;
        bar.set_position(runner.iteration as u64);
        runner.weights().save(&run_dir.join("policy.safetensors"))?;
        if args
            .minutes
            .is_some_and(|mins| started.elapsed().as_secs_f64() > mins * 60.0)
        {
            say(&bar, "wall-time budget reached".to_string());
            break;
        }
    }
    runner.save_checkpoint(&run_dir.join("checkpoints"))?;
    bar.finish();
    println!(
        "done: iteration {}, weights {}",
        runner.iteration,
        run_dir.join("policy.safetensors").display()
    );
    Ok(())
}
