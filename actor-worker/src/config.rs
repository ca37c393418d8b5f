//! The worker's settings: a TOML file, then flags, then `KEYEST_*` environment variables (as a
//! container sets them), each overriding the one before.

use keyest_net::NetConfig;
use keyest_sim::config::{SimConfig, TerrainKind};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorkerConfig {
    /// Run name (the `<run>` of every key).
    pub run: String,
    /// This worker's id (a key chunk: `[A-Za-z0-9_-]`).
    pub worker_id: String,
    pub net: NetConfig,
    /// Parallel environments (64 envs × 48 steps is the CPU preset's iteration).
    pub num_envs: usize,
    /// Policy steps per env per chunk (lab: 48, the trainer's steps per iteration).
    pub steps_per_chunk: usize,
    /// Chunks collected per weights version before waiting for the next one (0: never wait).
    /// 1 keeps the workers in step with the learner: no chunk goes stale while it trains.
    pub chunks_per_version: usize,
    /// Longest wait for the next version, from the last chunk out, before collecting anyway
    /// (a learner short of samples, e.g. after a worker died, gets them), s; twice the
    /// learner's last seen turnaround when that is longer (a large batch's update).
    pub weights_wait_s: f64,
    /// Seed of the envs and the action noise.
    pub seed: u64,
    /// Simulator config (TOML); keyest-sim's defaults when absent.
    pub sim_config: Option<PathBuf>,
    /// Overrides the simulator config's ground (`flat`, `curriculum`, ...).
    pub terrain: Option<TerrainKind>,
    /// Public keys (`*.pub` of `keyest keygen`) whose weights this worker accepts. A worker
    /// trains on what it runs, so without one it refuses to start unless
    /// `allow_unsigned_weights` is set.
    pub trusted_keys: Vec<PathBuf>,
    /// Run weights nobody signed (no `trusted_keys`): any peer that can put on the weights key
    /// then decides what this worker runs and what the learner trains on. Off by default.
    pub allow_unsigned_weights: bool,
    /// Threads of the worker's own pool (env steps and rollout inference; 0: one per core).
    /// Roles sharing a machine each get their own pool, so none queues behind another's work.
    pub threads: usize,
}

impl Default for WorkerConfig {
    fn default() -> Self {
        Self {
            run: "local".into(),
            worker_id: "worker-0".into(),
            net: NetConfig {
                listen: vec![],
                connect: vec![keyest_net::DEFAULT_LEARNER_ENDPOINT.into()],
                zenoh_config: None,
                mode: keyest_net::Mode::Peer,
            },
            num_envs: 32,
            steps_per_chunk: 48,
            chunks_per_version: 1,
            weights_wait_s: 5.0,
            seed: 1,
            sim_config: None,
            terrain: None,
            trusted_keys: Vec::new(),
            allow_unsigned_weights: false,
            threads: 0,
        }
    }
}

impl WorkerConfig {
    pub fn from_file(path: &std::path::Path) -> Result<Self, keyest_config::ConfigError> {
        keyest_config::read_toml(path)
    }

    pub fn validate(&self) -> Result<(), String> {
        keyest_proto::keys::check_chunk("run name", &self.run)?;
        keyest_proto::keys::check_chunk("worker id", &self.worker_id)?;
        let w = keyest_proto::wire::MAX_CHUNK_ENVS;
        if self.num_envs == 0 || self.num_envs > w {
            return Err(format!("num_envs = {} must be in 1..={w}", self.num_envs));
        }
        let s = keyest_proto::wire::MAX_CHUNK_STEPS;
        if self.steps_per_chunk == 0 || self.steps_per_chunk > s {
            return Err(format!(
                "steps_per_chunk = {} must be in 1..={s}",
                self.steps_per_chunk
            ));
        }
        let m = keyest_proto::wire::MAX_CHUNK_SAMPLES;
        if self.num_envs * self.steps_per_chunk > m {
            return Err(format!(
                "num_envs × steps_per_chunk = {} exceeds a chunk's {m} samples",
                self.num_envs * self.steps_per_chunk
            ));
        }
        if !(self.weights_wait_s.is_finite() && self.weights_wait_s >= 0.0) {
            return Err(format!(
                "weights_wait_s = {} must be ≥ 0",
                self.weights_wait_s
            ));
        }
        Ok(())
    }

    /// The simulator config this worker runs.
    pub fn sim_config(&self) -> anyhow::Result<SimConfig> {
        let mut sim = SimConfig::from_file_or_default(self.sim_config.as_deref())?;
        if let Some(kind) = self.terrain {
            sim.terrain.kind = kind;
        }
        sim.validate()?;
        Ok(sim)
    }
}
