//! keyest-net: opens Zenoh sessions the way every keyest role needs them.
//!
//! Peer mode, multicast scouting off, explicit endpoints: on one machine the learner listens
//! on a loopback port and everyone else connects to it; across hosts (Docker) everyone
//! connects to a router or to the learner by name (`tcp/learner:7447`), because multicast
//! scouting does not cross Docker bridges (docs/cluster.md).
//!
//! Also owns the small pieces every role's process shares around the session: a rate-limited
//! warning for dropped messages, so a flood of bad input cannot flood the log, and the stop
//! flag that SIGINT and SIGTERM raise ([`stop_on_signals`]).
//!
//! Does not own: key expressions or message encodings (`keyest-proto`), nor any role's logic.

use serde::{Deserialize, Serialize};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

pub use zenoh;

/// Where a session listens and what it connects to (Zenoh locators, `tcp/HOST:PORT`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct NetConfig {
    /// Endpoints to listen on; empty listens nowhere (a pure client of `connect`).
    pub listen: Vec<String>,
    /// Endpoints to connect to (the learner or a router); retried until reachable.
    pub connect: Vec<String>,
    /// A Zenoh config file (JSON5) the session starts from: TLS certificates
    /// (`transport/link/tls`), access control and anything else Zenoh offers. keyest sets the
    /// mode, scouting and the endpoints above over it.
    pub zenoh_config: Option<std::path::PathBuf>,
    /// How the session joins the network.
    pub mode: Mode,
}

/// How a session joins a Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// A peer: it may listen, and connects straight to the learner (one machine, or a learner
    /// others can reach). Opens at once and connects whenever the other side appears.
    #[default]
    Peer,
    /// A client of a router (`keyest router`), which routes everything for it: the way to join
    /// a cluster across containers or hosts. Peers under one router must reach each other
    /// directly, which a process that listens nowhere cannot; a client need not. Waits at
    /// start until the router answers.
    Client,
}

/// The learner's default endpoint on one machine.
pub const DEFAULT_LEARNER_ENDPOINT: &str = "tcp/127.0.0.1:7447";

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("endpoint {0:?} is not a Zenoh locator like tcp/127.0.0.1:7447")]
    BadEndpoint(String),
    #[error("zenoh config {key}: {message}")]
    Config { key: &'static str, message: String },
    #[error("cannot open the Zenoh session (listen {listen:?}, connect {connect:?}): {message}")]
    Open {
        listen: Vec<String>,
        connect: Vec<String>,
        message: String,
    },
}

impl NetConfig {
    fn check(&self) -> Result<(), NetError> {
        for e in self.listen.iter().chain(&self.connect) {
            let ok = e
                .split_once('/')
                .is_some_and(|(proto, addr)| !proto.is_empty() && addr.contains(':'));
            if !ok {
                return Err(NetError::BadEndpoint(e.clone()));
            }
        }
        Ok(())
    }
}

fn json_list(v: &[String]) -> String {
    let items: Vec<String> = v.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", items.join(","))
}

/// Opens a session in `cfg.mode`. A peer's connecting endpoints are retried forever in the
/// background, so a worker started before its learner simply waits for it; a client waits in
/// here, saying so every few seconds, until its router answers.
pub fn open(cfg: &NetConfig) -> Result<zenoh::Session, NetError> {
    match cfg.mode {
        Mode::Peer => open_as(cfg, "peer", -1),
        Mode::Client => loop {
            match open_as(cfg, "client", CLIENT_RETRY_MS) {
                Err(NetError::Open { message, .. }) => {
                    tracing::warn!("waiting for a router at {:?} ({message})", cfg.connect)
                }
                other => return other,
            }
        },
    }
}

/// A client's wait for its router before it says so and tries again, ms.
const CLIENT_RETRY_MS: i64 = 5_000;

/// Opens a client session that gives up after `timeout` without a connection: for tools
/// (`keyest metrics`, `keyest status`) that ask a learner or a router one question.
pub fn open_client(cfg: &NetConfig, timeout: Duration) -> Result<zenoh::Session, NetError> {
    open_as(
        cfg,
        "client",
        timeout.as_millis().min(i64::MAX as u128) as i64,
    )
}

/// Opens a router session (`keyest router`): it routes for the clients and peers connected
/// to it, as `zenohd` does, with the same config file and endpoint handling as [`open`].
pub fn open_router(cfg: &NetConfig) -> Result<zenoh::Session, NetError> {
    open_as(cfg, "router", -1)
}

