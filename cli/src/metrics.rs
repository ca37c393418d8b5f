//! `keyest metrics`: a running learner's live metrics (`keyest/<run>/metrics/**`, answered
//! by Zenoh query) as tables.

use crate::args::RunName;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use keyest_learner::metrics::IterationMetrics;
use keyest_net::zenoh::Wait;
use keyest_net::NetConfig;
use keyest_proto::keys;
use std::time::Duration;

/// `--item`: which of the learner's metrics.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum Item {
    /// The last iteration's row and the weights version.
    Latest,
    /// The last iterations' rows.
    History,
    /// Per worker: liveness, chunks, samples, policy lag, drops.
    Workers,
    /// Chunks dropped, by reason.
    Dropped,
    /// Every item.
    All,
}

impl Item {
    fn key_name(self) -> &'static str {
        match self {
            Item::Latest => "latest",
            Item::History => "history",
            Item::Workers => "workers",
            Item::Dropped => "dropped",
            Item::All => "all",
        }
    }
}

/// Where a tool (`metrics`, `status`) asks: one learner or router, as a Zenoh client.
#[derive(Args, Debug)]
pub struct ToolNet {
    /// The learner's (or a router's) endpoint.
    #[arg(long, env = "KEYEST_ZENOH_CONNECT", default_value = keyest_net::DEFAULT_LEARNER_ENDPOINT)]
    connect: String,
    /// Zenoh config file (JSON5) for the session, e.g. a role's mutual-TLS config from
    /// `keyest certs`.
    #[arg(long, env = "ZENOH_CONFIG")]
    zenoh_config: Option<std::path::PathBuf>,
}

impl ToolNet {
    /// A client session that gives up when nothing takes the connection within 5 s.
    fn session(&self) -> Result<keyest_net::zenoh::Session> {
        keyest_net::open_client(
            &NetConfig {
                connect: vec![self.connect.clone()],
                zenoh_config: self.zenoh_config.clone(),
                ..Default::default()
            },
            TOOL_CONNECT_TIMEOUT,
        )
        .with_context(|| format!("nothing answered at {}", self.connect))
    }
}

/// How long a tool waits for the learner or router it asks to take the connection.
const TOOL_CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(Args, Debug)]
pub struct Metrics {
    #[command(flatten)]
    run: RunName,
    #[command(flatten)]
    net: ToolNet,
    /// Which metrics.
    #[arg(long, value_enum, default_value = "all")]
    item: Item,
    /// Print the raw JSON instead of tables.
    #[arg(long)]
    json: bool,
}

pub fn metrics(a: Metrics) -> Result<()> {
    let run = a.run.run.unwrap_or_else(|| "local".into());
    keys::check_chunk("run name", &run).map_err(anyhow::Error::msg)?;
    let session = a.net.session()?;
    let key = match a.item {
        Item::All => keys::metrics_query(&run),
        item => keys::metrics_item(&run, item.key_name()),
    };
    // Wait for the connection, then ask; a learner answers within milliseconds.
    let mut answers = query_json(&session, &key, 20)?;
    if answers.is_empty() {
        anyhow::bail!(
            "no learner answered {key} via {} (is it running?)",
            a.net.connect
        );
    }
    answers.sort();
    for (k, body) in answers {
        let v: serde_json::Value =
            serde_json::from_str(&body).with_context(|| format!("{k} is not JSON"))?;
        println!("== {k}");
        if a.json {
            println!("{}", serde_json::to_string_pretty(&v)?);
            continue;
        }
        print_item(k.rsplit('/').next().unwrap_or(""), &v)?;
    }
    Ok(())
}

/// The replies to a query of `key` as (key, body) pairs, asking up to `attempts` times (2 s
/// each, 250 ms apart) until something answers: a fresh session needs a moment to connect.
pub fn query_json(
    session: &keyest_net::zenoh::Session,
    key: &str,
    attempts: usize,
) -> Result<Vec<(String, String)>> {
    let mut answers = Vec::new();
    for attempt in 0..attempts {
        if attempt > 0 {
            std::thread::sleep(Duration::from_millis(250));
        }
        let replies = session
            .get(key)
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh query {key}: {e}"))?;
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                let body = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
                answers.push((s.key_expr().as_str().to_string(), body));
            }
        }
        if !answers.is_empty() {
            break;
        }
    }
    Ok(answers)
}

fn print_item(item: &str, v: &serde_json::Value) -> Result<()> {
    match item {
        "latest" => {
            println!("policy version {}", v["policy_version"]);
            if let Ok(m) = serde_json::from_value::<IterationMetrics>(v["metrics"].clone()) {
                println!("{}\n{}", IterationMetrics::header(), m.row());
            } else {
                println!("(no iteration finished yet)");
            }
        }
        "history" => {
            let h: Vec<IterationMetrics> = serde_json::from_value(v.clone())?;
            println!("{}", IterationMetrics::header());
            for m in h.iter().rev().take(10).rev() {
                println!("{}", m.row());
            }
        }
        "workers" => {
            println!(
                "{:<16} {:>5} {:>8} {:>10} {:>8} {:>10} {:>8}",
                "worker", "alive", "chunks", "samples", "lag", "samples/s", "dropped"
            );
            if let Some(map) = v.as_object() {
                for (id, w) in map {
                    let dropped: u64 = w["dropped"]
                        .as_object()
                        .map(|d| d.values().filter_map(|x| x.as_u64()).sum())
                        .unwrap_or(0);
                    println!(
                        "{:<16} {:>5} {:>8} {:>10} {:>8.2} {:>10.0} {:>8}",
                        id,
                        w["alive"],
                        w["chunks_accepted"],
                        w["samples_accepted"],
                        w["mean_policy_lag"].as_f64().unwrap_or(0.0),
                        w["samples_per_s"].as_f64().unwrap_or(0.0),
                        dropped
                    );
                }
            }
        }
        _ => println!("{}", serde_json::to_string_pretty(v)?),
    }
    Ok(())
}

