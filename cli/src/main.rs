//! `keyest`: the cluster on one machine, and a window into a running one.
//!
//! `keyest up` runs the learner service, N actor workers and a simulated robot agent in one
//! process, each role with its own Zenoh session talking over loopback exactly as separate
//! processes or containers do.
//! `keyest metrics` queries a running learner's `keyest/<run>/metrics/**` and prints tables.
//! `keyest eval`, `keyest saliency` and `keyest compare` run the paper's analysis
//! (`keyest-analysis`).

mod analysis;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use keyest_actor_worker::WorkerConfig;
use keyest_learner::checkpoint::Resume;
use keyest_learner::metrics::IterationMetrics;
use keyest_learner::service::{self, ServiceConfig};
use keyest_learner::{Preset, TrainConfig};
use keyest_net::zenoh::Wait;
use keyest_net::NetConfig;
use keyest_policy::Variant;
use keyest_proto::keys;
use keyest_robot_agent::AgentConfig;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(Parser, Debug)]
#[command(about = "keyest: train key-estimation humanoid policies on a Zenoh cluster")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Learner + local workers on one machine over Zenoh on loopback.
    Up(Up),
    /// Live metrics of a running learner, as tables.
    Metrics(Metrics),
    /// The paper's evaluation protocol for one weights file.
    Eval(analysis::Eval),
    /// Integrated-gradients saliency of one weights file.
    Saliency(analysis::Saliency),
    /// Train, evaluate and tabulate the six variants over several seeds (resumable).
    Compare(analysis::Compare),
}

#[derive(Parser, Debug)]
struct Up {
    #[arg(long, default_value = "local")]
    run: String,
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Envs per worker; an iteration is workers × envs × 48 samples.
    #[arg(long, default_value_t = 32)]
    envs_per_worker: usize,
    /// Iterations to train [default: the training config's, 20 with the preset].
    #[arg(long)]
    iterations: Option<usize>,
    /// Stop after this many minutes of wall time (0: no limit).
    #[arg(long, default_value_t = 0.0)]
    minutes: f64,
    /// EstNet, Key1, Key2, FullEst, IrrEst or Implicit [default: Key2, or the training
    /// config's]; a training config of another variant is refused.
    #[arg(long)]
    variant: Option<Variant>,
    /// Training config (TOML); else the CPU preset.
    #[arg(long)]
    train_config: Option<PathBuf>,
    /// Simulator config of the workers (TOML).
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// flat or curriculum.
    #[arg(long, default_value = "flat")]
    terrain: String,
    /// Loopback port of the learner.
    #[arg(long, default_value_t = 7447)]
    port: u16,
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Continue from the run's latest checkpoint: `--resume` (an error without one) or
    /// `--resume auto` (start fresh when there is none).
    #[arg(long, num_args = 0..=1, default_missing_value = "yes", value_enum, default_value = "no")]
    resume: Resume,
    /// Leave out the simulated robot agent (it follows the weights at 100 Hz).
    #[arg(long)]
    no_robot: bool,
    /// Cores to train on (0: all this machine has). The learner's pool gets them all and each
    /// worker an equal share: workers collect while the learner waits for their chunks, and
    /// the learner trains while they wait for its weights. The robot agent runs on its own
    /// loop thread, outside every pool.
    #[arg(long, default_value_t = 0)]
    threads: usize,
}

#[derive(Parser, Debug)]
struct Metrics {
    #[arg(long, default_value = "local")]
    run: String,
    /// The learner's (or a router's) endpoint.
    #[arg(long, default_value = keyest_net::DEFAULT_LEARNER_ENDPOINT)]
    connect: String,
    /// latest, history, workers, dropped, or all.
    #[arg(long, default_value = "all")]
    item: String,
    /// Print the raw JSON instead of tables.
    #[arg(long)]
    json: bool,
}

