//! Whether a trajectory chunk from the network is trained on: a pure function of the bytes,
//! the key they arrived on and the learner's state, so every drop reason is testable alone.
//!
//! A chunk is dropped when it does not decode (named by the decoder's error), when its worker
//! id differs from the key's (a worker cannot speak for another), when it was collected for
//! another learner session (a restart), with a version the learner has not published yet, with
//! one older than `max_policy_lag` versions or whose normalizer is gone (stale), or when its
//! episode summaries carry another reward layout.

use keyest_proto::codec::DecodeError;
use keyest_proto::wire::TrajectoryChunk;

/// Why a chunk was dropped; [`DropReason::as_str`] is the key it is counted under.
#[derive(Debug, Clone, PartialEq)]
pub enum DropReason {
    Decode(DecodeError),
    IdMismatch,
    OtherSession,
    FutureVersion,
    Stale,
    WrongShape,
}

impl DropReason {
    pub fn as_str(&self) -> &'static str {
        match self {
            DropReason::Decode(e) => match e {
                DecodeError::Truncated { .. } => "truncated",
                DecodeError::BadMagic(_) | DecodeError::WrongKind { .. } => "not_a_chunk",
                DecodeError::UnknownVersion { .. } => "wrong_version",
                DecodeError::NonFinite { .. } => "non_finite",
                DecodeError::ShapeMismatch { .. } => "wrong_shape",
                DecodeError::Implausible { .. } | DecodeError::TrailingBytes(_) => "implausible",
                _ => "invalid",
            },
            DropReason::IdMismatch => "id_mismatch",
            DropReason::OtherSession => "other_session",
            DropReason::FutureVersion => "future_version",
            DropReason::Stale => "stale",
            DropReason::WrongShape => "wrong_shape",
        }
    }
}

/// What the learner knows when a chunk arrives.
pub struct LearnerState<'a> {
    pub session_id: u64,
    /// The newest version published.
    pub version: u64,
    pub max_policy_lag: u64,
    /// Whether the behaviour normalizer of a version is still kept.
    pub has_behaviour: &'a dyn Fn(u64) -> bool,
    /// Reward terms per episode summary.
    pub reward_terms: usize,
}

/// The chunk to train on, or why not. `sender` is the worker id of the key it arrived on.
pub fn admit(
    sender: &str,
    bytes: &[u8],
    learner: &LearnerState<'_>,
) -> Result<TrajectoryChunk, DropReason> {
    let chunk = TrajectoryChunk::decode(bytes).map_err(DropReason::Decode)?;
    if chunk.worker_id != sender {
        return Err(DropReason::IdMismatch);
    }
    if chunk.learner_session != learner.session_id {
        return Err(DropReason::OtherSession);
    }
    if chunk.policy_version > learner.version {
        return Err(DropReason::FutureVersion);
    }
    if learner.version - chunk.policy_version > learner.max_policy_lag
        || !(learner.has_behaviour)(chunk.policy_version)
    {
        return Err(DropReason::Stale);
    }
    if chunk
        .episodes
        .iter()
        .any(|e| e.term_sums.len() != learner.reward_terms)
    {
        return Err(DropReason::WrongShape);
    }
    Ok(chunk)
}

#[cfg(test)]
mod tests {
    use super::*;
    use keyest_proto::wire::{EpisodeSummary, HISTORY_BEFORE};
    use keyest_proto::{frame, privileged, NUM_JOINTS};

    fn chunk(version: u64) -> TrajectoryChunk {
        let (n, t) = (2, 3);
        let z = |len: usize| vec![0.1f32; len];
        TrajectoryChunk {
            worker_id: "w0".into(),
            sequence: 1,
            learner_session: 7,
            policy_version: version,
            num_envs: n,
            num_steps: t,
            log_std: z(NUM_JOINTS),
            history_before: z(n * HISTORY_BEFORE * frame::DIM),
            frames: z((t + 1) * n * frame::DIM),
            privileged: z((t + 1) * n * privileged::DIM),
            actions: z(t * n * NUM_JOINTS),
            action_means: z(t * n * NUM_JOINTS),
            log_probs: z(t * n),
            rewards: z(t * n),
            terminated: vec![false; t * n],
            truncated: vec![false; t * n],
            episodes: vec![EpisodeSummary {
                env: 0,
                return_sum: 1.0,
                length_steps: 3,
                timed_out: false,
                rms_lin_vel_error_m_s: 0.2,
                terrain_level: 0,
                randomization_scale: 1.0,
                command_scale: 1.0,
                term_sums: vec![0.5; 4],
            }],
        }
    }

    fn reason(sender: &str, bytes: &[u8]) -> &'static str {
        let kept = |v: u64| v >= 4;
        let state = LearnerState {
            session_id: 7,
            version: 5,
            max_policy_lag: 1,
            has_behaviour: &kept,
            reward_terms: 4,
        };
        match admit(sender, bytes, &state) {
            Ok(_) => "admitted",
            Err(r) => r.as_str(),
        }
    }

    #[test]
    fn every_drop_reason_and_the_admitted_chunk() {
        assert_eq!(reason("w0", &chunk(5).encode()), "admitted");
        assert_eq!(
            reason("w0", &chunk(4).encode()),
            "admitted",
            "one version behind"
        );
        assert_eq!(reason("w1", &chunk(5).encode()), "id_mismatch");
        let mut other = chunk(5);
        other.learner_session = 8;
        assert_eq!(reason("w0", &other.encode()), "other_session");
        assert_eq!(reason("w0", &chunk(6).encode()), "future_version");
        assert_eq!(reason("w0", &chunk(3).encode()), "stale");
        let mut shape = chunk(5);
        shape.episodes[0].term_sums.push(0.0);
        assert_eq!(reason("w0", &shape.encode()), "wrong_shape");
        let good = chunk(5).encode();
        assert_eq!(reason("w0", &good[..good.len() / 2]), "truncated");
        assert_eq!(reason("w0", b"not a chunk at all"), "not_a_chunk");
        let mut version = good.clone();
        version[4] = 99;
        assert_eq!(reason("w0", &version), "wrong_version");
        let mut trailing = good.clone();
        trailing.push(0);
        assert_eq!(reason("w0", &trailing), "implausible");
        let mut nan = chunk(5);
        nan.rewards[0] = f32::NAN;
        assert_eq!(reason("w0", &nan.encode()), "non_finite");
    }

    #[test]
    fn a_stale_version_whose_normalizer_is_gone_is_dropped_within_the_lag() {
        let none = |_: u64| false;
        let state = LearnerState {
            session_id: 7,
            version: 5,
            max_policy_lag: 3,
            has_behaviour: &none,
            reward_terms: 4,
        };
        assert_eq!(
            admit("w0", &chunk(4).encode(), &state),
            Err(DropReason::Stale)
        );
    }
}
