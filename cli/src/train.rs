//! `keyest train`: one variant against the simulator in one process (no Zenoh), everything
//! of the run under `<runs-dir>/<run>/`: `train.toml` and `sim.toml` (the full configuration),
//! `metrics.jsonl` (one line per iteration), `checkpoints/` and `policy.safetensors`.

use crate::args::{RunName, RunsDir, SimArgs, TrainArgs};
use anyhow::Result;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use keyest_learner::metrics::IterationMetrics;
use keyest_learner::train::{self, TrainJob};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct Train {
    #[command(flatten)]
    run: RunName,
    #[command(flatten)]
    runs_dir: RunsDir,
    #[command(flatten)]
    train: TrainArgs,
    #[command(flatten)]
    sim: SimArgs,
}

pub fn train(a: Train) -> Result<()> {
    let run = a.run.run.clone().unwrap_or_else(|| "train".into());
    let runs_dir = a
        .runs_dir
        .runs_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs"));
    let run_dir = runs_dir.join(run);
    let cfg = a.train.resolve(None)?;
    let sim = a.sim.load()?;
    let job = TrainJob {
        cfg: cfg.clone(),
        sim,
        resume: a.train.resume(&run_dir.join("checkpoints")),
        run_dir,
        minutes: a.train.minutes,
        device: a.train.device.unwrap_or_default().into(),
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
