//! The learner as a Zenoh service: trajectory chunks in, weights and metrics out.
//!
//! Threads: Zenoh's callbacks only decode keys and queue bytes (they never block: a full
//! queue drops and counts); the caller's thread validates chunks, assembles iterations of at
//! least `num_envs × steps_per_env` samples, runs PPO and publishes. Shared state for the live
//! queries sits behind one mutex held for microseconds.
//!
//! Versions: the weights published after iteration `k` are version `k`. Each learner start
//! draws a session id that weights and chunks carry, so after a restart chunks made with the
//! previous session's weights are dropped (counted as `other_session`) instead of being
//! mistaken for the resumed run's versions.

use crate::admission::{self, DropReason, LearnerState};
use crate::checkpoint::{self, Checkpoint};
use crate::config::TrainConfig;
use crate::curriculum::{Curricula, EndedEpisode};
use crate::env::EpisodeEnd;
use crate::ingest;
use crate::metrics::{IterationInputs, IterationMetrics, EPISODE_WINDOW};
use crate::ppo::Ppo;
use crate::run_dir::RunDir;
use crate::storage::Rollout;
use anyhow::{Context, Result};
use keyest_net::{zenoh, NetConfig, RateLimitedLog};
use keyest_policy::{ActorCritic, PolicyWeights, RunningNorm};
use keyest_proto::control::ControlConstants;
use keyest_proto::keys;
use keyest_proto::sign::WeightsSigner;
use keyest_proto::wire::{TrajectoryChunk, WeightsMessage};
use keyest_proto::{frame, privileged};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Metrics rows printed between two headers.
const HEADER_EVERY: usize = 25;

/// The service's settings (a TOML file, flags and `KEYEST_*` environment variables).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    /// Run name: the `<run>` of every key, and `runs/<run>/` on disk.
    pub run: String,
    pub net: NetConfig,
    /// The training run (its own file, `--train-config`; written to `runs/<run>/train.toml`).
    #[serde(skip)]
    pub train: TrainConfig,
    /// Chunks older than this many versions are dropped (docs/cluster.md).
    pub max_policy_lag: u64,
    pub runs_dir: PathBuf,
    /// Continue from `runs/<run>/checkpoints/latest`.
    pub resume: bool,
    /// Policy period of the workers' simulator (episode lengths in metrics), s.
    pub policy_dt_s: f64,
    /// Chunks waiting to be validated before the queue drops (each is a few MB).
    pub queue_chunks: usize,
    /// Chunks of one worker waiting in that queue at most: beyond, its chunks are dropped
    /// (`flood`), so one peer sending as fast as it can cannot fill the queue the others need
    /// (an honest worker has one or two in flight).
    pub max_queued_per_worker: usize,
    /// Workers the learner keeps books on at most; chunks from further ids are counted
    /// unattributed (`too_many_workers`), so invented ids cannot grow its memory.
    pub max_workers: usize,
    /// Stop after this many minutes (0: no limit).
    pub minutes: f64,
    /// Without a chunk for this long the learner says so, naming the workers it last saw
    /// (0: never), s.
    pub silence_warn_s: f64,
    /// The workers' simulator config (TOML): the control constants every weights version
    /// carries come from it (default: the built-in config).
    pub sim_config: Option<PathBuf>,
    /// The learner's Ed25519 key (`*.key` of `keyest keygen`): every weights version is
    /// signed with it. Without one the weights go out unsigned, and receivers that trust
    /// keys refuse them.
    pub signing_key: Option<PathBuf>,
    /// Threads of the learner's own pool (PPO's matrix products; 0: one per core). Roles
    /// sharing a machine each get their own pool, so none queues behind another's work.
    pub threads: usize,
    /// Where the networks and the update run.
    pub device: crate::config::ComputeDevice,
    /// Serve the metrics live to Foxglove (WebSocket) at this address.
    pub foxglove: Option<keyest_record::LiveAddr>,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            run: "local".into(),
            net: NetConfig {
                listen: vec![keyest_net::DEFAULT_LEARNER_ENDPOINT.into()],
                connect: vec![],
                zenoh_config: None,
                mode: keyest_net::Mode::Peer,
            },
            train: TrainConfig::preset(crate::Preset::Cpu, keyest_policy::Variant::Key2),
            max_policy_lag: 1,
            runs_dir: "runs".into(),
            resume: false,
            policy_dt_s: 0.01,
            queue_chunks: 64,
            max_queued_per_worker: 8,
            max_workers: 256,
            minutes: 0.0,
            silence_warn_s: 30.0,
            sim_config: None,
            signing_key: None,
            threads: 0,
            device: Default::default(),
            foxglove: None,
        }
    }
}

