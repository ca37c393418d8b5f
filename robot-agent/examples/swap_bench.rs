//! The `swap_bench` example (`cargo run --release -p keyest-robot-agent --example swap_bench`): weight broadcast latency, from publication to swapped in at a robot agent's
//! tick, for a network preset. A publisher session plays the learner (the same message, Block
//! congestion control); the agent runs its real loop on the simulated robot in this process
//! with its own Zenoh session over loopback. Prints one JSON line.

use anyhow::Result;
use clap::Parser;
use keyest_net::zenoh::qos::CongestionControl;
use keyest_net::zenoh::Wait;
use keyest_net::NetConfig;
use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
use keyest_proto::wire::WeightsMessage;
use keyest_proto::{frame, keys, privileged};
use keyest_robot_agent::AgentConfig;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(Parser, Debug)]
struct Args {
    /// cpu or paper.
    #[arg(long, default_value = "cpu")]
    preset: String,
    #[arg(long, default_value_t = 30)]
    count: u64,
    #[arg(long, default_value_t = 300)]
    interval_ms: u64,
    #[arg(long, default_value_t = 7530)]
    port: u16,
}

fn main() -> Result<()> {
    let a = Args::parse();
    let network = match a.preset.as_str() {
        "cpu" => NetworkConfig::cpu(),
        "paper" => NetworkConfig::paper(),
        other => anyhow::bail!("unknown preset {other:?}"),
    };
    let endpoint = format!("tcp/127.0.0.1:{}", a.port);
    let publisher_session = keyest_net::open(&NetConfig {
        listen: vec![endpoint.clone()],
        connect: vec![],
        zenoh_config: None,
        mode: keyest_net::Mode::Peer,
    })?;
    let run = "swapbench";
    let publisher = publisher_session
        .declare_publisher(keys::weights(run))
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let model = ActorCritic::new(Variant::Key2, network, 0, &candle_core::Device::Cpu)?;
    let params = model.num_parameters();
    let mut weights = PolicyWeights {
        model,
        frame_norm: RunningNorm::new(frame::DIM),
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: 0,
        control: None,
    };
    let stop = AtomicBool::new(false);
    let cfg = AgentConfig {
        run: run.into(),
        robot_id: "bench".into(),
        net: NetConfig {
            listen: vec![],
            connect: vec![endpoint],
            zenoh_config: None,
            mode: keyest_net::Mode::Peer,
        },
        // The bench's publisher signs nothing: swap cost is measured without signatures.
        allow_unsigned_weights: true,
        ..Default::default()
    };
    // Where a swap's time goes, measured here once: decode (with sha256), then the file's
    // full validation and tensor loading.
    let probe = WeightsMessage::new(1, 0, "Key2", weights.to_bytes()?).encode();
    let t = std::time::Instant::now();
    let decoded = WeightsMessage::decode(&probe)?;
    let decode_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = std::time::Instant::now();
    PolicyWeights::from_bytes(&decoded.safetensors, &candle_core::Device::Cpu, None)?;
    let load_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut bytes_len = 0;
    let report = std::thread::scope(|s| -> Result<_> {
        let agent = s.spawn(|| keyest_robot_agent::run(cfg, &stop));
        std::thread::sleep(Duration::from_secs(2));
        for v in 1..=a.count {
            weights.policy_version = v;
            let msg = WeightsMessage::new(1, v, "Key2", weights.to_bytes()?);
            let b = msg.encode();
            bytes_len = b.len();
            publisher
                .put(b)
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            std::thread::sleep(Duration::from_millis(a.interval_ms));
        }
        std::thread::sleep(Duration::from_secs(1));
        stop.store(true, Ordering::Relaxed);
        agent
            .join()
            .map_err(|_| anyhow::anyhow!("agent panicked"))?
    })?;
    println!(
        "{}",
        serde_json::json!({
            "preset": a.preset,
            "parameters": params,
            "message_bytes": bytes_len,
            "published": a.count,
            "swapped": report.weights_swapped,
            "swap_latency_p50_ms": report.weight_swap_latency.p50_us / 1e3,
            "swap_latency_p99_ms": report.weight_swap_latency.p99_us / 1e3,
            "swap_latency_max_ms": report.weight_swap_latency.max_us / 1e3,
            "deadline_misses": report.deadline_misses,
            "ticks": report.ticks,
            "inference_p50_us": report.inference.p50_us,
            "decode_ms": decode_ms,
            "validate_and_load_ms": load_ms,
        })
    );
    Ok(())
}
