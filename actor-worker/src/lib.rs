//! keyest-actor-worker: runs the vectorized simulator with the newest weights it holds and
//! publishes trajectory chunks to the learner.
//!
//! Lifecycle: open a Zenoh session, declare a liveliness token, ask the learner's cache for
//! the newest weights (late joiners) and subscribe to new ones. While it holds weights and a
//! learner is alive it collects `steps_per_chunk` steps of `num_envs` envs and publishes them
//! (congestion control Block), tagged with worker id, chunk sequence, learner session and
//! policy version; new weights are validated in the subscriber and swapped in between chunks,
//! with the curricula' scales they carry (the envs' next robots and commands are drawn at them).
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
    /// When the newest arrived (the loop takes it only between chunks).
    received_at: Option<Instant>,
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

/// The worker's loop: take new weights, follow the learner's presence, make sure weights are
/// held, wait for the next version once this one's chunks are out, collect and publish.
fn work(cfg: WorkerConfig, stop: &AtomicBool) -> Result<Arc<WorkerCounters>> {
    cfg.validate().map_err(anyhow::Error::msg)?;
    // Refused before anything is built: a worker that would run anyone's weights.
    let trusted =
        TrustedKeys::for_receiver("worker", &cfg.trusted_keys, cfg.allow_unsigned_weights)?;
    let sim = cfg.sim_config()?;
    let control = sim.control_constants();
    let shared = EnvShared::wukong4(sim)?;
    let mut env = VecEnv::new(shared, cfg.num_envs, cfg.seed)?;
    env.stagger_episode_clocks();
    let mut collector = Collector::new(env, &cfg);
    let counters = Arc::new(WorkerCounters::default());
    let links = Links::declare(&cfg, trusted, control, &counters)?;
    let mut held = Held::default();
    let mut learner_seen = false;
    let mut last_query = None::<Instant>;
    tracing::info!(
        "worker {}: {} envs × {} steps per chunk, run {}",
        cfg.worker_id,
        cfg.num_envs,
        cfg.steps_per_chunk,
        cfg.run
    );
    while !stop.load(Ordering::Relaxed) {
        held.take_new(&links.inbox, &mut collector, &counters)
            .context("applying the learner's curricula")?;
        let alive = links.learner_alive.load(Ordering::SeqCst);
        if alive != learner_seen {
            let what = if alive {
                "present"
            } else {
                "absent; waiting, weights kept"
            };
            tracing::info!("worker {}: learner {what}", cfg.worker_id);
            learner_seen = alive;
        }
        if !alive {
            std::thread::sleep(Duration::from_millis(50));
            continue;
        }
        let epoch = links.learner_epoch.load(Ordering::SeqCst);
        if held.message.is_none() || epoch != held.epoch_queried {
            // A late joiner (or a worker that saw the learner restart) asks the learner's
            // cache, at most once a second.
            if last_query.is_none_or(|t: Instant| t.elapsed() > Duration::from_secs(1)) {
                last_query = Some(Instant::now());
                if links.query_latest_weights(&cfg.run) {
                    held.epoch_queried = epoch;
                }
            } else {
                std::thread::sleep(Duration::from_millis(50));
            }
            continue;
        }
        if cfg.chunks_per_version > 0
            && held.chunks >= cfg.chunks_per_version
            && held.waited() < held.wait_limit(cfg.weights_wait_s)
        {
            std::thread::sleep(Duration::from_millis(2));
            continue;
        }
        let chunk = collector
            .collect_chunk(&cfg.worker_id)
            .context("collecting a chunk")?;
        links
            .traj_pub
            .put(chunk.encode())
            .wait()
            .map_err(zenoh_error)?;
        held.chunks += 1;
        let now = Instant::now();
        held.published_at = Some(now);
        held.first_published_at.get_or_insert(now);
        counters.count_chunk(chunk.samples() as u64, &collector);
        let _ = links
            .status_pub
            .put(status(&cfg, &held, &counters, &collector).to_string())
            .wait();
    }
    Ok(counters)
}

