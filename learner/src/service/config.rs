//! The learner service's settings: one TOML file, the flags and `KEYEST_*` variables that
//! override it (`keyest learner`, `keyest up`).

use crate::config::TrainConfig;
use keyest_net::NetConfig;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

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
