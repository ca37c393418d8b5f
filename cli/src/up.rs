//! `keyest up`: the cluster on one machine. The learner service, N actor workers and a
//! simulated robot agent run in one process, each role with its own Zenoh session talking over
//! loopback exactly as separate processes or containers do, and each with its own threads.

use crate::args::{PolicyLag, RunName, RunsDir, SimArgs, TrainArgs};
use anyhow::{bail, Result};
use clap::Args;
use keyest_actor_worker::{WorkerConfig, WorkerCounters};
use keyest_learner::service::{self, ServiceConfig};
use keyest_net::NetConfig;
use keyest_robot_agent::{AgentConfig, AgentReport};
use keyest_sim::config::TerrainKind;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::ScopedJoinHandle;

#[derive(Args, Debug)]
pub struct Up {
    #[command(flatten)]
    run: RunName,
    #[command(flatten)]
    runs_dir: RunsDir,
    /// Actor workers.
    #[arg(long, default_value_t = 2)]
    workers: usize,
    /// Envs per worker; an iteration is workers × envs × the config's steps per env.
    #[arg(long, default_value_t = 32)]
    envs_per_worker: usize,
    #[command(flatten)]
    train: TrainArgs,
    #[command(flatten)]
    sim: SimArgs,
    #[command(flatten)]
    policy_lag: PolicyLag,
    /// Loopback port of the learner.
    #[arg(long, default_value_t = 7447)]
    port: u16,
    /// Leave out the simulated robot agent (it follows the weights at 100 Hz).
    #[arg(long)]
    no_robot: bool,
    /// Cores to train on (0: all this machine has). The learner's pool gets them all and each
    /// worker an equal share: workers collect while the learner waits for their chunks, and
    /// the learner trains while they wait for its weights. The robot agent runs on its own
    /// loop thread, outside every pool.
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// The learner's metrics and the robot's telemetry live in Foxglove, on one server.
    #[command(flatten)]
    live: crate::args::LiveArgs,
}

/// The preset's iterations when no training config is given: a first look, not a policy.
const PRESET_ITERATIONS: usize = 20;

fn service_config(a: &Up, endpoint: &str, cores: usize) -> Result<ServiceConfig> {
    if a.train.num_envs.is_some() {
        bail!("keyest up: an iteration's envs are --workers × --envs-per-worker; drop --num-envs");
    }
    let mut train = a.train.resolve(Some(PRESET_ITERATIONS))?;
    train.ppo.num_envs = a.workers * a.envs_per_worker;
    let run = a.run.run.clone().unwrap_or_else(|| "local".into());
    let runs_dir = a.runs_dir.runs_dir.clone().unwrap_or_else(|| "runs".into());
    let resume = a.train.resume(&runs_dir.join(&run).join("checkpoints"));
    let mut cfg = ServiceConfig {
        run,
        net: NetConfig {
            listen: vec![endpoint.to_string()],
            connect: vec![],
            zenoh_config: None,
            mode: keyest_net::Mode::Peer,
        },
        train,
        runs_dir,
        resume,
        minutes: a.train.minutes.unwrap_or(0.0),
        threads: cores,
        device: a.train.device.unwrap_or_default().into(),
        ..Default::default()
    };
    a.policy_lag.apply(&mut cfg);
    Ok(cfg)
}

/// The ground of the workers and of the simulated robot: flat unless a simulator config or
/// `--terrain` says otherwise.
fn terrain(a: &Up) -> Option<TerrainKind> {
    match (a.sim.terrain, &a.sim.sim_config) {
        (Some(t), _) => Some(t),
        (None, None) => Some(TerrainKind::Flat),
        (None, Some(_)) => None,
    }
}

fn worker_config(
    a: &Up,
    cfg: &ServiceConfig,
    i: usize,
    endpoint: &str,
    threads: usize,
) -> WorkerConfig {
    WorkerConfig {
        run: cfg.run.clone(),
        worker_id: format!("worker-{i}"),
        net: NetConfig {
            listen: vec![],
            connect: vec![endpoint.to_string()],
            zenoh_config: None,
            mode: keyest_net::Mode::Peer,
        },
        num_envs: a.envs_per_worker,
        steps_per_chunk: cfg.train.ppo.steps_per_env,
        seed: cfg.train.seed + 1 + i as u64,
        sim_config: a.sim.sim_config.clone(),
        terrain: terrain(a),
        threads,
        ..Default::default()
    }
}