/// One worker as the learner sees it.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WorkerStats {
    /// Liveliness token present now.
    pub alive: bool,
    pub joins: u64,
    pub leaves: u64,
    pub chunks_accepted: u64,
    pub samples_accepted: u64,
    /// Mean of (learner version − chunk version) over accepted chunks.
    pub mean_policy_lag: f64,
    /// Accepted samples per second since the worker's first accepted chunk.
    pub samples_per_s: f64,
    pub last_sequence: Option<u64>,
    /// Encoded bytes of the accepted chunks.
    pub bytes_accepted: u64,
    /// Dropped chunks by reason.
    pub dropped: BTreeMap<String, u64>,
    #[serde(skip)]
    first_accepted: Option<Instant>,
    #[serde(skip)]
    lag_sum: u64,
}

/// What the live queries answer.
#[derive(Debug, Default, Serialize)]
pub struct Live {
    pub run: String,
    pub learner_session: u64,
    pub policy_version: u64,
    pub history: Vec<IterationMetrics>,
    pub workers: BTreeMap<String, WorkerStats>,
    /// Messages refused before a worker could be named (bad key), by reason.
    pub dropped_unattributed: BTreeMap<String, u64>,
    pub pending_samples: usize,
    #[serde(skip)]
    max_workers: usize,
}

impl Live {
    fn drop_chunk(&mut self, worker: &str, reason: &str) {
        if !self.workers.contains_key(worker) && self.workers.len() >= self.max_workers {
            *self
                .dropped_unattributed
                .entry("too_many_workers".into())
                .or_default() += 1;
            return;
        }
        *self
            .workers
            .entry(worker.to_string())
            .or_default()
            .dropped
            .entry(reason.to_string())
            .or_default() += 1;
    }

    /// The JSON of one query item, or `None` for an unknown one.
    pub fn item(&self, item: &str) -> Option<serde_json::Value> {
        use serde_json::json;
        Some(match item {
            "latest" => json!({
                "run": self.run,
                "policy_version": self.policy_version,
                "metrics": self.history.last(),
            }),
            "history" => serde_json::to_value(&self.history).ok()?,
            "workers" => serde_json::to_value(&self.workers).ok()?,
            "dropped" => {
                let by_worker: BTreeMap<_, _> = self
                    .workers
                    .iter()
                    .filter(|(_, w)| !w.dropped.is_empty())
                    .map(|(id, w)| (id.clone(), w.dropped.clone()))
                    .collect();
                json!({"by_worker": by_worker, "unattributed": self.dropped_unattributed})
            }
            _ => return None,
        })
    }
}

/// Items served under `keyest/<run>/metrics/`.
pub const METRICS_ITEMS: [&str; 4] = ["latest", "history", "workers", "dropped"];

struct Incoming {
    worker: String,
    bytes: Vec<u8>,
}

/// One chunk of `worker` left the queue.
fn dequeued(queued: &Mutex<std::collections::HashMap<String, usize>>, worker: &str) {
    let mut q = queued.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(n) = q.get_mut(worker) {
        *n = n.saturating_sub(1);
    }
}

/// A fresh session id (time and pid: distinct across restarts).
fn new_session_id() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    keyest_sim::vec_env::seed_for(t, std::process::id() as usize)
}

/// Summary of a finished service run.
#[derive(Debug, Clone)]
pub struct ServiceSummary {
    pub iterations: usize,
    pub policy_version: u64,
    pub run_dir: PathBuf,
}

/// Runs the learner until `train.iterations`, the time budget, or `stop`, on a thread pool of
/// `cfg.threads`.
pub fn run(cfg: ServiceConfig, stop: &AtomicBool) -> Result<ServiceSummary> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads)
        .thread_name(|i| format!("learner-{i}"))
        .build()?
        .install(|| serve(cfg, stop))
}