fn zenoh_error(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// The weights version being collected with.
#[derive(Default)]
struct Held {
    message: Option<WeightsMessage>,
    /// Chunks published with it.
    chunks: usize,
    /// When the last chunk went out: the wait for the next version counts from there (a
    /// chunk that takes longer than the wait to collect must not start the next one at once).
    published_at: Option<Instant>,
    /// When this version's first chunk went out.
    first_published_at: Option<Instant>,
    /// From a version's first chunk out to the next version's arrival, as last seen: the
    /// learner's ingestion and update at this batch size.
    turnaround: Option<Duration>,
    /// The learner epoch whose cache was last answered.
    epoch_queried: u64,
}

impl Held {
    /// Seconds since the last chunk went out.
    fn waited(&self) -> f64 {
        self.published_at
            .map_or(f64::INFINITY, |t| t.elapsed().as_secs_f64())
    }

    /// How long to wait for the next version before collecting with this one anyway: the
    /// configured wait, or twice the learner's last turnaround when that is longer (an update
    /// of a large batch outlasts a fixed wait, and a worker that gives up early collects
    /// stale samples on cores the update needs).
    fn wait_limit(&self, weights_wait_s: f64) -> f64 {
        let turnaround = self.turnaround.map_or(0.0, |d| 2.0 * d.as_secs_f64());
        weights_wait_s.max(turnaround)
    }

    /// Swaps in weights the subscriber accepted, unless they are the version already held.
    fn take_new(
        &mut self,
        inbox: &Mutex<Inbox>,
        collector: &mut Collector,
        counters: &WorkerCounters,
    ) -> Result<()> {
        let (newest, received_at) = {
            let mut i = inbox.lock().unwrap_or_else(|p| p.into_inner());
            (i.newest.take(), i.received_at)
        };
        let Some((msg, w)) = newest else {
            return Ok(());
        };
        let same = self
            .message
            .as_ref()
            .is_some_and(|h| h.learner_session == msg.learner_session && h.version == msg.version);
        if !same {
            collector.set_policy(w, msg.learner_session);
            collector.set_curriculum(msg.curriculum)?;
            counters.weights_swapped.fetch_add(1, Ordering::Relaxed);
            self.message = Some(msg);
            self.chunks = 0;
            // From this version's first chunk out to the next version's arrival.
            if let (Some(out), Some(back)) = (self.first_published_at.take(), received_at) {
                self.turnaround = Some(back.saturating_duration_since(out));
            }
        }
        Ok(())
    }
}

impl WorkerCounters {
    fn count_chunk(&self, samples: u64, collector: &Collector) {
        let us = |s: f64| (s * 1e6) as u64;
        self.chunks_published.fetch_add(1, Ordering::Relaxed);
        self.samples_published.fetch_add(samples, Ordering::Relaxed);
        self.collect_us
            .fetch_add(us(collector.last_chunk_s), Ordering::Relaxed);
        self.inference_us
            .fetch_add(us(collector.last_inference_s), Ordering::Relaxed);
    }
}

/// The status the worker publishes after every chunk.
fn status(
    cfg: &WorkerConfig,
    held: &Held,
    counters: &WorkerCounters,
    collector: &Collector,
) -> serde_json::Value {
    let refused_by = counters
        .weights_refused_by
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    serde_json::json!({
        "role": "worker",
        "id": cfg.worker_id,
        "policy_version": held.message.as_ref().map(|h| h.version),
        "chunks_published": counters.chunks_published.load(Ordering::Relaxed),
        "samples_published": counters.samples_published.load(Ordering::Relaxed),
        "weights_swapped": counters.weights_swapped.load(Ordering::Relaxed),
        "weights_refused": counters.weights_refused.load(Ordering::Relaxed),
        "weights_refused_by_reason": refused_by,
        "collection_samples_per_s": collector.last_samples_per_s,
        "inference_share": counters.inference_share(),
        "weights_authenticated": !cfg.trusted_keys.is_empty(),
    })
}

/// Accepts weights bytes through the gate into the inbox; a refusal is counted by reason and
/// logged at most every 5 s.
type Deliver = Arc<dyn Fn(&[u8]) + Send + Sync>;

/// The worker's Zenoh side: its liveliness token, weights in (validated in the subscriber),
/// chunks and status out, the learner's presence. Dropping it undeclares everything.
struct Links {
    session: zenoh::Session,
    inbox: Arc<Mutex<Inbox>>,
    deliver: Deliver,
    traj_pub: zenoh::pubsub::Publisher<'static>,
    status_pub: zenoh::pubsub::Publisher<'static>,
    /// Learner presence from its liveliness token; every appearance (a start or a restart)
    /// bumps the epoch, and a new epoch means: ask the cache for that learner's weights.
    learner_alive: Arc<AtomicBool>,
    learner_epoch: Arc<AtomicU64>,
    _token: zenoh::liveliness::LivelinessToken,
    _weights_sub: zenoh::pubsub::Subscriber<()>,
    _learner_sub: zenoh::pubsub::Subscriber<()>,
}

impl Links {
    fn declare(
        cfg: &WorkerConfig,
        trusted: TrustedKeys,
        control: keyest_proto::control::ControlConstants,
        counters: &Arc<WorkerCounters>,
    ) -> Result<Self> {
        let session = keyest_net::open(&cfg.net)?;
        let status_key = keys::status(&cfg.run, "worker", &cfg.worker_id);
        let token = session
            .liveliness()
            .declare_token(&status_key)
            .wait()
            .map_err(zenoh_error)?;
        if !trusted.enforced() {
            tracing::warn!(
                "worker {}: allow_unsigned_weights: weights are not authenticated (any peer can supply them)",
                cfg.worker_id
            );
        }
        let gate = WeightsGate::new(trusted, None).expect_control(control);
        let inbox = Arc::new(Mutex::new(Inbox::default()));
        let deliver = weights_delivery(gate, inbox.clone(), counters.clone());
        let deliver_sub = deliver.clone();
        let weights_sub = session
            .declare_subscriber(keys::weights(&cfg.run))
            .callback(move |s| deliver_sub(&s.payload().to_bytes()))
            .wait()
            .map_err(zenoh_error)?;
        let traj_pub = session
            .declare_publisher(keys::traj(&cfg.run, &cfg.worker_id))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zenoh_error)?;
        let status_pub = session
            .declare_publisher(status_key)
            .wait()
            .map_err(zenoh_error)?;
        let learner_alive = Arc::new(AtomicBool::new(false));
        let learner_epoch = Arc::new(AtomicU64::new(0));
        let (alive_cb, epoch_cb) = (learner_alive.clone(), learner_epoch.clone());
        let learner_sub = session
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
            .map_err(zenoh_error)?;
        Ok(Self {
            session,
            inbox,
            deliver,
            traj_pub,
            status_pub,
            learner_alive,
            learner_epoch,
            _token: token,
            _weights_sub: weights_sub,
            _learner_sub: learner_sub,
        })
    }

    /// Asks the learner's cache for its newest weights; true when it answered.
    fn query_latest_weights(&self, run: &str) -> bool {
        let Ok(replies) = self
            .session
            .get(keys::weights_latest(run))
            .timeout(Duration::from_secs(5))
            .wait()
        else {
            return false;
        };
        let mut answered = false;
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                (self.deliver)(&s.payload().to_bytes());
                answered = true;
            }
        }
        answered
    }
}

/// What the weights subscription and the cache query call with each message: the gate's
/// checks, the newest accepted weights into the inbox, refusals counted by reason and logged
/// (rate-limited).
fn weights_delivery(
    gate: WeightsGate,
    inbox: Arc<Mutex<Inbox>>,
    counters: Arc<WorkerCounters>,
) -> Deliver {
    let gate = Mutex::new(gate);
    let warn = Mutex::new(RateLimitedLog::new(Duration::from_secs(5)));
    Arc::new(move |bytes: &[u8]| {
        match gate.lock().unwrap_or_else(|p| p.into_inner()).accept(bytes) {
            Ok(Some((msg, w))) => {
                let mut i = inbox.lock().unwrap_or_else(|p| p.into_inner());
                i.newest = Some((msg, w));
                i.received_at = Some(Instant::now());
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
    })
}