pub fn up(a: Up) -> Result<()> {
    let endpoint = format!("tcp/127.0.0.1:{}", a.port);
    let cores = match a.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    let mut cfg = service_config(&a, &endpoint, cores)?;
    let (run, run_dir) = (cfg.run.clone(), cfg.runs_dir.join(&cfg.run));
    // A throwaway key pair for this invocation: the roles run signed weights only, as a
    // deployment does, and nothing secret outlives the command.
    let keys = ThrowawayKeys::new()?;
    cfg.signing_key = Some(keys.secret());
    cfg.sim_config = a.sim.sim_config.clone();
    // One server for the process: the roles asking for the same address share it.
    let _live = a.live.serve("keyest up")?;
    cfg.foxglove = a.live.foxglove.clone();
    let worker_threads = (cores / a.workers.max(1)).max(1);
    let workers: Vec<WorkerConfig> = (0..a.workers)
        .map(|i| WorkerConfig {
            trusted_keys: vec![keys.public()],
            ..worker_config(&a, &cfg, i, &endpoint, worker_threads)
        })
        .collect();
    let robot = (!a.no_robot).then(|| AgentConfig {
        run: run.clone(),
        robot_id: "sim0".into(),
        net: NetConfig {
            listen: vec![],
            connect: vec![endpoint.clone()],
            zenoh_config: None,
            mode: keyest_net::Mode::Peer,
        },
        sim_config: a.sim.sim_config.clone(),
        terrain: terrain(&a),
        trusted_keys: vec![keys.public()],
        foxglove: a.live.foxglove.clone(),
        ..Default::default()
    });
    let stop = keyest_net::stop_on_signals()?;
    let stop: &AtomicBool = &stop;
    std::thread::scope(|s| -> Result<()> {
        // A role that fails stops the others: `keyest up` ends with its error, never waits.
        let handles: Vec<_> = workers
            .into_iter()
            .map(|w| {
                s.spawn(move || {
                    keyest_actor_worker::run(w, stop)
                        .inspect_err(|_| stop.store(true, Ordering::Relaxed))
                })
            })
            .collect();
        let robot = robot.map(|r| {
            s.spawn(move || {
                keyest_robot_agent::run(r, stop)
                    .inspect_err(|_| stop.store(true, Ordering::Relaxed))
            })
        });
        let result = service::run(cfg, stop);
        stop.store(true, Ordering::Relaxed);
        let mut failed: Option<anyhow::Error> = None;
        for (i, h) in handles.into_iter().enumerate() {
            if let Err(e) = report_worker(i, h) {
                failed.get_or_insert(e);
            }
        }
        if let Some(h) = robot {
            if let Err(e) = report_robot(h, &run_dir) {
                failed.get_or_insert(e);
            }
        }
        let s = result?;
        if let Some(e) = failed {
            return Err(e);
        }
        println!(
            "done: {} iterations, weights v{} in {}; live metrics while running: keyest metrics --run {run}",
            s.iterations,
            s.policy_version,
            s.run_dir.join("policy.safetensors").display(),
        );
        Ok(())
    })
}

fn report_worker(i: usize, h: ScopedJoinHandle<'_, Result<Arc<WorkerCounters>>>) -> Result<()> {
    match h.join() {
        Ok(Ok(c)) => {
            println!(
                "worker-{i}: {} chunks, {} samples; batched inference {:.1} % of collection",
                c.chunks_published.load(Ordering::Relaxed),
                c.samples_published.load(Ordering::Relaxed),
                100.0 * c.inference_share()
            );
            Ok(())
        }
        Ok(Err(e)) => Err(e.context(format!("worker-{i} failed"))),
        Err(_) => bail!("worker-{i} panicked"),
    }
}

fn report_robot(h: ScopedJoinHandle<'_, Result<AgentReport>>, run_dir: &Path) -> Result<()> {
    let r = match h.join() {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => return Err(e.context("the robot agent failed")),
        Err(_) => bail!("the robot agent panicked"),
    };
    let path = run_dir.join("robot-sim0.json");
    if let Err(e) = std::fs::write(&path, serde_json::to_vec_pretty(&r)?) {
        tracing::warn!("writing {}: {e}", path.display());
    }
    println!(
        "robot agent sim0: {} ticks, {} deadline misses, jitter p99 {:.0} µs, \
         inference p50 {:.0} µs, {} weight swaps (p99 {:.1} ms after publication); \
         the simulated robot fell {} times ({} under the policy) and {} periods behind real time",
        r.ticks,
        r.deadline_misses,
        r.loop_jitter.p99_us,
        r.inference.p50_us,
        r.weights_swapped,
        r.weight_swap_latency.p99_us / 1e3,
        r.robot_falls,
        r.robot_falls_under_policy,
        r.robot_late_steps
    );
    println!("robot agent report: {}", path.display());
    Ok(())
}

/// A key pair in a private temporary directory, removed when dropped.
struct ThrowawayKeys {
    dir: PathBuf,
}

impl ThrowawayKeys {
    fn new() -> Result<Self> {
        let dir = std::env::temp_dir().join(format!("keyest-up-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700))?;
        }
        crate::keys::write_pair(&dir.join("learner"))?;
        Ok(Self { dir })
    }
    fn secret(&self) -> PathBuf {
        self.dir.join("learner.key")
    }
    fn public(&self) -> PathBuf {
        self.dir.join("learner.pub")
    }
}

impl Drop for ThrowawayKeys {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cmd {
        #[command(flatten)]
        up: Up,
    }

    fn parse(args: &[&str]) -> Result<Up, clap::Error> {
        Cmd::try_parse_from(std::iter::once("up").chain(args.iter().copied())).map(|c| c.up)
    }

    #[test]
    fn the_policy_lag_reaches_the_learner_and_defaults_to_one_version() {
        let endpoint = "tcp/127.0.0.1:7447";
        let on_policy = parse(&["--max-policy-lag", "0"]).expect("parses");
        assert_eq!(
            service_config(&on_policy, endpoint, 2)
                .unwrap()
                .max_policy_lag,
            0
        );
        let default = parse(&[]).expect("parses");
        assert_eq!(
            service_config(&default, endpoint, 2)
                .unwrap()
                .max_policy_lag,
            1
        );
        assert!(parse(&["--max-policy-lag", "-1"]).is_err());
        assert!(parse(&["--max-policy-lag", "one"]).is_err());
    }
}