/// The service's loop: take a chunk, admit it, and once a batch is full train, publish and
/// persist one iteration.
fn serve(cfg: ServiceConfig, stop: &AtomicBool) -> Result<ServiceSummary> {
    let mut learner = Learner::start(cfg)?;
    let mut links = Links::declare(&learner)?;
    learner.publish(&links)?;
    links.announce(&learner.cfg.run)?;
    let started = Instant::now();
    while learner.iteration < learner.cfg.train.iterations && !stop.load(Ordering::Relaxed) {
        let minutes = learner.cfg.minutes;
        if minutes > 0.0 && started.elapsed().as_secs_f64() > minutes * 60.0 {
            tracing::info!("learner: wall-time budget reached");
            break;
        }
        let msg = match links.next_chunk(&learner) {
            Next::Chunk(m) => m,
            Next::Quiet => continue,
            Next::Closed => break,
        };
        if !learner.admit(msg) {
            continue;
        }
        let m = learner.train_iteration()?;
        learner.publish(&links)?;
        learner.persist(&links, m)?;
        links.wait_afresh();
    }
    learner.finish()
}

/// The learner's state: the model and optimizer, the normalizers, the behaviour statistics of
/// the versions still accepted, the chunks of the iteration being assembled, and the run's
/// files.
struct Learner {
    cfg: ServiceConfig,
    session_id: u64,
    ppo: Ppo,
    frame_norm: RunningNorm,
    privileged_norm: RunningNorm,
    iteration: usize,
    first_iteration: usize,
    checkpointed_at: Option<usize>,
    /// Normalizers each accepted version acted with, by version.
    behaviour: BTreeMap<u64, (RunningNorm, RunningNorm)>,
    pending: Vec<TrajectoryChunk>,
    pending_samples: usize,
    recent: VecDeque<EpisodeEnd>,
    /// The episodes that ended in the chunks of the iteration being assembled.
    ended: Vec<EndedEpisode>,
    /// Where the curricula stand; their scales go out with every weights version.
    curricula: Curricula,
    rng: Pcg64,
    /// The batch the update trains on, its buffers kept from one iteration to the next.
    batch: Rollout,
    collect_started: Instant,
    control: ControlConstants,
    signer: Option<WeightsSigner>,
    live: Arc<Mutex<Live>>,
    run_dir: RunDir,
    recorder: keyest_record::Recording,
    jsonl: std::fs::File,
    events: keyest_record::tensorboard::EventWriter,
    warn: RateLimitedLog,
}

/// What `keyest learner` refuses to start with.
fn check_service_config(cfg: &ServiceConfig) -> Result<()> {
    keys::check_chunk("run name", &cfg.run).map_err(anyhow::Error::msg)?;
    cfg.train.validate()?;
    Ok(())
}

/// The weights-signing key, if configured (saying which, or that weights go out unsigned).
fn load_signer(path: Option<&std::path::Path>) -> Result<Option<WeightsSigner>> {
    match path {
        Some(p) => {
            let k = WeightsSigner::load(p)?;
            tracing::info!("learner: weights signed by {}", k.public_hex());
            Ok(Some(k))
        }
        None => {
            tracing::warn!(
                "learner: no signing_key: weights go out unsigned, and workers and robot agents \
                 refuse them unless started with --allow-unsigned-weights"
            );
            Ok(None)
        }
    }
}

/// The networks and their optimizer, the normalizers, the iteration reached and the metrics
/// history: fresh, or from the run's latest checkpoint.
struct Model {
    ppo: Ppo,
    frame_norm: RunningNorm,
    privileged_norm: RunningNorm,
    iteration: usize,
    history: Vec<IterationMetrics>,
    curricula: Curricula,
}

