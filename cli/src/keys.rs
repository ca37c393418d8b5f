//! `keyest keygen`: the learner's Ed25519 key pair for signed weights, and the throwaway pair
//! `keyest up` makes for each run.

use anyhow::{Context, Result};
use clap::Args;
use keyest_proto::sign::WeightsSigner;
use rand::RngCore;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct Keygen {
    /// Path without extension: writes `<out>.key` (secret, mode 0600; give it to the learner's
    /// `--signing-key`) and `<out>.pub` (give it to workers' and agents' `--trusted-key`).
    /// Existing files are never replaced.
    #[arg(long)]
    out: PathBuf,
}

/// A new key from the operating system's randomness.
pub fn new_signer() -> WeightsSigner {
    let mut secret = [0u8; 32];
    rand::rngs::OsRng.fill_bytes(&mut secret);
    WeightsSigner::from_secret(secret)
}

/// Writes a new pair at `stem`; the public key's hex.
pub fn write_pair(stem: &Path) -> Result<String> {
    if let Some(dir) = stem.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let signer = new_signer();
    signer.save(stem)?;
    Ok(signer.public_hex())
}

pub fn keygen(a: Keygen) -> Result<()> {
    let public = write_pair(&a.out)?;
    println!(
        "{} (secret) and {} (public {public})",
        a.out.with_extension("key").display(),
        a.out.with_extension("pub").display()
    );
    Ok(())
}
