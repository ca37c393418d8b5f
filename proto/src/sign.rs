//! Who sent a weights version: Ed25519 signatures over what a robot must trust.
//!
//! The sha256 in a weights message proves only that the file arrived whole; anyone who can put
//! on `keyest/<run>/weights` can compute it. The learner therefore signs (learner session,
//! version, variant, curriculum scales, sha256) with its key, and workers and robot agents accept only signatures
//! by keys they were given. The publication time is left out: it serves latency figures only.
//!
//! Key files are one line of lower-case hex: 64 digits, the 32-byte Ed25519 secret seed
//! (`*.key`, readable by its owner only) or the public key (`*.pub`).

use crate::wire::WeightsMessage;
use ed25519_dalek::{Signer, SigningKey, VerifyingKey};
use std::path::Path;

/// Separates these signatures from any other use of the same key.
const DOMAIN: &[u8] = b"keyest weights ed25519 v2";

/// What is wrong with a key file or a signature.
#[derive(Debug, thiserror::Error)]
pub enum SignError {
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {what}")]
    BadKeyFile { path: String, what: String },
    #[error("unsigned weights (this receiver trusts only signed ones)")]
    Unsigned,
    #[error("signed by {0}, a key this receiver does not trust")]
    UntrustedSigner(String),
    #[error("the signature does not match the message (forged or altered)")]
    BadSignature,
    #[error(
        "the {role} has no trusted key, and it runs only weights signed by a key it trusts: give \
         --trusted-key LEARNER.pub (config: trusted_keys; `keyest keygen --out keys/learner` makes \
         the pair, the learner takes --signing-key keys/learner.key), or --allow-unsigned-weights \
         (config: allow_unsigned_weights) to run weights any peer can put"
    )]
    NoTrustedKey { role: &'static str },
}

/// A weights signature: the signer's public key and the signature.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightsSignature {
    pub signer: [u8; 32],
    pub signature: [u8; 64],
}

/// The learner's key.
pub struct WeightsSigner {
    key: SigningKey,
}

/// Lowercase hex of `bytes` (keys, signers, digests).
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex32(text: &str) -> Result<[u8; 32], String> {
    let t = text.trim();
    if t.len() != 64 {
        return Err(format!(
            "expected 64 hex digits, found {} characters",
            t.len()
        ));
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&t[2 * i..2 * i + 2], 16)
            .map_err(|_| format!("not hex at character {}", 2 * i))?;
    }
    Ok(out)
}

fn read_hex32(path: &Path) -> Result<[u8; 32], SignError> {
    let text = std::fs::read_to_string(path).map_err(|source| SignError::Io {
        path: path.display().to_string(),
        source,
    })?;
    unhex32(&text).map_err(|what| SignError::BadKeyFile {
        path: path.display().to_string(),
        what,
    })
}

/// The bytes a signature covers.
fn signed_bytes(m: &WeightsMessage) -> Vec<u8> {
    let mut b = Vec::with_capacity(DOMAIN.len() + 8 + 8 + 4 + m.variant.len() + 8 + 32);
    b.extend_from_slice(DOMAIN);
    b.extend_from_slice(&m.learner_session.to_le_bytes());
    b.extend_from_slice(&m.version.to_le_bytes());
    b.extend_from_slice(&(m.variant.len() as u32).to_le_bytes());
    b.extend_from_slice(m.variant.as_bytes());
    b.extend_from_slice(&m.curriculum.randomization.to_le_bytes());
    b.extend_from_slice(&m.curriculum.commands.to_le_bytes());
    b.extend_from_slice(&m.sha256);
    b
}

impl WeightsSigner {
    /// A key from 32 secret random bytes (the caller draws them from the OS).
    pub fn from_secret(secret: [u8; 32]) -> Self {
        Self {
            key: SigningKey::from_bytes(&secret),
        }
    }

    pub fn load(path: &Path) -> Result<Self, SignError> {
        Ok(Self::from_secret(read_hex32(path)?))
    }

    /// Writes `<stem>.key` (mode 0600) and `<stem>.pub`; an existing key is never replaced.
    pub fn save(&self, stem: &Path) -> Result<(), SignError> {
        let io = |path: &Path| {
            let p = path.display().to_string();
            move |source| SignError::Io { path: p, source }
        };
        let secret = stem.with_extension("key");
        let public = stem.with_extension("pub");
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create_new(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let mut f = opts.open(&secret).map_err(io(&secret))?;
        std::io::Write::write_all(
            &mut f,
            format!("{}\n", hex(&self.key.to_bytes())).as_bytes(),
        )
        .map_err(io(&secret))?;
        std::fs::write(&public, format!("{}\n", self.public_hex())).map_err(io(&public))?;
        Ok(())
    }

    pub fn public(&self) -> [u8; 32] {
        self.key.verifying_key().to_bytes()
    }

    pub fn public_hex(&self) -> String {
        hex(&self.public())
    }

    /// Signs the message in place.
    pub fn sign(&self, m: &mut WeightsMessage) {
        let sig = self.key.sign(&signed_bytes(m));
        m.signature = Some(WeightsSignature {
            signer: self.public(),
            signature: sig.to_bytes(),
        });
    }
}

/// The public keys a receiver trusts. Empty: weights are not authenticated (a local
/// experiment); every deployment names at least one.
#[derive(Debug, Clone, Default)]
pub struct TrustedKeys {
    keys: Vec<VerifyingKey>,
}

impl TrustedKeys {
    /// Reads `*.pub` files.
    pub fn load(paths: &[impl AsRef<Path>]) -> Result<Self, SignError> {
        let mut keys = Vec::new();
        for p in paths {
            let p = p.as_ref();
            let bytes = read_hex32(p)?;
            keys.push(
                VerifyingKey::from_bytes(&bytes).map_err(|e| SignError::BadKeyFile {
                    path: p.display().to_string(),
                    what: format!("not an Ed25519 public key ({e})"),
                })?,
            );
        }
        Ok(Self { keys })
    }