impl Model {
    fn build_or_resume(cfg: &ServiceConfig, run_dir: &RunDir) -> Result<Self> {
        let train = &cfg.train;
        let device = crate::ppo::device(cfg.device)?;
        let model = ActorCritic::new(train.variant, train.network.clone(), train.seed, &device)?;
        let mut m = Model {
            ppo: Ppo::new(model, train.ppo.clone())?,
            frame_norm: RunningNorm::new(frame::DIM),
            privileged_norm: RunningNorm::new(privileged::DIM),
            iteration: 0,
            history: Vec::new(),
            curricula: Curricula::start(&train.randomization_curriculum, &train.command_curriculum),
        };
        if cfg.resume {
            let ck_dir = run_dir.checkpoints();
            let ck = Checkpoint::load(&ck_dir, &device, train.variant, &train.network)
                .context("resuming (start without --resume for a fresh run)")?;
            ck.restore_optimization(&mut m.ppo)?;
            m.frame_norm = ck.weights.frame_norm.clone();
            m.privileged_norm = ck.weights.privileged_norm.clone();
            m.iteration = ck.iteration;
            m.history = ck.metrics;
            m.curricula = Curricula {
                randomization: ck.randomization,
                commands: ck.commands,
            };
            tracing::info!(
                "learner: resumed {} at iteration {}",
                ck_dir.display(),
                m.iteration
            );
        }
        Ok(m)
    }
}

impl Learner {
    /// Checks the config, writes the run's files, builds (or resumes) the model.
    fn start(cfg: ServiceConfig) -> Result<Self> {
        check_service_config(&cfg)?;
        let train = &cfg.train;
        let run_dir = RunDir::create(cfg.runs_dir.join(&cfg.run))?;
        run_dir.write_config(
            "learner.toml",
            &toml::to_string(&cfg).context("serializing the config")?,
        )?;
        run_dir.write_config("train.toml", &train.to_toml())?;
        let Model {
            ppo,
            frame_norm,
            privileged_norm,
            iteration,
            history,
            curricula,
        } = Model::build_or_resume(&cfg, &run_dir)?;
        let session_id = new_session_id();
        let live = Arc::new(Mutex::new(Live {
            run: cfg.run.clone(),
            learner_session: session_id,
            policy_version: iteration as u64,
            history,
            max_workers: cfg.max_workers,
            ..Default::default()
        }));
        let live_view = match &cfg.foxglove {
            Some(addr) => Some(keyest_record::Live::serve(
                addr,
                &format!("keyest learner {}", cfg.run),
            )?),
            None => None,
        };
        let metrics_mcap = run_dir.metrics_mcap(cfg.resume.then_some(iteration));
        let recorder = keyest_record::Recording::create(
            keyest_record::Sinks {
                mcap: Some(&metrics_mcap),
                live: live_view.as_ref(),
            },
            &[keyest_record::ChannelSpec::json(
                "/metrics",
                "keyest.IterationMetrics",
                &IterationMetrics::json_schema(),
            )],
        )?;
        let jsonl = run_dir.metrics_log(iteration)?;
        let events = run_dir.tensorboard(iteration)?;
        let control =
            keyest_sim::config::SimConfig::from_file_or_default(cfg.sim_config.as_deref())?
                .control_constants();
        let signer = load_signer(cfg.signing_key.as_deref())?;
        let mut behaviour = BTreeMap::new();
        behaviour.insert(
            iteration as u64,
            (frame_norm.clone(), privileged_norm.clone()),
        );
        let rng = Pcg64::seed_from_u64(keyest_sim::vec_env::seed_for(train.seed, iteration));
        tracing::info!(
            "learner: run {} session {session_id:016x}, {} {} parameters, {} samples per \
             iteration",
            cfg.run,
            train.variant,
            ppo.model.num_parameters(),
            train.batch_size()
        );
        Ok(Self {
            session_id,
            ppo,
            frame_norm,
            privileged_norm,
            first_iteration: iteration,
            // A resumed run starts on its checkpoint.
            checkpointed_at: cfg.resume.then_some(iteration),
            iteration,
            behaviour,
            pending: Vec::new(),
            pending_samples: 0,
            recent: VecDeque::new(),
            ended: Vec::new(),
            curricula,
            rng,
            batch: Rollout::default(),
            collect_started: Instant::now(),
            control,
            signer,
            live,
            run_dir,
            recorder,
            jsonl,
            events,
            warn: RateLimitedLog::new(Duration::from_secs(5)),
            cfg,
        })
    }

    fn version(&self) -> u64 {
        self.iteration as u64
    }

