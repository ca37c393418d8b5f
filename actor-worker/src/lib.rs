//! keyest-actor-worker: runs the vectorized simulator with the newest weights it holds and
//! publishes trajectory chunks to the learner.
//!
//! Lifecycle: open a Zenoh session, declare a liveliness token, ask the learner's cache for
//! the newest weights (late joiners) and subscribe to new ones. While it holds weights and a
//! learner is alive it collects `steps_per_chunk` steps of `num_envs` envs and publishes them
//! (congestion control Block), tagged with worker id, chunk sequence, learner session and
//! policy version; new weights are validated in the subscriber and swapped in between chunks.
//! Without a learner it waits, keeping its weights and its episodes; it never exits on a lost
//! peer, only on `stop`.
//!
//! Owns: the worker's configuration and loop. Does not own the env (`keyest-sim`), the policy
//! (`keyest-policy`), the messages (`keyest-proto`) or PPO (`keyest-learner`).

mod collect;
mod config;

pub use collect::Collector;
pub use config::WorkerConfig;

use anyhow::{Context, Result};
use keyest_net::{zenoh, RateLimitedLog};
use keyest_policy::{PolicyWeights, WeightsGate};
use keyest_proto::keys;
use keyest_proto::sign::TrustedKeys;
use keyest_proto::wire::WeightsMessage;
use keyest_sim::{EnvShared, VecEnv};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Weights accepted by the subscriber, waiting for the loop to swap them in.
#[derive(Default)]
struct Inbox {
    newest: Option<(WeightsMessage, PolicyWeights)>,
}

/// Counters the worker reports in its status.
#[derive(Debug, Default)]
pub struct WorkerCounters {
    pub chunks_published: AtomicU64,
    pub samples_published: AtomicU64,
    pub weights_swapped: AtomicU64,
    pub weights_refused: AtomicU64,
    /// Refused weights by reason (`keyest_policy::Refusal::reason`).
    pub weights_refused_by: Mutex<std::collections::BTreeMap<&'static str, u64>>,
    /// Time spent collecting chunks, and the part of it in batched inference, µs.
    pub collect_us: AtomicU64,
    pub inference_us: AtomicU64,
}

impl WorkerCounters {
    /// The share of collection time spent in the policy's batched inference.
    pub fn inference_share(&self) -> f64 {
        self.inference_us.load(Ordering::Relaxed) as f64
            / (self.collect_us.load(Ordering::Relaxed) as f64).max(1.0)
    }
}

/// Runs a worker until `stop`, on a thread pool of `cfg.threads`.
pub fn run(cfg: WorkerConfig, stop: &AtomicBool) -> Result<Arc<WorkerCounters>> {
    let name = format!("{}-", cfg.worker_id);
    rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .thread_name(move |i| format!("{name}{i}"))
        .build()?
        .install(|| work(cfg, stop))
}

