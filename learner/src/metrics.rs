//! Per-iteration metrics: what a person watching training wants to see, kept in memory (for
//! the cluster's live queries later), printed as a table row and appended to `metrics.jsonl`.

use crate::env::EpisodeEnd;
use crate::ppo::UpdateStats;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct IterationMetrics {
    pub iteration: usize,
    /// Episodes that ended during this iteration.
    pub episodes: usize,
    /// Means over the last `EPISODE_WINDOW` finished episodes.
    pub mean_return: f64,
    /// Mean return of the last [`FINAL_EPISODES`] finished episodes (the paper's r̄_final when
    /// read at the last iteration).
    #[serde(default)]
    pub mean_return_last10: f64,
    pub mean_episode_length_s: f64,
    /// Fraction of those episodes that timed out rather than failed.
    pub timeout_fraction: f64,
    /// Fraction of those episodes by end reason (fall, forbidden_contact, time_out, ...).
    #[serde(default)]
    pub end_reasons: Vec<(String, f64)>,
    pub rms_lin_vel_error_m_s: f64,
    /// Per-term mean episode sums.
    pub reward_terms: Vec<(String, f64)>,
    pub mean_terrain_level: f64,
    /// Fraction of the randomization ranges the iteration's resets sampled (1 without a
    /// curriculum and in older logs).
    #[serde(default = "full_scale")]
    pub randomization_scale: f64,
    /// Fraction of the command ranges sampled (1 without a curriculum and in older logs).
    #[serde(default = "full_scale")]
    pub command_scale: f64,
    /// RMS error of each estimate, physical units (m/s, m).
    pub estimate_rms: Vec<(String, f64)>,
    pub update: UpdateStats,
    pub collection_samples_per_s: f64,
    pub learning_samples_per_s: f64,
    pub wall_time_s: f64,
    /// KL(behaviour ‖ the version the update started from), mean over the batch's rows: how far
    /// the policy that acted was from the one being trained (the cluster's lag; none in
    /// `keyest train`, where they are one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub behaviour_kl: Option<f64>,
    /// Seconds of the update's time spent turning the batch's chunks into rows (histories,
    /// values, GAE) before PPO runs; the cluster's learner only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ingest_s: Option<f64>,
}

fn full_scale() -> f64 {
    1.0
}