    fn lock_live(&self) -> std::sync::MutexGuard<'_, Live> {
        self.live.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Validates one chunk and adds it to the iteration being assembled; a refused chunk is
    /// counted by reason. True once the batch is full.
    fn admit(&mut self, msg: Incoming) -> bool {
        let has_behaviour = |v: u64| self.behaviour.contains_key(&v);
        let state = LearnerState {
            session_id: self.session_id,
            version: self.version(),
            max_policy_lag: self.cfg.max_policy_lag,
            has_behaviour: &has_behaviour,
            reward_terms: keyest_sim::rewards::TERM_NAMES.len(),
        };
        let chunk = match admission::admit(&msg.worker, &msg.bytes, &state) {
            Ok(c) => c,
            Err(reason) => {
                if let DropReason::Decode(e) = &reason {
                    self.warn
                        .warn(|| format!("chunk from {} refused: {e}", msg.worker));
                }
                self.lock_live().drop_chunk(&msg.worker, reason.as_str());
                return false;
            }
        };
        self.pending_samples += chunk.samples();
        {
            let (version, pending_samples) = (self.version(), self.pending_samples);
            let mut l = self.lock_live();
            let w = l.workers.entry(msg.worker.clone()).or_default();
            let first = *w.first_accepted.get_or_insert_with(Instant::now);
            w.chunks_accepted += 1;
            w.samples_accepted += chunk.samples() as u64;
            w.lag_sum += version - chunk.policy_version;
            w.mean_policy_lag = w.lag_sum as f64 / w.chunks_accepted as f64;
            w.samples_per_s = w.samples_accepted as f64 / first.elapsed().as_secs_f64().max(1e-3);
            w.last_sequence = Some(chunk.sequence);
            w.bytes_accepted += msg.bytes.len() as u64;
            l.pending_samples = pending_samples;
        }
        for e in &chunk.episodes {
            self.ended.push(EndedEpisode {
                length_s: f64::from(e.length_steps) * self.cfg.policy_dt_s,
                rms_error_m_s: f64::from(e.rms_lin_vel_error_m_s),
                randomization_scale: e.randomization_scale,
                command_scale: e.command_scale,
            });
            self.recent.push_back(ingest::episode_end(e));
            while self.recent.len() > EPISODE_WINDOW {
                self.recent.pop_front();
            }
        }
        self.pending.push(chunk);
        self.pending_samples >= self.cfg.train.batch_size()
    }

    /// One PPO iteration over the pending chunks (each rebuilt with the normalizers its
    /// version acted with), then the normalizers take the new data.
    fn train_iteration(&mut self) -> Result<IterationMetrics> {
        // The wait for this batch, from the end of the last update (chunks that arrived
        // while it ran cost nothing): with the update's own time, the iteration's period.
        let collect_s = self.collect_started.elapsed().as_secs_f64();
        let t_learn = Instant::now();
        self.batch.clear();
        // (KL(behaviour ‖ the update's start) summed, rows) of chunks acted by this version and
        // by older ones.
        let mut by_lag = [(0.0, 0usize); 2];
        let version = self.version();
        for c in &self.pending {
            let (fnorm, pnorm) = &self.behaviour[&c.policy_version];
            let current = c.policy_version == version;
            let rows = self.batch.len();
            let kl = ingest::append_chunk(
                &mut self.batch,
                c,
                &self.ppo.model,
                current,
                fnorm,
                pnorm,
                &self.cfg.train.ppo,
            )?;
            let slot = &mut by_lag[usize::from(!current)];
            slot.0 += kl;
            slot.1 += self.batch.len() - rows;
        }
        let ingest_s = t_learn.elapsed().as_secs_f64();
        let mean = |(kl, rows): (f64, usize)| (rows > 0).then(|| kl / rows as f64);
        tracing::debug!(
            current_version = ?mean(by_lag[0]),
            older_versions = ?mean(by_lag[1]),
            "KL(behaviour ‖ the version the update starts from)"
        );
        for c in self.pending.drain(..) {
            let n = c.num_envs;
            self.frame_norm.update(&c.frames[n * frame::DIM..]);
            self.privileged_norm
                .update(&c.privileged[n * privileged::DIM..]);
        }
        // The row records the scales the batch was collected under; the raised ones go out
        // with this iteration's weights.
        let scales = self.curricula.scales();
        let train = &self.cfg.train;
        self.curricula.observe(
            &train.randomization_curriculum,
            &train.command_curriculum,
            &self.ended,
        );
        self.ppo.set_frame_norm(&self.frame_norm);
        let stats = self.ppo.update(&self.batch, &mut self.rng)?;
        self.iteration += 1;
        let version = self.version();
        self.behaviour.insert(
            version,
            (self.frame_norm.clone(), self.privileged_norm.clone()),
        );
        let lag = self.cfg.max_policy_lag;
        self.behaviour.retain(|v, _| version - v <= lag);
        let levels: Vec<usize> = self.recent.iter().map(|e| e.terrain_level).collect();
        let mut m = IterationMetrics::new(IterationInputs {
            iteration: self.iteration,
            episodes: self.ended.len(),
            recent: self.recent.make_contiguous(),
            policy_dt_s: self.cfg.policy_dt_s,
            terrain_levels: &levels,
            stats,
            samples: self.batch.len(),
            learning_epochs: self.cfg.train.ppo.learning_epochs,
            collect_s,
            learn_s: t_learn.elapsed().as_secs_f64(),
        });
        m.randomization_scale = f64::from(scales.randomization);
        m.command_scale = f64::from(scales.commands);
        m.behaviour_kl = Some((by_lag[0].0 + by_lag[1].0) / self.batch.len().max(1) as f64);
        m.ingest_s = Some(ingest_s);
        self.ended.clear();
        self.pending_samples = 0;
        self.collect_started = Instant::now();
        Ok(m)
    }

