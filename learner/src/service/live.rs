//! What the learner knows of its workers and iterations, as the live metrics queries answer
//! it (`keyest/<run>/metrics/<item>`): the history, each worker's books, the drops by reason.

use crate::metrics::IterationMetrics;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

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
    pub(super) first_accepted: Option<Instant>,
    #[serde(skip)]
    pub(super) lag_sum: u64,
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
    pub(super) max_workers: usize,
}

impl Live {
    pub(super) fn drop_chunk(&mut self, worker: &str, reason: &str) {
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