#[derive(Args, Debug)]
pub struct Status {
    #[command(flatten)]
    run: RunName,
    #[command(flatten)]
    net: ToolNet,
    /// Check one process: the learner (it answers its metrics), a worker (the learner counts
    /// it alive), a robot agent (it answers its status) or the router at --connect (it takes
    /// the connection). Absent: exit 1.
    #[arg(long, value_parser = ["learner", "worker", "robot", "router"])]
    role: Option<String>,
    /// The worker's or robot's id.
    #[arg(long)]
    id: Option<String>,
    /// The id from this host's name, as `keyest worker --id-from-hostname` takes it.
    #[arg(long, conflicts_with = "id")]
    id_from_hostname: bool,
    /// Queries to try (2 s each) before giving up: a fresh session needs a moment to connect.
    #[arg(long, default_value_t = 4)]
    attempts: usize,
}

/// `keyest status`: a run's learner and workers as the learner sees them, or with `--role`
/// one process's health (exit 1 when it does not answer): what a container's health check
/// runs. Everything is a Zenoh query, so it works through routers and access control alike.
pub fn status(a: Status) -> Result<()> {
    let run = a.run.run.clone().unwrap_or_else(|| "local".into());
    keys::check_chunk("run name", &run).map_err(anyhow::Error::msg)?;
    let id = match (&a.id, a.id_from_hostname) {
        (Some(id), _) => Some(id.clone()),
        (None, true) => Some(crate::roles::hostname_id()?),
        (None, false) => None,
    };
    if let Some(id) = &id {
        keys::check_chunk("id", id).map_err(anyhow::Error::msg)?;
    }
    let session = a.net.session()?;
    let ask_with = |key: String, attempts: usize| -> Result<Option<serde_json::Value>> {
        let replies = query_json(&session, &key, attempts.max(1))?;
        Ok(replies
            .into_iter()
            .next()
            .and_then(|(_, body)| serde_json::from_str(&body).ok()))
    };
    let ask = |key: String| ask_with(key, a.attempts);
    let workers = || ask(keys::metrics_item(&run, "workers"));
    match (a.role.as_deref(), id) {
        (Some("router"), _) => {
            let deadline = std::time::Instant::now() + Duration::from_secs(2 * a.attempts as u64);
            let routers = loop {
                let n = session.info().routers_zid().wait().count();
                if n > 0 || std::time::Instant::now() >= deadline {
                    break n;
                }
                std::thread::sleep(Duration::from_millis(100));
            };
            if routers == 0 {
                anyhow::bail!("no router took the connection at {}", a.net.connect);
            }
            println!("router at {}: connected", a.net.connect);
        }
        (Some("learner"), _) => match ask(keys::metrics_item(&run, "latest"))? {
            Some(v) => println!("learner of {run}: policy version {}", v["policy_version"]),
            None => anyhow::bail!("no learner of run {run} answered via {}", a.net.connect),
        },
        (Some("worker"), Some(id)) => {
            // The learner's view of its workers follows their liveliness tokens, which reach a
            // fresh session through a router a moment after it opens: ask again until the
            // worker is seen alive or the attempts' time is up.
            // A learner that does not answer is not asked again (its query already was).
            let deadline = std::time::Instant::now() + Duration::from_secs(2 * a.attempts as u64);
            let mut view = workers()?;
            let w = loop {
                let w = view.as_ref().map(|v| v[&id].clone()).unwrap_or_default();
                let done = w["alive"].as_bool() == Some(true) || view.is_none();
                if done || std::time::Instant::now() >= deadline {
                    break w;
                }
                std::thread::sleep(Duration::from_millis(200));
                view = ask_with(keys::metrics_item(&run, "workers"), 1)?;
            };
            if w["alive"].as_bool() != Some(true) {
                anyhow::bail!("no live worker {id} in run {run} via {}", a.net.connect);
            }
            println!(
                "worker {id} of {run}: alive, {} chunks accepted",
                w["chunks_accepted"]
            );
        }
        (Some("robot"), Some(id)) => match ask(keys::robot(&id, "status"))? {
            Some(v) => println!("robot {id}: {} ({})", v["mode"], v["mode_reason"]),
            None => anyhow::bail!("no robot agent {id} answered via {}", a.net.connect),
        },
        (Some(role), _) => anyhow::bail!("--role {role} needs --id or --id-from-hostname"),
        (None, _) => {
            let latest = ask(keys::metrics_item(&run, "latest"))?;
            let Some(latest) = latest else {
                anyhow::bail!("no learner of run {run} answered via {}", a.net.connect);
            };
            println!(
                "learner of {run}: policy version {}",
                latest["policy_version"]
            );
            if let Some(map) = workers()?.as_ref().and_then(|v| v.as_object()) {
                for (id, w) in map {
                    let state = if w["alive"].as_bool() == Some(true) {
                        "alive"
                    } else {
                        "gone"
                    };
                    println!("worker {id}: {state}");
                }
            }
        }
    }
    Ok(())
}