fn up(a: Up) -> Result<()> {
    let endpoint = format!("tcp/127.0.0.1:{}", a.port);
    let cores = match a.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    let worker_threads = (cores / a.workers.max(1)).max(1);
    // A flag given overrides the config; none is ignored silently.
    let mut train = match &a.train_config {
        Some(p) => {
            let t = TrainConfig::from_file(p)?;
            if let Some(v) = a.variant.filter(|v| *v != t.variant) {
                anyhow::bail!(
                    "--variant {v} but {} trains {}: drop one of them",
                    p.display(),
                    t.variant
                );
            }
            t
        }
        None => {
            let mut t = TrainConfig::preset(Preset::Cpu, a.variant.unwrap_or(Variant::Key2));
            t.iterations = 20;
            t
        }
    };
    if let Some(n) = a.iterations {
        train.iterations = n;
    }
    train.ppo.num_envs = a.workers * a.envs_per_worker;
    let steps = train.ppo.steps_per_env;
    let cfg = ServiceConfig {
        run: a.run.clone(),
        net: NetConfig {
            listen: vec![endpoint.clone()],
            connect: vec![],
        },
        train,
        runs_dir: a.runs_dir.clone(),
        resume: a
            .resume
            .resolve(&a.runs_dir.join(&a.run).join("checkpoints")),
        minutes: a.minutes,
        threads: cores,
        ..Default::default()
    };
    let stop = keyest_net::stop_on_signals()?;
    let stop: &AtomicBool = &stop;
    std::thread::scope(|s| -> Result<()> {
        let mut handles = Vec::new();
        for i in 0..a.workers {
            let w = WorkerConfig {
                run: a.run.clone(),
                worker_id: format!("worker-{i}"),
                net: NetConfig {
                    listen: vec![],
                    connect: vec![endpoint.clone()],
                },
                num_envs: a.envs_per_worker,
                steps_per_chunk: steps,
                seed: 1 + i as u64,
                sim_config: a.sim_config.clone(),
                terrain: Some(a.terrain.clone()),
                threads: worker_threads,
                ..Default::default()
            };
            // A role that fails stops the others: `keyest up` ends with its error, never waits.
            handles.push(s.spawn(move || {
                keyest_actor_worker::run(w, stop)
                    .inspect_err(|_| stop.store(true, Ordering::Relaxed))
            }));
        }
        let robot = (!a.no_robot).then(|| {
            let r = AgentConfig {
                run: a.run.clone(),
                robot_id: "sim0".into(),
                net: NetConfig {
                    listen: vec![],
                    connect: vec![endpoint.clone()],
                },
                sim_config: a.sim_config.clone(),
                ..Default::default()
            };
            s.spawn(move || {
                keyest_robot_agent::run(r, stop)
                    .inspect_err(|_| stop.store(true, Ordering::Relaxed))
            })
        });
        let result = service::run(cfg, stop);
        stop.store(true, Ordering::Relaxed);
        let mut failed: Option<anyhow::Error> = None;
        for (i, h) in handles.into_iter().enumerate() {
            match h.join() {
                Ok(Ok(c)) => println!(
                    "worker-{i}: {} chunks, {} samples; batched inference {:.1} % of collection",
                    c.chunks_published.load(Ordering::Relaxed),
                    c.samples_published.load(Ordering::Relaxed),
                    100.0 * c.inference_share()
                ),
                Ok(Err(e)) => {
                    failed.get_or_insert(e.context(format!("worker-{i} failed")));
                }
                Err(_) => {
                    failed.get_or_insert(anyhow::anyhow!("worker-{i} panicked"));
                }
            }
        }
        if let Some(h) = robot {
            match h.join() {
                Ok(Ok(r)) => {
                    let path = a.runs_dir.join(&a.run).join("robot-sim0.json");
                    if let Ok(j) = serde_json::to_string_pretty(&r) {
                        let _ = std::fs::write(&path, j);
                    }
                    println!(
                        "robot agent sim0: {} ticks, {} deadline misses, jitter p99 {:.0} µs, \
                     inference p50 {:.0} µs, {} weight swaps (p99 {:.1} ms after publication)",
                        r.ticks,
                        r.deadline_misses,
                        r.loop_jitter.p99_us,
                        r.inference.p50_us,
                        r.weights_swapped,
                        r.weight_swap_latency.p99_us / 1e3
                    );
                    println!("robot agent report: {}", path.display());
                }
                Ok(Err(e)) => {
                    failed.get_or_insert(e.context("the robot agent failed"));
                }
                Err(_) => {
                    failed.get_or_insert(anyhow::anyhow!("the robot agent panicked"));
                }
            }
        }
        let s = result?;
        if let Some(e) = failed {
            return Err(e);
        }
        println!(
            "done: {} iterations, weights v{} in {}; live metrics while running: keyest metrics --run {}",
            s.iterations,
            s.policy_version,
            s.run_dir.join("policy.safetensors").display(),
            a.run
        );
        Ok(())
    })
}