    /// What a receiver (`role`: "robot agent", "worker") trusts: the keys in `paths`, and
    /// none only when the operator said so with `allow_unsigned`. A receiver that trusts no
    /// key runs whatever any peer puts on the weights key, so that is never a default.
    pub fn for_receiver(
        role: &'static str,
        paths: &[impl AsRef<Path>],
        allow_unsigned: bool,
    ) -> Result<Self, SignError> {
        let keys = Self::load(paths)?;
        if !keys.enforced() && !allow_unsigned {
            return Err(SignError::NoTrustedKey { role });
        }
        Ok(keys)
    }

    /// The keys of these public halves (in-process roles of `keyest up`).
    pub fn from_public(keys: &[[u8; 32]]) -> Result<Self, SignError> {
        let keys = keys
            .iter()
            .map(|k| {
                VerifyingKey::from_bytes(k).map_err(|e| SignError::BadKeyFile {
                    path: "(in memory)".into(),
                    what: e.to_string(),
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { keys })
    }

    /// Whether any key is trusted (else signatures are not required).
    pub fn enforced(&self) -> bool {
        !self.keys.is_empty()
    }

    /// `Ok` when the message carries a valid signature by a trusted key, or when no key is
    /// trusted at all.
    pub fn check(&self, m: &WeightsMessage) -> Result<(), SignError> {
        if !self.enforced() {
            return Ok(());
        }
        let s = m.signature.ok_or(SignError::Unsigned)?;
        let key = self
            .keys
            .iter()
            .find(|k| k.to_bytes() == s.signer)
            .ok_or_else(|| SignError::UntrustedSigner(hex(&s.signer)))?;
        let sig = ed25519_dalek::Signature::from_bytes(&s.signature);
        key.verify_strict(&signed_bytes(m), &sig)
            .map_err(|_| SignError::BadSignature)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message() -> WeightsMessage {
        WeightsMessage::new(7, 3, "Key2", vec![1, 2, 3, 4])
    }

    #[test]
    fn only_a_trusted_untampered_signature_passes() {
        let signer = WeightsSigner::from_secret([7; 32]);
        let other = WeightsSigner::from_secret([9; 32]);
        let trusted = TrustedKeys::from_public(&[signer.public()]).unwrap();
        let mut m = message();
        assert!(matches!(trusted.check(&m), Err(SignError::Unsigned)));
        signer.sign(&mut m);
        trusted.check(&m).unwrap();
        // Every signed field is covered.
        for tamper in [
            |m: &mut WeightsMessage| m.version += 1,
            |m: &mut WeightsMessage| m.learner_session += 1,
            |m: &mut WeightsMessage| m.variant = "Key1".into(),
            |m: &mut WeightsMessage| m.sha256[0] ^= 1,
        ] {
            let mut t = m.clone();
            tamper(&mut t);
            assert!(matches!(trusted.check(&t), Err(SignError::BadSignature)));
        }
        let mut o = message();
        other.sign(&mut o);
        assert!(matches!(
            trusted.check(&o),
            Err(SignError::UntrustedSigner(_))
        ));
        // Nobody trusted: refused, unless the operator opted out.
        let none: [&str; 0] = [];
        let e = TrustedKeys::for_receiver("worker", &none, false).unwrap_err();
        assert!(e.to_string().contains("--trusted-key"), "{e}");
        assert!(e.to_string().contains("keyest keygen"), "{e}");
        assert!(!TrustedKeys::for_receiver("worker", &none, true)
            .unwrap()
            .enforced());
        // Nobody trusted: not enforced.
        TrustedKeys::default().check(&message()).unwrap();
    }

    #[test]
    fn key_files_round_trip_and_bad_ones_are_named() {
        let dir = std::env::temp_dir().join(format!("keyest-sign-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let stem = dir.join("learner");
        let signer = WeightsSigner::from_secret([3; 32]);
        signer.save(&stem).unwrap();
        assert!(
            signer.save(&stem).is_err(),
            "an existing key is never replaced"
        );
        let loaded = WeightsSigner::load(&stem.with_extension("key")).unwrap();
        assert_eq!(loaded.public(), signer.public());
        let trusted = TrustedKeys::load(&[stem.with_extension("pub")]).unwrap();
        let mut m = message();
        loaded.sign(&mut m);
        trusted.check(&m).unwrap();
        let bad = dir.join("bad.pub");
        std::fs::write(&bad, "zz").unwrap();
        let e = TrustedKeys::load(&[&bad]).unwrap_err().to_string();
        assert!(e.contains("bad.pub") && e.contains("64 hex digits"), "{e}");
    }
}
