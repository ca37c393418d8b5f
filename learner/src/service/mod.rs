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

mod config;
mod links;
mod live;

pub use config::ServiceConfig;
pub use live::{Live, WorkerStats, METRICS_ITEMS};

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
use keyest_net::RateLimitedLog;
use keyest_policy::{ActorCritic, PolicyWeights, RunningNorm};
use keyest_proto::control::ControlConstants;
use keyest_proto::keys;
use keyest_proto::sign::WeightsSigner;
use keyest_proto::wire::{TrajectoryChunk, WeightsMessage};
use keyest_proto::{frame, privileged};
use links::{Incoming, Links, Next};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Metrics rows printed between two headers.
const HEADER_EVERY: usize = 25;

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
        links.broadcast_weights(Arc::new(msg.encode()))?;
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
        links.publish_metrics(json);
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