fn metrics(a: Metrics) -> Result<()> {
    keys::check_chunk("run name", &a.run).map_err(anyhow::Error::msg)?;
    let session = keyest_net::open(&NetConfig {
        listen: vec![],
        connect: vec![a.connect.clone()],
    })?;
    let key = if a.item == "all" {
        keys::metrics_query(&a.run)
    } else {
        keys::metrics_item(&a.run, &a.item)
    };
    // Wait for the connection, then ask; a learner answers within milliseconds.
    let mut answers = Vec::new();
    for _ in 0..20 {
        let replies = session
            .get(&key)
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                let body = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
                answers.push((s.key_expr().as_str().to_string(), body));
            }
        }
        if !answers.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    if answers.is_empty() {
        anyhow::bail!(
            "no learner answered {key} via {} (is it running?)",
            a.connect
        );
    }
    answers.sort();
    for (k, body) in answers {
        let v: serde_json::Value =
            serde_json::from_str(&body).with_context(|| format!("{k} is not JSON"))?;
        println!("== {k}");
        if a.json {
            println!("{}", serde_json::to_string_pretty(&v)?);
            continue;
        }
        print_item(k.rsplit('/').next().unwrap_or(""), &v)?;
    }
    Ok(())
}

fn print_item(item: &str, v: &serde_json::Value) -> Result<()> {
    match item {
        "latest" => {
            println!("policy version {}", v["policy_version"]);
            if let Ok(m) = serde_json::from_value::<IterationMetrics>(v["metrics"].clone()) {
                println!("{}\n{}", IterationMetrics::header(), m.row());
            } else {
                println!("(no iteration finished yet)");
            }
        }
        "history" => {
            let h: Vec<IterationMetrics> = serde_json::from_value(v.clone())?;
            println!("{}", IterationMetrics::header());
            for m in h.iter().rev().take(10).rev() {
                println!("{}", m.row());
            }
        }
        "workers" => {
            println!(
                "{:<16} {:>5} {:>8} {:>10} {:>8} {:>10} {:>8}",
                "worker", "alive", "chunks", "samples", "lag", "samples/s", "dropped"
            );
            if let Some(map) = v.as_object() {
                for (id, w) in map {
                    let dropped: u64 = w["dropped"]
                        .as_object()
                        .map(|d| d.values().filter_map(|x| x.as_u64()).sum())
                        .unwrap_or(0);
                    println!(
                        "{:<16} {:>5} {:>8} {:>10} {:>8.2} {:>10.0} {:>8}",
                        id,
                        w["alive"],
                        w["chunks_accepted"],
                        w["samples_accepted"],
                        w["mean_policy_lag"].as_f64().unwrap_or(0.0),
                        w["samples_per_s"].as_f64().unwrap_or(0.0),
                        dropped
                    );
                }
            }
        }
        _ => println!("{}", serde_json::to_string_pretty(v)?),
    }
    Ok(())
}

fn main() -> Result<()> {
    keyest_net::init_logging();
    match Cli::parse().command {
        Command::Up(a) => up(a),
        Command::Metrics(a) => metrics(a),
        Command::Eval(a) => analysis::eval(a),
        Command::Saliency(a) => analysis::saliency(a),
        Command::Compare(a) => analysis::compare(a),
    }
}
