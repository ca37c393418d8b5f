//! Whether a weights message from the network may run: the one acceptance every receiver
//! (actor worker, robot agent) applies, so both refuse the same things for the same reasons.
//!
//! In order: the message decodes, its file hashes to its sha256, a trusted key signed it
//! (`keyest_proto::sign`), it is no replay (within a learner session a version must be newer
//! than the one accepted; a session once left is never taken back), the file loads with the
//! variant the message names (and the receiver wants), and its control constants are the
//! receiver's.

use crate::{PolicyWeights, Variant};
use keyest_proto::control::ControlConstants;
use keyest_proto::sign::{SignError, TrustedKeys};
use keyest_proto::wire::WeightsMessage;
use std::collections::VecDeque;

/// Why a weights message was refused; [`Refusal::reason`] is the key it is counted under.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    #[error("malformed message: {0}")]
    Malformed(String),
    #[error("{0}")]
    Signature(#[from] SignError),
    #[error(
        "replayed: learner session {session:016x} version {version}, running version {running}"
    )]
    Replayed {
        session: u64,
        version: u64,
        running: u64,
    },
    #[error("replayed: learner session {0:016x} was superseded")]
    OldSession(u64),
    #[error("the weights file: {0}")]
    File(String),
    #[error("{0}")]
    Variant(String),
    #[error("control constants differ from this receiver's: {0}")]
    Control(String),
}

impl Refusal {
    pub fn reason(&self) -> &'static str {
        match self {
            Refusal::Malformed(_) => "malformed",
            Refusal::Signature(SignError::Unsigned) => "unsigned",
            Refusal::Signature(SignError::UntrustedSigner(_)) => "untrusted_signer",
            Refusal::Signature(_) => "bad_signature",
            Refusal::Replayed { .. } | Refusal::OldSession(_) => "replayed",
            Refusal::File(_) => "bad_file",
            Refusal::Variant(_) => "variant",
            Refusal::Control(_) => "control",
        }
    }
}

/// Sessions remembered as superseded (bounded: a peer cannot grow it without limit faster
/// than the learner restarts).
const OLD_SESSIONS: usize = 64;

/// A receiver's acceptance state: the keys it trusts and the newest version it took.
#[derive(Debug, Default)]
pub struct WeightsGate {
    trusted: TrustedKeys,
    want: Option<Variant>,
    control: Option<ControlConstants>,
    current: Option<(u64, u64)>,
    old_sessions: VecDeque<u64>,
}

impl WeightsGate {
    /// `trusted` empty: signatures are not checked (say so where the receiver starts).
    pub fn new(trusted: TrustedKeys, want: Option<Variant>) -> Self {
        Self {
            trusted,
            want,
            ..Default::default()
        }
    }

    /// Refuse weights whose control constants differ from `mine` (naming the field); files
    /// without constants pass.
    pub fn expect_control(mut self, mine: ControlConstants) -> Self {
        self.control = Some(mine);
        self
    }

    pub fn authenticates(&self) -> bool {
        self.trusted.enforced()
    }

    /// Checks `bytes`; on success the version becomes the one to beat, and the message and
    /// the loaded file are returned. `Ok(None)`: the version running already, signed as it
    /// was (receivers hear a version from the broadcast and from the learner's cache both).
    pub fn accept(
        &mut self,
        bytes: &[u8],
    ) -> Result<Option<(WeightsMessage, PolicyWeights)>, Refusal> {
        let msg = WeightsMessage::decode_unverified(bytes)
            .map_err(|e| Refusal::Malformed(e.to_string()))?;
        self.trusted.check(&msg)?;
        if self.current == Some((msg.learner_session, msg.version)) {
            return Ok(None);
        }
        self.check_fresh(&msg)?;
        // The hash and the file's own checks run side by side; both must pass.
        let (sha, loaded) = std::thread::scope(|s| {
            let sha = s.spawn(|| msg.verify());
            let loaded =
                PolicyWeights::from_bytes(&msg.safetensors, &candle_core::Device::Cpu, None);
            (sha.join(), loaded)
        });
        match sha {
            Ok(r) => r.map_err(|e| Refusal::Malformed(e.to_string()))?,
            Err(_) => return Err(Refusal::Malformed("sha256 check panicked".into())),
        }
        let w = loaded.map_err(|e| Refusal::File(e.to_string()))?;
        if w.model.variant.name() != msg.variant {
            return Err(Refusal::Variant(format!(
                "message says {} but the file holds {}",
                msg.variant, w.model.variant
            )));
        }
        if w.policy_version != msg.version {
            return Err(Refusal::Variant(format!(
                "message says version {} but the file holds {}",
                msg.version, w.policy_version
            )));
        }
        check_control(&w, self.control.as_ref()).map_err(Refusal::Control)?;
        if let Some(v) = self.want.filter(|v| *v != w.model.variant) {
            return Err(Refusal::Variant(format!(
                "weights are {}, this receiver runs {v}",
                w.model.variant
            )));
        }
        self.commit(&msg);
        Ok(Some((msg, w)))
    }

    fn check_fresh(&self, msg: &WeightsMessage) -> Result<(), Refusal> {
        if self.old_sessions.contains(&msg.learner_session) {
            return Err(Refusal::OldSession(msg.learner_session));
        }
        match self.current {
            Some((session, running))
                if session == msg.learner_session && msg.version <= running =>
            {
                Err(Refusal::Replayed {
                    session,
                    version: msg.version,
                    running,
                })
            }
            _ => Ok(()),
        }
    }

    fn commit(&mut self, msg: &WeightsMessage) {
        if let Some((session, _)) = self.current {
            if session != msg.learner_session {
                if self.old_sessions.len() == OLD_SESSIONS {
                    self.old_sessions.pop_front();
                }
                self.old_sessions.push_back(session);
            }
        }
        self.current = Some((msg.learner_session, msg.version));
    }
}

/// `Err` naming the first differing field when `w` carries control constants other than
/// `mine`; weights without constants (written before files carried them) pass.
pub fn check_control(w: &PolicyWeights, mine: Option<&ControlConstants>) -> Result<(), String> {
    match (&w.control, mine) {
        (Some(theirs), Some(mine)) => theirs.difference(mine).map_or(Ok(()), Err),
        _ => Ok(()),
    }
}
