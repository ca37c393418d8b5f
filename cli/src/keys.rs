//! `keyest keygen`: the learner's Ed25519 key pair for signed weights, and the throwaway pair
//! `keyest up` makes for each run. `keyest certs`: a CA and a certificate per role, with each
//! role's Zenoh config for mutual TLS.

use anyhow::{Context, Result};
use clap::Args;
use keyest_proto::sign::WeightsSigner;
use rand::RngCore;
use serde_json::Value;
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
    /// learner; a worker or agent with a certificate of its own only its own keys; a
    /// certificate named here by no one gets nothing). Existing files are never replaced.
    #[arg(long)]
    out: PathBuf,
    /// One certificate per role (comma-separated), which every process of that role may share.
    #[arg(long, value_delimiter = ',', default_value = "learner,worker,agent")]
    roles: Vec<String>,
    /// Also a certificate of its own per worker id (comma-separated; files `worker-<id>.*`):
    /// a worker holding it may put chunks only under its own id (`keyest worker --id <id>`).
    #[arg(long, value_delimiter = ',')]
    workers: Vec<String>,
    /// Also a certificate of its own per robot id (comma-separated; files `agent-<id>.*`): an
    /// agent holding it may put only that robot's telemetry, targets and status.
    #[arg(long, value_delimiter = ',')]
    agents: Vec<String>,
    /// Host names and IP addresses every certificate is valid for, beside `localhost`,
    /// `127.0.0.1` and the role's own name (comma-separated; e.g. the hosts of a deployment).
    #[arg(long, value_delimiter = ',')]
    san: Vec<String>,
    /// Where the roles will find these files, as the Zenoh configs name them (e.g. a
    /// container's mount point) [default: the absolute path of --out].
    #[arg(long)]
    config_dir: Option<PathBuf>,
    /// Write only the Zenoh configs (no CA, certificates or keys): they depend on the roles,
    /// ids and --config-dir alone, so a deployment can keep them in its repository
    /// (`deploy/zenoh/`) and issue certificates apart.
    #[arg(long)]
    configs_only: bool,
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

/// Who a certificate names, for access control.
#[derive(Debug, Clone, PartialEq)]
enum Identity {
    /// A role (`learner`, `router`, `worker`, `agent`, `operator`, …): one certificate that
    /// any number of processes of that role may share (e.g. compose's `--scale worker=N`).
    Role(String),
    /// One worker by its id: it may put only its own chunks and status.
    Worker(String),
    /// One robot agent by its robot id: it may put only its own telemetry, joint targets
    /// and status.
    Agent(String),
}

impl Identity {
    /// File stem of its certificate, key and Zenoh config.
    fn stem(&self) -> String {
        match self {
            Identity::Role(r) => r.clone(),
            Identity::Worker(id) => format!("worker-{id}"),
            Identity::Agent(id) => format!("agent-{id}"),
        }
    }
    /// The certificate's common name, which access control matches.
    fn common_name(&self) -> String {
        match self {
            Identity::Role(r) => format!("keyest {r}"),
            Identity::Worker(id) => format!("keyest worker {id}"),
            Identity::Agent(id) => format!("keyest agent {id}"),
        }
    }
    fn is_role(&self, name: &str) -> bool {
        matches!(self, Identity::Role(r) if r == name)
    }
    /// The learner, and a router, which forwards for everyone and so is denied nothing.
    fn publishes_weights(&self) -> bool {
        self.is_role("learner") || self.is_role("router")
    }
    fn puts_chunks(&self) -> bool {
        self.publishes_weights() || self.is_role("worker") || matches!(self, Identity::Worker(_))
    }
}

/// A Zenoh config for mutual TLS with the certificates in `dir`, and access control by the
/// peers' certificates among `all`.
fn zenoh_tls_config(dir: &Path, me: &Identity, all: &[Identity]) -> String {
    let p = |name: String| dir.join(name).display().to_string();
    let stem = me.stem();
    format!(
        "// Mutual TLS for the keyest {stem}: it presents {stem}.pem and accepts only peers\n\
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
         \x20     }},\n    }},\n  }},\n\
         \x20 // Access control by the peers' certificate names (`keyest certs`).\n\
         \x20 access_control: {acl},\n}}\n",
        ca = p("ca.pem".into()),
        cert = p(format!("{stem}.pem")),
        key = p(format!("{stem}.key")),
        acl = access_control(me, all),
    )
}

/// Every message kind Zenoh's access control knows.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
];

/// One access-control rule.
fn rule(id: &str, permission: &str, flows: &[&str], messages: &[&str], keys: &[String]) -> Value {
    serde_json::json!({ "id": id, "permission": permission, "flows": flows,
                        "messages": messages, "key_exprs": keys })
}

/// The rules every config shares: anything (for role certificates), sending anything and
/// reading anything (for the per-id ones), and the learner's keys denied to everyone else.
fn shared_rules() -> Vec<Value> {
    let everything = ["**".to_string()];
    vec![
        rule(
            "anything",
            "allow",
            &["ingress", "egress"],
            &ALL_MESSAGES,
            &everything,
        ),
        rule(
            "send-anything",
            "allow",
            &["egress"],
            &ALL_MESSAGES,
            &everything,
        ),
        rule(
            "read",
            "allow",
            &["ingress"],
            &[
                "declare_subscriber",
                "query",
                "liveliness_query",
                "declare_liveliness_subscriber",
            ],
            &everything,
        ),
        rule(
            "learner-only",
            "deny",
            &["ingress"],
            &["put", "delete", "declare_queryable", "reply"],
            &[
                "keyest/*/weights",
                "keyest/*/weights/**",
                "keyest/*/metrics",
                "keyest/*/metrics/**",
            ]
            .map(String::from),
        ),
    ]
}

