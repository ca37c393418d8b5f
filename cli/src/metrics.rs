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

#[derive(Args, Debug)]
pub struct Metrics {
    #[command(flatten)]
    run: RunName,
    /// The learner's (or a router's) endpoint.
    #[arg(long, env = "KEYEST_ZENOH_CONNECT", default_value = keyest_net::DEFAULT_LEARNER_ENDPOINT)]
    connect: String,
    /// Which metrics.
    #[arg(long, value_enum, default_value = "all")]
    item: Item,
    /// Zenoh config file (JSON5) for the session, e.g. a role's mutual-TLS config from
    /// `keyest certs`.
    #[arg(long, env = "ZENOH_CONFIG")]
    zenoh_config: Option<std::path::PathBuf>,
    /// Print the raw JSON instead of tables.
    #[arg(long)]
    json: bool,
}

pub fn metrics(a: Metrics) -> Result<()> {
    let run = a.run.run.unwrap_or_else(|| "local".into());
    keys::check_chunk("run name", &run).map_err(anyhow::Error::msg)?;
    let session = keyest_net::open(&NetConfig {
        listen: vec![],
        connect: vec![a.connect.clone()],
        zenoh_config: a.zenoh_config.clone(),
    })?;
    let key = match a.item {
        Item::All => keys::metrics_query(&run),
        item => keys::metrics_item(&run, item.key_name()),
    };
    // Wait for the connection, then ask; a learner answers within milliseconds.
    let mut answers = Vec::new();
    for _ in 0..20 {
        let replies = session
            .get(&key)
            .timeout(Duration::from_secs(2))
            .wait()
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                let body = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
                answers.push((s.key_expr().as_str().to_string(), body));
            }
        }
        if !answers.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    if answers.is_empty() {
        anyhow::bail!(
            "no learner answered {key} via {} (is it running?)",
            a.connect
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