fn work(cfg: WorkerConfig, stop: &AtomicBool) -> Result<Arc<WorkerCounters>> {
    cfg.validate().map_err(anyhow::Error::msg)?;
    let sim = cfg.sim_config()?;
    let control = sim.control_constants();
    let shared = EnvShared::wukong4(sim)?;
    let env = VecEnv::new(shared, cfg.num_envs, cfg.seed)?;
    let mut collector = Collector::new(env, &cfg);
    let counters = Arc::new(WorkerCounters::default());

    let session = keyest_net::open(&cfg.net)?;
    let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
    let status_key = keys::status(&cfg.run, "worker", &cfg.worker_id);
    let _token = session
        .liveliness()
        .declare_token(&status_key)
        .wait()
        .map_err(z)?;
    let trusted = TrustedKeys::load(&cfg.trusted_keys)?;
    if !trusted.enforced() {
        tracing::warn!(
            "worker {}: no trusted_keys: weights are not authenticated (any peer can supply them)",
            cfg.worker_id
        );
    }
    let gate = Mutex::new(WeightsGate::new(trusted, None).expect_control(control));
    let inbox = Arc::new(Mutex::new(Inbox::default()));
    let warn = Arc::new(Mutex::new(RateLimitedLog::new(Duration::from_secs(5))));
    let deliver = {
        let inbox = inbox.clone();
        let warn = warn.clone();
        let counters = counters.clone();
        let gate = Arc::new(gate);
        move |bytes: &[u8]| match gate.lock().unwrap_or_else(|p| p.into_inner()).accept(bytes) {
            Ok(Some((msg, w))) => {
                inbox.lock().unwrap_or_else(|p| p.into_inner()).newest = Some((msg, w));
            }
            Ok(None) => {}
            Err(e) => {
                counters.weights_refused.fetch_add(1, Ordering::Relaxed);
                *counters
                    .weights_refused_by
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .entry(e.reason())
                    .or_default() += 1;
                warn.lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .warn(|| format!("weights refused: {e}"));
            }
        }
    };
    let deliver_sub = deliver.clone();
    let _weights_sub = session
        .declare_subscriber(keys::weights(&cfg.run))
        .callback(move |s| deliver_sub(&s.payload().to_bytes()))
        .wait()
        .map_err(z)?;
    let traj_pub = session
        .declare_publisher(keys::traj(&cfg.run, &cfg.worker_id))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(z)?;
    let status_pub = session.declare_publisher(&status_key).wait().map_err(z)?;
    // Learner presence from its liveliness token; every appearance (a start or a restart)
    // bumps the epoch, and a new epoch means: ask the cache for that learner's weights.
    let learner_alive = Arc::new(AtomicBool::new(false));
    let learner_epoch = Arc::new(AtomicU64::new(0));
    let (alive_cb, epoch_cb) = (learner_alive.clone(), learner_epoch.clone());
    let _learner_sub = session
        .liveliness()
        .declare_subscriber(keys::status_role(&cfg.run, "learner"))
        .history(true)
        .callback(move |s| match s.kind() {
            zenoh::sample::SampleKind::Put => {
                alive_cb.store(true, Ordering::SeqCst);
                epoch_cb.fetch_add(1, Ordering::SeqCst);
            }
            zenoh::sample::SampleKind::Delete => alive_cb.store(false, Ordering::SeqCst),
        })
        .wait()
        .map_err(z)?;

    let mut held: Option<WeightsMessage> = None;
    let mut last_query = None::<Instant>;
    let mut learner_seen = false;
    let mut epoch_queried = 0u64;
    let mut chunks_this_version = 0usize;
    let mut version_since = Instant::now();
    tracing::info!(
        "worker {}: {} envs × {} steps per chunk, run {}",
        cfg.worker_id,
        cfg.num_envs,
        cfg.steps_per_chunk,
        cfg.run
    );
    while !stop.load(Ordering::Relaxed) {
        if let Some((msg, w)) = inbox
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .newest
            .take()
        {
            let same = held.as_ref().is_some_and(|h| {
                h.learner_session == msg.learner_session && h.version == msg.version
            });
            if !same {
                collector.set_policy(w, msg.learner_session);
                counters.weights_swapped.fetch_add(1, Ordering::Relaxed);
                held = Some(msg);
                chunks_this_version = 0;
                version_since = Instant::now();
            }
        }
        let alive = learner_alive.load(Ordering::SeqCst);
        if alive != learner_seen {
            tracing::info!(
                "worker {}: learner {}",
                cfg.worker_id,
                if alive {
                    "present"
                } else {
                    "absent; waiting, weights kept"
                }
            );
            learner_seen = alive;
        }
        if !alive {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        let epoch = learner_epoch.load(Ordering::SeqCst);
        let stale_epoch = epoch != epoch_queried;
        if held.is_none() || stale_epoch {
            // A late joiner (or a worker that saw the learner restart) asks the learner's
            // cache, at most once a second.
            if last_query.is_none_or(|t| t.elapsed() > Duration::from_secs(1)) {
                last_query = Some(Instant::now());
                if let Ok(replies) = session
                    .get(keys::weights_latest(&cfg.run))
                    .timeout(Duration::from_secs(5))
                    .wait()
                {
                    while let Ok(r) = replies.recv() {
                        if let Ok(s) = r.result() {
                            deliver(&s.payload().to_bytes());
                            epoch_queried = epoch;
                        }
                    }
                }
            } else {
                std::thread::sleep(Duration::from_millis(50));
            }
            continue;
        }
        if cfg.chunks_per_version > 0
            && chunks_this_version >= cfg.chunks_per_version
            && version_since.elapsed().as_secs_f64() < cfg.weights_wait_s
        {
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }
        let chunk = collector
            .collect_chunk(&cfg.worker_id)
            .context("collecting a chunk")?;
        let samples = chunk.samples() as u64;
        traj_pub.put(chunk.encode()).wait().map_err(z)?;
        counters.chunks_published.fetch_add(1, Ordering::Relaxed);
        let us = |s: f64| (s * 1e6) as u64;
        counters
            .collect_us
            .fetch_add(us(collector.last_chunk_s), Ordering::Relaxed);
        counters
            .inference_us
            .fetch_add(us(collector.last_inference_s), Ordering::Relaxed);
        chunks_this_version += 1;
        counters
            .samples_published
            .fetch_add(samples, Ordering::Relaxed);
        let status = serde_json::json!({
            "role": "worker",
            "id": cfg.worker_id,
            "policy_version": held.as_ref().map(|h| h.version),
            "chunks_published": counters.chunks_published.load(Ordering::Relaxed),
            "samples_published": counters.samples_published.load(Ordering::Relaxed),
            "weights_swapped": counters.weights_swapped.load(Ordering::Relaxed),
            "weights_refused": counters.weights_refused.load(Ordering::Relaxed),
            "weights_refused_by_reason": counters.weights_refused_by.lock().unwrap_or_else(|p| p.into_inner()).clone(),
            "collection_samples_per_s": collector.last_samples_per_s,
            "inference_share": counters.inference_share(),
        });
        let _ = status_pub.put(status.to_string()).wait();
    }
    Ok(counters)
}
