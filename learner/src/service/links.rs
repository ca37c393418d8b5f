//! The learner's Zenoh side: the chunk intake (bounded per worker, never blocking a
//! callback), worker membership from liveliness, the weights broadcast and its cache for late
//! joiners, the metrics stream and queries.

use super::live::{Live, METRICS_ITEMS};
use super::{Learner, ServiceConfig};
use anyhow::Result;
use keyest_net::{zenoh, RateLimitedLog};
use keyest_proto::keys;
use std::collections::HashMap;
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// A chunk as queued by the intake: the worker its key names, and its bytes undecoded.
pub(super) struct Incoming {
    pub(super) worker: String,
    pub(super) bytes: Vec<u8>,
}

/// Chunks of each worker in the intake's queue now.
type QueuedByWorker = Mutex<HashMap<String, usize>>;

/// One chunk of `worker` left the queue.
fn dequeued(queued: &QueuedByWorker, worker: &str) {
    let mut q = queued.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(n) = q.get_mut(worker) {
        *n = n.saturating_sub(1);
    }
}

fn zenoh_error(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// What waiting for a chunk gave.
pub(super) enum Next {
    Chunk(Incoming),
    /// Nothing within 100 ms.
    Quiet,
    /// The intake is gone (the session closed).
    Closed,
}

/// The service's Zenoh side: chunk intake, worker membership, weights broadcast and cache,
/// metrics stream and queries. Dropping it undeclares everything.
pub(super) struct Links {
    session: zenoh::Session,
    rx: Receiver<Incoming>,
    /// Chunks of each worker in the queue now (taken off as the loop validates them).
    queued: Arc<QueuedByWorker>,
    weights_pub: zenoh::pubsub::Publisher<'static>,
    latest_weights: Arc<Mutex<Option<Arc<Vec<u8>>>>>,
    metrics_pub: zenoh::pubsub::Publisher<'static>,
    _traj_sub: zenoh::pubsub::Subscriber<()>,
    _members: zenoh::pubsub::Subscriber<()>,
    _weights_q: zenoh::query::Queryable<()>,
    _metrics_q: zenoh::query::Queryable<()>,
    token: Option<zenoh::liveliness::LivelinessToken>,
    last_chunk: Instant,
    silence: RateLimitedLog,
}

impl Links {
    pub(super) fn declare(learner: &Learner) -> Result<Self> {
        let cfg = &learner.cfg;
        let session = keyest_net::open(&cfg.net)?;
        let (tx, rx) = sync_channel(cfg.queue_chunks);
        let queued: Arc<QueuedByWorker> = Arc::default();
        let traj_sub = declare_chunk_intake(&session, cfg, &learner.live, &queued, tx)?;
        let members = declare_membership(&session, &cfg.run, &learner.live)?;
        // Weights: broadcast (Block: megabytes must not be dropped) and a queryable cache of
        // the newest for late joiners.
        let weights_pub = session
            .declare_publisher(keys::weights(&cfg.run))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zenoh_error)?;
        let latest_weights: Arc<Mutex<Option<Arc<Vec<u8>>>>> = Arc::new(Mutex::new(None));
        let latest_cb = latest_weights.clone();
        let latest_key = keys::weights_latest(&cfg.run);
        let latest_key_cb = latest_key.clone();
        let weights_q = session
            .declare_queryable(&latest_key)
            .callback(move |query| {
                let bytes = latest_cb.lock().unwrap_or_else(|p| p.into_inner()).clone();
                if let Some(b) = bytes {
                    let _ = query.reply(&latest_key_cb, b.as_slice()).wait();
                }
            })
            .wait()
            .map_err(zenoh_error)?;
        let metrics_pub = session
            .declare_publisher(keys::metrics(&cfg.run))
            .wait()
            .map_err(zenoh_error)?;
        let metrics_q = declare_metrics_queries(&session, &cfg.run, &learner.live)?;
        Ok(Self {
            session,
            rx,
            queued,
            weights_pub,
            latest_weights,
            metrics_pub,
            _traj_sub: traj_sub,
            _members: members,
            _weights_q: weights_q,
            _metrics_q: metrics_q,
            token: None,
            last_chunk: Instant::now(),
            silence: RateLimitedLog::new(Duration::from_secs_f64(cfg.silence_warn_s.max(1.0))),
        })
    }

    /// Sends a weights message to every subscriber and keeps it as the newest for the
    /// cache's queries.
    pub(super) fn broadcast_weights(&self, bytes: Arc<Vec<u8>>) -> Result<()> {
        *self
            .latest_weights
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = Some(bytes.clone());
        self.weights_pub
            .put(bytes.as_slice())
            .wait()
            .map_err(zenoh_error)
    }

    /// An iteration's metrics (JSON) on the stream; a subscriber that misses it can ask the
    /// history.
    pub(super) fn publish_metrics(&self, json: String) {
        let _ = self.metrics_pub.put(json).wait();
    }

    /// The learner's liveliness token, declared last: whoever sees it finds the weights
    /// cache answering.
    pub(super) fn announce(&mut self, run: &str) -> Result<()> {
        let token = self
            .session
            .liveliness()
            .declare_token(keys::status(run, "learner", "0"))
            .wait()
            .map_err(zenoh_error)?;
        self.token = Some(token);
        Ok(())
    }

    /// The learner waits for chunks again: the silence it warns about counts from here, not
    /// across its own update (at a large batch an update outlasts `silence_warn_s`, and
    /// on-policy workers have nothing to send until its weights are out).
    pub(super) fn wait_afresh(&mut self) {
        self.last_chunk = Instant::now();
    }

    /// The next queued chunk within 100 ms; warns (rate-limited) when none came for
    /// `silence_warn_s`, naming the workers seen.
    pub(super) fn next_chunk(&mut self, learner: &Learner) -> Next {
        match self.rx.recv_timeout(Duration::from_millis(100)) {
            Ok(m) => {
                self.last_chunk = Instant::now();
                dequeued(&self.queued, &m.worker);
                Next::Chunk(m)
            }
            Err(RecvTimeoutError::Timeout) => {
                let quiet_s = self.last_chunk.elapsed().as_secs_f64();
                let warn_s = learner.cfg.silence_warn_s;
                if warn_s > 0.0 && quiet_s > warn_s {
                    let seen: Vec<String> = learner
                        .lock_live()
                        .workers
                        .iter()
                        .map(|(id, w)| format!("{id} ({})", if w.alive { "alive" } else { "gone" }))
                        .collect();
                    let seen = if seen.is_empty() {
                        "none".to_string()
                    } else {
                        seen.join(", ")
                    };
                    let iteration = learner.iteration;
                    self.silence.warn(|| {
                        format!(
                            "learner: no chunk for {quiet_s:.0} s at iteration \
                                 {iteration}; workers seen: {seen}"
                        )
                    });
                }
                Next::Quiet
            }
            Err(RecvTimeoutError::Disconnected) => Next::Closed,
        }
    }
}