fn open_as(
    cfg: &NetConfig,
    mode: &str,
    connect_timeout_ms: i64,
) -> Result<zenoh::Session, NetError> {
    cfg.check()?;
    let mut z = match &cfg.zenoh_config {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| NetError::Config {
            key: "zenoh_config",
            message: format!("{}: {e}", p.display()),
        })?,
        None => zenoh::Config::default(),
    };
    let set = |z: &mut zenoh::Config, key: &'static str, value: &str| {
        z.insert_json5(key, value).map_err(|e| NetError::Config {
            key,
            message: e.to_string(),
        })
    };
    set(&mut z, "mode", &format!("{mode:?}"))?;
    set(&mut z, "scouting/multicast/enabled", "false")?;
    set(&mut z, "listen/endpoints", &json_list(&cfg.listen))?;
    set(&mut z, "connect/endpoints", &json_list(&cfg.connect))?;
    // How long to try unreachable endpoints (-1: forever; a peer tries in the background).
    set(
        &mut z,
        "connect/timeout_ms",
        &connect_timeout_ms.to_string(),
    )?;
    set(&mut z, "connect/exit_on_failure", "false")?;
    set(&mut z, "listen/exit_on_failure", "true")?;
    zenoh::open(z).wait().map_err(|e| NetError::Open {
        listen: cfg.listen.clone(),
        connect: cfg.connect.clone(),
        message: e.to_string(),
    })
}

/// Prints a warning at most once per `period`, counting what it suppressed in between.
#[derive(Debug)]
pub struct RateLimitedLog {
    period: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl RateLimitedLog {
    pub fn new(period: Duration) -> Self {
        Self {
            period,
            last: None,
            suppressed: 0,
        }
    }
    pub fn warn(&mut self, what: impl FnOnce() -> String) {
        let now = Instant::now();
        if self.last.is_none_or(|t| now - t >= self.period) {
            let extra = if self.suppressed > 0 {
                format!(" ({} similar suppressed)", self.suppressed)
            } else {
                String::new()
            };
            tracing::warn!("{}{extra}", what());
            self.last = Some(now);
            self.suppressed = 0;
        } else {
            self.suppressed += 1;
        }
    }
}

/// A stop flag that SIGINT and SIGTERM raise. Every role's loop watches its flag and ends
/// cleanly on it (the learner checkpoints the iteration it reached and finalizes its MCAP, the
/// robot agent commands damping, workers withdraw their liveliness token); a second signal
/// ends the process at once (exit 130), for a role stuck where it cannot look at the flag.
pub fn stop_on_signals() -> std::io::Result<Arc<AtomicBool>> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [SIGINT, SIGTERM] {
        // Registered first, so it sees the flag as the previous signal left it.
        signal_hook::flag::register_conditional_shutdown(signal, 130, stop.clone())?;
        signal_hook::flag::register(signal, stop.clone())?;
    }
    Ok(stop)
}

/// Logging for every keyest binary, to stderr: `RUST_LOG` when set (`RUST_LOG=debug`,
/// `RUST_LOG=keyest_learner=debug,zenoh=info`), else keyest's at info and Zenoh's at warn.
/// Colours only on a terminal, so log files stay plain text.
///
/// Without `RUST_LOG`, one Zenoh warning is left out: "Scouting delay elapsed before start
/// conditions are met", which a peer logs when it opens before every peer it connects to has
/// answered (in `keyest up` the roles open side by side). Nothing is lost: the peer goes on
/// connecting, and one that cannot be reached is warned about on its own ("Unable to connect").
pub fn init_logging() {
    use std::io::IsTerminal;
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let user_filter = tracing_subscriber::EnvFilter::try_from_default_env().ok();
    let quiet = user_filter.is_none().then_some(QuietStartWarning);
    let filter =
        user_filter.unwrap_or_else(|| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false);
    let _ = tracing_subscriber::registry()
        .with(filter)
        .with(quiet)
        .with(fmt)
        .try_init();
}

/// Drops Zenoh's start-condition warning.
struct QuietStartWarning;

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for QuietStartWarning {
    fn event_enabled(
        &self,
        event: &tracing::Event<'_>,
        _: tracing_subscriber::layer::Context<'_, S>,
    ) -> bool {
        let m = event.metadata();
        if *m.level() != tracing::Level::WARN
            || !m.target().starts_with("zenoh::net::runtime::orchestrator")
        {
            return true;
        }
        struct Message(bool);
        impl tracing::field::Visit for Message {
            fn record_debug(&mut self, f: &tracing::field::Field, v: &dyn std::fmt::Debug) {
                if f.name() == "message" {
                    self.0 = format!("{v:?}").starts_with("Scouting delay elapsed");
                }
            }
        }
        let mut is_it = Message(false);
        event.record(&mut is_it);
        !is_it.0
    }
}