/// The id of a per-id certificate's own-keys rule.
fn own_keys_rule_id(who: &Identity) -> String {
    format!("own-{}", who.stem())
}

/// What a per-id certificate may send: a worker its own chunks, status and token; an agent
/// its robot's telemetry, joint targets, status queryable and token. `None` for a role.
fn own_keys_rule(who: &Identity) -> Option<Value> {
    use keyest_proto::keys;
    let id = own_keys_rule_id(who);
    match who {
        Identity::Role(_) => None,
        Identity::Worker(w) => Some(rule(
            &id,
            "allow",
            &["ingress"],
            &["put", "delete", "liveliness_token"],
            &[keys::traj("*", w), keys::status("*", "worker", w)],
        )),
        Identity::Agent(r) => Some(rule(
            &id,
            "allow",
            &["ingress"],
            &[
                "put",
                "delete",
                "declare_queryable",
                "reply",
                "liveliness_token",
            ],
            &[
                keys::robot(r, "telemetry"),
                keys::robot(r, "joint_targets"),
                keys::robot(r, "status"),
                keys::status("*", "robot", r),
            ],
        )),
    }
}

/// Zenoh access control for the process `me`, by the peers' certificate names. Whatever is
/// not allowed is denied (a certificate of the CA that no subject names gets nothing), and
/// deny rules win over allow rules (Zenoh checks them first):
/// - a role certificate may do anything, except that only the learner (and a router, which
///   forwards for it) may put weights and metrics or answer their queries, and at the learner
///   and a router only workers may put trajectory chunks;
/// - a worker's own certificate may read (subscribe, query) and put only its own chunks,
///   status and liveliness token; an agent's only its robot's telemetry, joint targets,
///   status queryable and token. What a process sends to them is not restricted.
fn access_control(me: &Identity, all: &[Identity]) -> String {
    let chunk_gate = me.publishes_weights();
    let mut rules = shared_rules();
    if chunk_gate {
        let traj = [keyest_proto::keys::traj("*", "**")];
        rules.push(rule(
            "workers-only",
            "deny",
            &["ingress"],
            &["put", "delete"],
            &traj,
        ));
    }
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for who in all {
        let stem = who.stem();
        subjects.push(serde_json::json!({ "id": stem, "cert_common_names": [who.common_name()] }));
        let mut granted = match own_keys_rule(who) {
            None => vec!["anything".to_string()],
            Some(own) => {
                rules.push(own);
                vec!["send-anything".into(), "read".into(), own_keys_rule_id(who)]
            }
        };
        if !who.publishes_weights() {
            granted.push("learner-only".into());
        }
        if chunk_gate && !who.puts_chunks() {
            granted.push("workers-only".into());
        }
        policies.push(serde_json::json!({
            "id": format!("for-{stem}"), "rules": granted, "subjects": [stem],
        }));
    }
    let acl = serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    });
    serde_json::to_string_pretty(&acl)
        .unwrap_or_default()
        .replace('\n', "\n  ")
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
    for id in a.workers.iter().chain(&a.agents) {
        keyest_proto::keys::check_chunk("id", id).map_err(anyhow::Error::msg)?;
    }
    let all: Vec<Identity> = (a.roles.iter().cloned().map(Identity::Role))
        .chain(a.workers.iter().cloned().map(Identity::Worker))
        .chain(a.agents.iter().cloned().map(Identity::Agent))
        .collect();
    if let Some(dup) = all
        .iter()
        .enumerate()
        .find(|(i, x)| all[..*i].iter().any(|y| y.stem() == x.stem()))
    {
        anyhow::bail!("{} is named twice", dup.1.stem());
    }
    if a.configs_only {
        for who in &all {
            let path = dir.join(format!("{}.json5", who.stem()));
            write_new(&path, &zenoh_tls_config(&named, who, &all), false)?;
            println!("{}", path.display());
        }
        return Ok(());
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
    for who in &all {
        let stem = who.stem();
        let mut names = vec!["localhost".to_string(), "127.0.0.1".into(), stem.clone()];
        names.extend(a.san.iter().cloned());
        let mut p = CertificateParams::new(names)?;
        p.distinguished_name
            .push(DnType::CommonName, who.common_name());
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate()?;
        let cert = p.signed_by(&key, &ca_cert, &ca_key)?;
        write_new(&dir.join(format!("{stem}.pem")), &cert.pem(), false)?;
        write_new(&dir.join(format!("{stem}.key")), &key.serialize_pem(), true)?;
        write_new(
            &dir.join(format!("{stem}.json5")),
            &zenoh_tls_config(&named, who, &all),
            false,
        )?;
        println!(
            "{stem}: {0}/{stem}.pem, {0}/{stem}.key, {0}/{stem}.json5 (naming the files in {1})",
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