    fn weights(&self) -> PolicyWeights {
        weights_of(
            &self.ppo,
            &self.frame_norm,
            &self.privileged_norm,
            self.version(),
            &self.control,
        )
    }

    /// Broadcasts the current version (signed when a key is set), caches it for late
    /// joiners and writes it as the run's `policy.safetensors`.
    fn publish(&self, links: &Links) -> Result<()> {
        let w = self.weights();
        let mut msg = WeightsMessage::new(
            self.session_id,
            self.version(),
            self.cfg.train.variant.name(),
            w.to_bytes()?,
        );
        msg.curriculum = self.curricula.scales();
        if let Some(k) = &self.signer {
            k.sign(&mut msg);
        }
        let bytes = Arc::new(msg.encode());
        *links
            .latest_weights
            .lock()
            .unwrap_or_else(|p| p.into_inner()) = Some(bytes.clone());
        links
            .weights_pub
            .put(bytes.as_slice())
            .wait()
            .map_err(zenoh_error)?;
        w.save(&self.run_dir.weights())?;
        Ok(())
    }

    /// An iteration's metrics to the stream, `metrics.jsonl`, the MCAP, the terminal and the
    /// live history; a checkpoint every `checkpoint_every`.
    fn persist(&mut self, links: &Links, m: IterationMetrics) -> Result<()> {
        let json = serde_json::to_string(&m)?;
        use std::io::Write;
        writeln!(self.jsonl, "{json}")?;
        crate::metrics::write_scalars(&mut self.events, &m)?;
        self.recorder.write_json_bytes(
            "/metrics",
            keyest_proto::wire::unix_ns(),
            json.as_bytes(),
        )?;
        let _ = links.metrics_pub.put(json).wait();
        self.recorder.flush()?;
        if (self.iteration - self.first_iteration - 1).is_multiple_of(HEADER_EVERY) {
            println!("{}", IterationMetrics::header());
        }
        println!("{}", m.row());
        let (version, every) = (self.version(), self.cfg.train.checkpoint_every);
        let history_for_ck = {
            let mut l = self.lock_live();
            l.history.push(m);
            l.policy_version = version;
            l.pending_samples = 0;
            self.iteration
                .is_multiple_of(every)
                .then(|| l.history.clone())
        };
        if let Some(metrics) = history_for_ck {
            self.checkpoint(metrics)?;
        }
        Ok(())
    }

    fn checkpoint(&mut self, metrics: Vec<IterationMetrics>) -> Result<()> {
        self.checkpointed_at = Some(self.iteration);
        save_checkpoint(
            &self.run_dir.checkpoints(),
            self.weights(),
            &self.ppo,
            &self.cfg.train,
            &self.curricula,
            metrics,
        )
    }