impl IterationMetrics {
    /// The iteration's scalars under TensorBoard tags (`group/name`, units in the name), in
    /// the units of `metrics.jsonl`: episode statistics, tracking, each reward term, each
    /// estimate's error, the update, throughput and the curricula.
    pub fn scalars(&self) -> Vec<(String, f64)> {
        let u = &self.update;
        let mut s: Vec<(String, f64)> = [
            ("episode/mean_return", self.mean_return),
            ("episode/mean_return_last10", self.mean_return_last10),
            ("episode/length_s", self.mean_episode_length_s),
            ("episode/timeout_fraction", self.timeout_fraction),
            ("episode/ended", self.episodes as f64),
            ("tracking/rms_lin_vel_error_m_s", self.rms_lin_vel_error_m_s),
            ("update/surrogate", u.surrogate),
            ("update/value_loss", u.value),
            ("update/entropy", u.entropy),
            ("update/reconstruction", u.reconstruction),
            ("update/vae_kl_nats", u.vae_kl),
            ("update/approx_kl", u.approx_kl),
            ("update/learning_rate", u.learning_rate),
            ("update/mean_learning_rate", u.mean_learning_rate),
            ("update/grad_norm", u.grad_norm),
            ("update/action_std", u.action_std),
            (
                "throughput/collection_samples_per_s",
                self.collection_samples_per_s,
            ),
            (
                "throughput/learning_samples_per_s",
                self.learning_samples_per_s,
            ),
            ("curriculum/randomization_scale", self.randomization_scale),
            ("curriculum/command_scale", self.command_scale),
            ("curriculum/mean_terrain_level", self.mean_terrain_level),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        s.extend(
            self.behaviour_kl
                .map(|v| ("update/behaviour_kl".to_string(), v)),
        );
        s.extend(
            self.ingest_s
                .map(|v| ("throughput/ingest_s".to_string(), v)),
        );
        s.extend(
            self.reward_terms
                .iter()
                .map(|(k, v)| (format!("reward/{k}"), *v)),
        );
        s.extend(
            self.estimate_rms
                .iter()
                .map(|(k, v)| (format!("estimate_rms/{k}"), *v)),
        );
        s.extend(
            u.estimation_mse
                .iter()
                .map(|(k, v)| (format!("update/estimation_mse_{k}"), *v)),
        );
        s.extend(
            self.end_reasons
                .iter()
                .map(|(k, v)| (format!("episode/end_{k}"), *v)),
        );
        s
    }
}

/// One iteration's scalars into a TensorBoard event file, stepped by the iteration.
pub fn write_scalars(
    w: &mut keyest_record::tensorboard::EventWriter,
    m: &IterationMetrics,
) -> std::io::Result<()> {
    let s = m.scalars();
    let pairs: Vec<(&str, f32)> = s.iter().map(|(k, v)| (k.as_str(), *v as f32)).collect();
    w.add_scalars(m.iteration as i64, &pairs)
}

/// Episodes averaged in the running means.
pub const EPISODE_WINDOW: usize = 100;
/// Episodes averaged in the final reward level (paper section III-D: the last 10).
pub const FINAL_EPISODES: usize = 10;

/// Fractions of `recent` by end reason, most frequent first.
pub fn end_reasons(recent: &[EpisodeEnd]) -> Vec<(String, f64)> {
    let mut counts: Vec<(String, f64)> = Vec::new();
    for e in recent {
        match counts.iter_mut().find(|(r, _)| *r == e.end_reason) {
            Some(c) => c.1 += 1.0,
            None => counts.push((e.end_reason.clone(), 1.0)),
        }
    }
    let n = recent.len().max(1) as f64;
    counts.iter_mut().for_each(|c| c.1 /= n);
    counts.sort_by(|a, b| b.1.total_cmp(&a.1));
    counts
}

/// Running statistics over recent episodes.
pub fn summarize(
    recent: &[EpisodeEnd],
    policy_dt_s: f64,
) -> (f64, f64, f64, f64, Vec<(String, f64)>) {
    if recent.is_empty() {
        return (0.0, 0.0, 0.0, 0.0, Vec::new());
    }
    let n = recent.len() as f64;
    let mean = |f: &dyn Fn(&EpisodeEnd) -> f64| recent.iter().map(f).sum::<f64>() / n;
    let terms = recent[0]
        .term_sums
        .iter()
        .enumerate()
        .map(|(k, (name, _))| {
            (
                name.clone(),
                mean(&|e: &EpisodeEnd| e.term_sums.get(k).map(|t| t.1 as f64).unwrap_or(0.0)),
            )
        })
        .collect();
    (
        mean(&|e| e.return_sum as f64),
        mean(&|e| e.length_steps as f64 * policy_dt_s),
        mean(&|e| if e.timed_out { 1.0 } else { 0.0 }),
        mean(&|e| e.rms_lin_vel_error_m_s as f64),
        terms,
    )
}

impl IterationMetrics {
    /// The JSON schema of an iteration's record (the MCAP's `/metrics` channel).
    pub fn json_schema() -> String {
        keyest_record::object_schema(&[
            ("iteration", "integer"),
            ("episodes", "integer"),
            ("mean_return", "number"),
            ("mean_episode_length_s", "number"),
            ("timeout_fraction", "number"),
            ("end_reasons", "pairs"),
            ("rms_lin_vel_error_m_s", "number"),
            ("reward_terms", "pairs"),
            ("mean_terrain_level", "number"),
            ("randomization_scale", "number"),
            ("command_scale", "number"),
            ("estimate_rms", "pairs"),
            ("update", "object"),
            ("collection_samples_per_s", "number"),
            ("learning_samples_per_s", "number"),
            ("wall_time_s", "number"),
        ])
    }

    /// The table's header: a legend with the units, then the column names.
    pub fn header() -> String {
        const LEGEND: &str = "# return: mean episode return | len_s: mean episode length, s | \
            t/o: fraction of episodes timed out | vel_err: RMS velocity error, m/s | \
            dr, cmd: randomization and command curriculum scales | value, surr: value and \
            surrogate losses | kl: approximate KL | lr: mean learning rate | std: action std | \
            collect/s, learn/s: samples per second";
        let columns = format!(
            "{:>5} {:>9} {:>8} {:>6} {:>7} {:>5} {:>5} {:>8} {:>8} {:>8} {:>7} {:>8} {:>9} {:>9}",
            "iter",
            "return",
            "len_s",
            "t/o",
            "vel_err",
            "dr",
            "cmd",
            "value",
            "surr",
            "kl",
            "lr",
            "std",
            "collect/s",
            "learn/s"
        );
        format!("{LEGEND}\n{columns}")
    }