/// Chunks: the callback only names the worker, bounds what each may queue and queues the
/// bytes; the loop validates. A full queue, a flooding worker or one id too many drops and
/// counts.
fn declare_chunk_intake(
    session: &zenoh::Session,
    cfg: &ServiceConfig,
    live: &Arc<Mutex<Live>>,
    queued: &Arc<QueuedByWorker>,
    tx: SyncSender<Incoming>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let traj_prefix = keys::traj(&cfg.run, "");
    let (live_cb, queued_cb) = (live.clone(), queued.clone());
    let (per_worker, max_workers) = (cfg.max_queued_per_worker, cfg.max_workers);
    session
        .declare_subscriber(keys::traj_all(&cfg.run))
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let worker = key.strip_prefix(&traj_prefix).unwrap_or("").to_string();
            let count_unattributed = |reason: &str| {
                let mut l = live_cb.lock().unwrap_or_else(|p| p.into_inner());
                *l.dropped_unattributed.entry(reason.into()).or_default() += 1;
            };
            if keys::check_chunk("worker", &worker).is_err() {
                count_unattributed("bad_key");
                return;
            }
            {
                let mut q = queued_cb.lock().unwrap_or_else(|p| p.into_inner());
                if !q.contains_key(&worker) && q.len() >= max_workers {
                    // Forget ids with nothing queued before refusing a new one.
                    q.retain(|_, n| *n > 0);
                }
                if !q.contains_key(&worker) && q.len() >= max_workers {
                    drop(q);
                    count_unattributed("too_many_workers");
                    return;
                }
                let n = q.entry(worker.clone()).or_default();
                if *n >= per_worker {
                    drop(q);
                    let mut l = live_cb.lock().unwrap_or_else(|p| p.into_inner());
                    l.drop_chunk(&worker, "flood");
                    return;
                }
                *n += 1;
            }
            let bytes = sample.payload().to_bytes().into_owned();
            if let Err(TrySendError::Full(m) | TrySendError::Disconnected(m)) =
                tx.try_send(Incoming { worker, bytes })
            {
                dequeued(&queued_cb, &m.worker);
                let mut l = live_cb.lock().unwrap_or_else(|p| p.into_inner());
                l.drop_chunk(&m.worker, "queue_full");
            }
        })
        .wait()
        .map_err(zenoh_error)
}

/// Worker membership from liveliness tokens (joins and leaves per worker).
fn declare_membership(
    session: &zenoh::Session,
    run: &str,
    live: &Arc<Mutex<Live>>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let live_lv = live.clone();
    let worker_prefix = keys::status(run, "worker", "");
    session
        .liveliness()
        .declare_subscriber(keys::status_role(run, "worker"))
        .history(true)
        .callback(move |sample| {
            let Some(id) = sample.key_expr().as_str().strip_prefix(&worker_prefix) else {
                return;
            };
            let mut l = live_lv.lock().unwrap_or_else(|p| p.into_inner());
            let w = l.workers.entry(id.to_string()).or_default();
            match sample.kind() {
                zenoh::sample::SampleKind::Put => {
                    w.alive = true;
                    w.joins += 1;
                    tracing::info!("learner: worker {id} joined");
                }
                zenoh::sample::SampleKind::Delete => {
                    w.alive = false;
                    w.leaves += 1;
                    tracing::info!("learner: worker {id} left");
                }
            }
        })
        .wait()
        .map_err(zenoh_error)
}

/// The live metrics under `keyest/<run>/metrics/<item>`, one reply per asked item.
fn declare_metrics_queries(
    session: &zenoh::Session,
    run: &str,
    live: &Arc<Mutex<Live>>,
) -> Result<zenoh::query::Queryable<()>> {
    let live_q = live.clone();
    let run_q = run.to_string();
    session
        .declare_queryable(keys::metrics_query(run))
        .callback(move |query| {
            let asked = query.key_expr().clone();
            for item in METRICS_ITEMS {
                let key = keys::metrics_item(&run_q, item);
                let Ok(k) = zenoh::key_expr::KeyExpr::new(key.as_str()) else {
                    continue;
                };
                if !asked.intersects(&k) {
                    continue;
                }
                let body = {
                    let l = live_q.lock().unwrap_or_else(|p| p.into_inner());
                    l.item(item).map(|v| v.to_string())
                };
                if let Some(body) = body {
                    let _ = query.reply(&key, body).wait();
                }
            }
        })
        .wait()
        .map_err(zenoh_error)
}