    /// Logs what was accepted, checkpoints a stop between checkpoints, closes the MCAP.
    fn finish(mut self) -> Result<ServiceSummary> {
        let (metrics, bytes, samples) = {
            let l = self.lock_live();
            let bytes: u64 = l.workers.values().map(|w| w.bytes_accepted).sum();
            let samples: u64 = l.workers.values().map(|w| w.samples_accepted).sum();
            (l.history.clone(), bytes, samples)
        };
        if samples > 0 {
            tracing::info!(
                "learner: accepted {samples} samples in {bytes} bytes of chunks \
                 ({:.0} bytes per sample)",
                bytes as f64 / samples as f64
            );
        }
        if self.checkpointed_at != Some(self.iteration) {
            self.checkpoint(metrics)?;
        }
        let policy_version = self.version();
        self.recorder.finish()?;
        Ok(ServiceSummary {
            iterations: self.iteration,
            policy_version,
            run_dir: self.run_dir.path().to_path_buf(),
        })
    }
}

fn zenoh_error(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// What waiting for a chunk gave.
enum Next {
    Chunk(Incoming),
    /// Nothing within 100 ms.
    Quiet,
    /// The intake is gone (the session closed).
    Closed,
}

/// The service's Zenoh side: chunk intake, worker membership, weights broadcast and cache,
/// metrics stream and queries. Dropping it undeclares everything.
struct Links {
    session: zenoh::Session,
    rx: Receiver<Incoming>,
    /// Chunks of each worker in the queue now (taken off as the loop validates them).
    queued: Arc<Mutex<std::collections::HashMap<String, usize>>>,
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
    fn declare(learner: &Learner) -> Result<Self> {
        let cfg = &learner.cfg;
        let session = keyest_net::open(&cfg.net)?;
        let (tx, rx) = sync_channel(cfg.queue_chunks);
        let queued: Arc<Mutex<std::collections::HashMap<String, usize>>> = Arc::default();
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

    /// The learner's liveliness token, declared last: whoever sees it finds the weights
    /// cache answering.
    fn announce(&mut self, run: &str) -> Result<()> {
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
    fn wait_afresh(&mut self) {
        self.last_chunk = Instant::now();
    }

    /// The next queued chunk within 100 ms; warns (rate-limited) when none came for
    /// `silence_warn_s`, naming the workers seen.
    fn next_chunk(&mut self, learner: &Learner) -> Next {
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
    queued: &Arc<Mutex<std::collections::HashMap<String, usize>>>,
    tx: SyncSender<Incoming>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let traj_prefix = format!("keyest/{}/traj/", cfg.run);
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
    let worker_prefix = format!("keyest/{run}/status/worker/");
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

/// The policy as a weights file: the model, the normalizers and how to drive it.
fn weights_of(
    ppo: &Ppo,
    frame_norm: &RunningNorm,
    privileged_norm: &RunningNorm,
    version: u64,
    control: &ControlConstants,
) -> PolicyWeights {
    PolicyWeights {
        model: ppo.model.clone(),
        frame_norm: frame_norm.clone(),
        privileged_norm: privileged_norm.clone(),
        policy_version: version,
        control: Some(control.clone()),
    }
}

fn save_checkpoint(
    dir: &std::path::Path,
    weights: PolicyWeights,
    ppo: &Ppo,
    train: &TrainConfig,
    curricula: &Curricula,
    metrics: Vec<IterationMetrics>,
) -> Result<()> {
    let iteration = weights.policy_version as usize;
    let (first_moment, second_moment) = ppo.optimizer.moments()?;
    let ck = Checkpoint {
        weights,
        first_moment,
        second_moment,
        adam_step: ppo.optimizer.step,
        learning_rate: ppo.learning_rate,
        iteration,
        // Terrain levels live in the workers' envs (docs/cluster.md, "Curricula").
        terrain_levels: Vec::new(),
        randomization: curricula.randomization.clone(),
        commands: curricula.commands.clone(),
        seed: train.seed,
        reward_scale: train.ppo.reward_scale,
        metrics,
    };
    checkpoint::save(dir, &ck)?;
    Ok(())
}
