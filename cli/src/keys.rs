//! `keyest keygen`: the learner's Ed25519 key pair for signed weights, and the throwaway pair
//! `keyest up` makes for each run. `keyest certs`: a CA and a certificate per role, with each
//! role's Zenoh config for mutual TLS.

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

#[derive(Args, Debug)]
pub struct Certs {
    /// Directory for the files: `ca.pem` (and its key `ca.key`), then per role `<role>.pem`,
    /// `<role>.key` and `<role>.json5`, a Zenoh config for mutual TLS to give to that role's
    /// `--zenoh-config`, with access control by certificate name (only the learner may put
    /// weights and metrics or answer their queries; only workers may put chunks to the
    /// learner). Existing files are never replaced.
    #[arg(long)]
    out: PathBuf,
    /// One certificate per role (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "learner,worker,agent")]
    roles: Vec<String>,
    /// Host names and IP addresses every certificate is valid for, beside `localhost`,
    /// `127.0.0.1` and the role's own name (comma-separated; e.g. the hosts of a deployment).
    #[arg(long, value_delimiter = ',')]
    san: Vec<String>,
    /// Where the roles will find these files, as the Zenoh configs name them (e.g. a
    /// container's mount point) [default: the absolute path of --out].
    #[arg(long)]
    config_dir: Option<PathBuf>,
}

