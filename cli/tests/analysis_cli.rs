//! `keyest eval`, `keyest saliency` and `keyest play` on a real weights file, and what bad input gets.

use candle_core::Device;
use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
use keyest_proto::{frame, privileged};
use std::path::PathBuf;
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("keyest-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_weights(dir: &std::path::Path) -> PathBuf {
    let w = PolicyWeights {
        model: ActorCritic::new(Variant::Key2, NetworkConfig::cpu(), 5, &Device::Cpu).unwrap(),
        frame_norm: RunningNorm::new(frame::DIM),
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: 3,
        control: None,
    };
    let p = dir.join("policy.safetensors");
    w.save(&p).unwrap();
    p
}

fn keyest(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_keyest"))
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap()
}

#[test]
fn eval_and_saliency_run_on_a_weights_file() {
    let dir = scratch("ok");
    let w = write_weights(&dir);
    let cfg = dir.join("eval.toml");
    std::fs::write(
        &cfg,
        "num_envs = 4\ntracking_duration_s = 0.3\ntraversal_time_limit_s = 0.3\n",
    )
    .unwrap();
    let out = dir.join("eval.json");
    let o = keyest(&[
        "eval",
        "--weights",
        w.to_str().unwrap(),
        "--eval-config",
        cfg.to_str().unwrap(),
        "--tracking-commands",
        "4",
        "--traversal-trials",
        "1",
        "--template-trials",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("Key2 v3: tracking RMS"), "{stdout}");
    let e: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(e["tracking"]["trials"].as_array().unwrap().len(), 4);
    assert_eq!(e["traversal"].as_array().unwrap().len(), 4);

    let s = dir.join("saliency.json");
    let o = keyest(&[
        "saliency",
        "--weights",
        w.to_str().unwrap(),
        "--samples",
        "32",
        "--steps",
        "5",
        "--num-envs",
        "4",
        "--out",
        s.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&s).unwrap()).unwrap();
    let names: Vec<&str> = r["groups"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| g["name"].as_str().unwrap())
        .collect();
    for g in ["base_lin_vel", "foot_heightmap", "latent", "command"] {
        assert!(names.contains(&g), "{names:?}");
    }
    let rel: f64 = r["importance"]["relative"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .sum();
    assert!(
        (rel - 1.0).abs() < 1e-6,
        "relative importance sums to {rel}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_gets_a_clear_error() {
    let dir = scratch("bad");
    let missing = dir.join("nothing.safetensors");
    let o = keyest(&["eval", "--weights", missing.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("nothing.safetensors"), "{err}");

    let w = write_weights(&dir);
    let cfg = dir.join("broken.toml");
    std::fs::write(&cfg, "tracking_comands = 5\n").unwrap();
    let o = keyest(&[
        "eval",
        "--weights",
        w.to_str().unwrap(),
        "--eval-config",
        cfg.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("tracking_comands"), "{err}");

    // A truncated weights file is refused, not evaluated.
    let bytes = std::fs::read(&w).unwrap();
    std::fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
    let o = keyest(&["saliency", "--weights", w.to_str().unwrap()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("policy.safetensors"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `keyest play` writes an MCAP that reads back with the simulator's channels, the command
/// script and the estimates beside their truth, stamped in Unix-epoch time; a bad script entry
/// is refused naming the format.
#[test]
fn play_records_a_command_script_to_mcap() {
    let dir = scratch("play");
    let w = write_weights(&dir);
    let mcap_path = dir.join("play.mcap");
    let o = keyest(&[
        "play",
        "--weights",
        w.to_str().unwrap(),
        "--command",
        "0.4,0,0",
        "--command",
        "0,0,0.3@0.5",
        "--seconds",
        "1",
        "--out",
        mcap_path.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&mcap_path).unwrap();
    let mut count = std::collections::BTreeMap::<String, usize>::new();
    let mut yaw_late = None;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert!(m.log_time > 1_700_000_000_000_000_000, "epoch ns");
        *count.entry(m.channel.topic.clone()).or_default() += 1;
        if m.channel.message_encoding != "json" {
            // /tf and /robot: Foxglove's protobuf schemas (decoded in the simulator's tests).
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if m.channel.topic == "/estimates" {
            let e = &v["estimates"]["base_lin_vel"];
            assert_eq!(e["estimate"].as_array().map(Vec::len), Some(3), "{v}");
            assert_eq!(e["truth"].as_array().map(Vec::len), Some(3), "{v}");
        }
        if m.channel.topic == "/command" {
            yaw_late = v["yaw_rate_rad_s"].as_f64();
        }
        if m.channel.topic == "/command" || m.channel.topic == "/estimates" {
            let schema = m
                .channel
                .schema
                .as_ref()
                .map(|s| s.data.to_vec())
                .unwrap_or_default();
            assert!(
                String::from_utf8_lossy(&schema).contains("properties"),
                "a schema with its fields"
            );
        }
    }
    for topic in [
        "/tf",
        "/joint_states",
        "/rewards",
        "/base",
        "/command",
        "/estimates",
    ] {
        assert_eq!(count.get(topic), Some(&100), "{topic}: {count:?}");
    }
    // The robot's body, sent at the start (a 1 s play: no resend).
    assert_eq!(count.get("/robot"), Some(&1), "{count:?}");
    assert!(
        yaw_late.is_some_and(|y| (y - 0.3).abs() < 1e-6),
        "the script's second segment is the last command: {yaw_late:?}"
    );
    let o = keyest(&[
        "play",
        "--weights",
        w.to_str().unwrap(),
        "--command",
        "fast",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("VX,VY,YAW"), "{err}");
}

/// `keyest play` refuses weights trained for other control constants, naming the field.
#[test]
fn play_refuses_weights_for_other_pd_gains() {
    let dir = scratch("play-gains");
    let p = write_weights(&dir);
    let mut w = PolicyWeights::load(&p, &Device::Cpu, None).unwrap();
    let mut control = keyest_sim::config::SimConfig::default().control_constants();
    control.kp_nm_rad.iter_mut().for_each(|k| *k *= 2.0);
    w.control = Some(control);
    w.save(&p).unwrap();
    let o = keyest(&["play", "--weights", p.to_str().unwrap(), "--seconds", "0.1"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("kp_nm_rad"), "{err}");
}