    pub fn row(&self) -> String {
        format!(
            "{:>5} {:>9.2} {:>8.2} {:>6.2} {:>7.3} {:>5.2} {:>5.2} {:>8.4} {:>8.4} {:>8.5} {:>7.1e} {:>8.3} {:>9.0} {:>9.0}",
            self.iteration,
            self.mean_return,
            self.mean_episode_length_s,
            self.timeout_fraction,
            self.rms_lin_vel_error_m_s,
            self.randomization_scale,
            self.command_scale,
            self.update.value,
            self.update.surrogate,
            self.update.approx_kl,
            self.update.mean_learning_rate,
            self.update.action_std,
            self.collection_samples_per_s,
            self.learning_samples_per_s
        )
    }
}

/// What one iteration did, gathered by the runner or the service.
pub struct IterationInputs<'a> {
    pub iteration: usize,
    pub episodes: usize,
    pub recent: &'a [EpisodeEnd],
    pub policy_dt_s: f64,
    pub terrain_levels: &'a [usize],
    pub stats: UpdateStats,
    pub samples: usize,
    pub learning_epochs: usize,
    pub collect_s: f64,
    pub learn_s: f64,
}

impl IterationMetrics {
    pub fn new(x: IterationInputs) -> Self {
        let (mean_return, mean_len, timeout_fraction, vel_err, terms) =
            summarize(x.recent, x.policy_dt_s);
        let estimate_rms = x
            .stats
            .estimation_mse
            .iter()
            .map(|(name, mse)| (name.clone(), mse.sqrt() / estimate_scale(name)))
            .collect();
        let last = &x.recent[x.recent.len().saturating_sub(FINAL_EPISODES)..];
        let mean_return_last10 = if last.is_empty() {
            0.0
        } else {
            last.iter().map(|e| e.return_sum as f64).sum::<f64>() / last.len() as f64
        };
        let levels = x.terrain_levels;
        let samples = x.samples as f64;
        Self {
            iteration: x.iteration,
            episodes: x.episodes,
            mean_return,
            mean_return_last10,
            mean_episode_length_s: mean_len,
            timeout_fraction,
            end_reasons: end_reasons(x.recent),
            rms_lin_vel_error_m_s: vel_err,
            reward_terms: terms,
            mean_terrain_level: levels.iter().sum::<usize>() as f64 / levels.len().max(1) as f64,
            randomization_scale: 1.0,
            command_scale: 1.0,
            estimate_rms,
            update: x.stats,
            collection_samples_per_s: samples / x.collect_s.max(1e-9),
            learning_samples_per_s: samples * x.learning_epochs as f64 / x.learn_s.max(1e-9),
            wall_time_s: x.collect_s + x.learn_s,
            behaviour_kl: None,
            ingest_s: None,
        }
    }
}

/// Scale of an estimate's privileged field (network units per physical unit).
fn estimate_scale(name: &str) -> f64 {
    use keyest_policy::Estimate;
    [
        Estimate::BaseLinVel,
        Estimate::FootHeightmap,
        Estimate::BaseHeight,
    ]
    .into_iter()
    .find(|e| e.name() == name)
    .map(|e| e.field().scale as f64)
    .unwrap_or(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn end_reasons_are_fractions_of_the_window_most_frequent_first() {
        let ep = |r: &str| EpisodeEnd {
            end_reason: r.to_string(),
            ..Default::default()
        };
        let recent = [
            ep("fall"),
            ep("time_out"),
            ep("fall"),
            ep("forbidden_contact"),
        ];
        assert_eq!(
            end_reasons(&recent),
            vec![
                ("fall".to_string(), 0.5),
                ("time_out".to_string(), 0.25),
                ("forbidden_contact".to_string(), 0.25)
            ]
        );
        assert!(end_reasons(&[]).is_empty());
    }
}