/// Writes `text` to a new file (mode 0600 for secrets); an existing file is an error.
fn write_new(path: &Path, text: &str, secret: bool) -> Result<()> {
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create_new(true);
    #[cfg(unix)]
    if secret {
        use std::os::unix::fs::OpenOptionsExt;
        opts.mode(0o600);
    }
    #[cfg(not(unix))]
    let _ = secret;
    let mut f = opts
        .open(path)
        .with_context(|| format!("creating {} (existing files are kept)", path.display()))?;
    std::io::Write::write_all(&mut f, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// A Zenoh config for mutual TLS with the certificates in `dir`, and access control by the
/// peers' certificates among `roles`.
fn zenoh_tls_config(dir: &Path, role: &str, roles: &[String]) -> String {
    let p = |name: String| dir.join(name).display().to_string();
    format!(
        "// Mutual TLS for the keyest {role}: it presents {role}.pem and accepts only peers\n\
         // whose certificate the keyest CA signed. Endpoints come from keyest (tls/HOST:PORT).\n\
         {{\n  transport: {{\n    link: {{\n\
         \x20     // TLS links only: a plain TCP link carries no certificate, so access control\n\
         \x20     // could not tell who sent what on it.\n\
         \x20     protocols: [\"tls\"],\n\
         \x20     tls: {{\n\
         \x20       root_ca_certificate: {ca:?},\n\
         \x20       listen_certificate: {cert:?},\n\
         \x20       listen_private_key: {key:?},\n\
         \x20       connect_certificate: {cert:?},\n\
         \x20       connect_private_key: {key:?},\n\
         \x20       enable_mtls: true,\n\
         \x20       verify_name_on_connect: true,\n\
         \x20     }},\n    }},\n  }},\n{acl}}}\n",
        ca = p("ca.pem".into()),
        cert = p(format!("{role}.pem")),
        key = p(format!("{role}.key")),
        acl = access_control(role, roles),
    )
}

/// The certificate common name of a role.
fn common_name(role: &str) -> String {
    format!("keyest {role}")
}

/// Zenoh access control for `role` (by the peers' certificate names): only the learner may
/// put weights and metrics or answer their queries; at the learner (and at a router, which
/// checks for the learner behind it), only workers may put trajectory chunks. A role named
/// `router` forwards for the others, so no rule denies it: it applies them at its own ingress.
/// Everything else is allowed (the cluster's CA already vouches for every peer); a rule with
/// no other role to deny is left out.
fn access_control(role: &str, roles: &[String]) -> String {
    let names = |keep: &dyn Fn(&str) -> bool| -> Vec<String> {
        roles
            .iter()
            .filter(|r| keep(r))
            .map(|r| format!("{:?}", common_name(r)))
            .collect()
    };
    let not_learner = names(&|r| r != "learner" && r != "router");
    let not_worker = names(&|r| r != "learner" && r != "worker" && r != "router");
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    if !not_learner.is_empty() {
        rules.push(
            "      { id: \"learner-only\", permission: \"deny\", flows: [\"ingress\"],\n\
             \x20       messages: [\"put\", \"delete\", \"declare_queryable\", \"reply\"],\n\
             \x20       key_exprs: [\"keyest/*/weights\", \"keyest/*/weights/**\", \
             \"keyest/*/metrics\", \"keyest/*/metrics/**\"] },\n"
                .to_string(),
        );
        subjects.push(format!(
            "      {{ id: \"not-learner\", cert_common_names: [{}] }},\n",
            not_learner.join(", ")
        ));
        policies.push(
            "      { rules: [\"learner-only\"], subjects: [\"not-learner\"] },\n".to_string(),
        );
    }
    if (role == "learner" || role == "router") && !not_worker.is_empty() {
        rules.push(
            "      { id: \"workers-only\", permission: \"deny\", flows: [\"ingress\"],\n\
             \x20       messages: [\"put\", \"delete\"], key_exprs: [\"keyest/*/traj/**\"] },\n"
                .to_string(),
        );
        subjects.push(format!(
            "      {{ id: \"not-worker\", cert_common_names: [{}] }},\n",
            not_worker.join(", ")
        ));
        policies
            .push("      { rules: [\"workers-only\"], subjects: [\"not-worker\"] },\n".to_string());
    }
    if rules.is_empty() {
        return String::new();
    }
    format!(
        "  // Access control by the peers' certificate names (`keyest certs`).\n\
         \x20 access_control: {{\n    enabled: true,\n    default_permission: \"allow\",\n\
         \x20   rules: [\n{}    ],\n    subjects: [\n{}    ],\n    policies: [\n{}    ],\n  }},\n",
        rules.concat(),
        subjects.concat(),
        policies.concat()
    )
}

pub fn certs(a: Certs) -> Result<()> {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
        KeyUsagePurpose,
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    // Absolute paths in the Zenoh configs: a role may start in any directory.
    let dir = std::fs::canonicalize(&a.out)?;
    let named = a.config_dir.clone().unwrap_or_else(|| dir.clone());
    for r in &a.roles {
        keyest_proto::keys::check_chunk("role", r).map_err(anyhow::Error::msg)?;
    }
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, "keyest cluster CA");
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca.self_signed(&ca_key)?;
    write_new(&dir.join("ca.pem"), &ca_cert.pem(), false)?;
    write_new(&dir.join("ca.key"), &ca_key.serialize_pem(), true)?;
    for role in &a.roles {
        let mut names = vec!["localhost".to_string(), "127.0.0.1".into(), role.clone()];
        names.extend(a.san.iter().cloned());
        let mut p = CertificateParams::new(names)?;
        p.distinguished_name
            .push(DnType::CommonName, common_name(role));
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate()?;
        let cert = p.signed_by(&key, &ca_cert, &ca_key)?;
        write_new(&dir.join(format!("{role}.pem")), &cert.pem(), false)?;
        write_new(&dir.join(format!("{role}.key")), &key.serialize_pem(), true)?;
        write_new(
            &dir.join(format!("{role}.json5")),
            &zenoh_tls_config(&named, role, &a.roles),
            false,
        )?;
        println!(
            "{role}: {0}/{role}.pem, {0}/{role}.key, {0}/{role}.json5 (naming the files in {1})",
            dir.display(),
            named.display()
        );
    }
    println!(
        "CA: {0}/ca.pem (its key {0}/ca.key: keep it off the cluster)",
        dir.display()
    );
    Ok(())
}
