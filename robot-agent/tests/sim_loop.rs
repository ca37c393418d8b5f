//! The loop on the simulated robot: fixed rate, damping without weights, policy with them.

use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
use keyest_proto::{frame, privileged};
use keyest_robot_agent::{run, AgentConfig};
use std::sync::atomic::AtomicBool;

fn cfg(seconds: f64) -> AgentConfig {
    AgentConfig {
        seconds,
        // No learner: a session with no endpoints.
        net: keyest_net::NetConfig::default(),
        ..Default::default()
    }
}

#[test]
fn without_weights_the_loop_damps_at_its_rate() {
    let r = run(cfg(0.5), &AtomicBool::new(false)).expect("runs");
    assert!(
        (45..=51).contains(&r.ticks),
        "{} ticks in 0.5 s at 100 Hz",
        r.ticks
    );
    assert_eq!(r.damping_ticks, r.ticks);
    assert_eq!(r.mode, "damping");
    assert!(r.mode_reason.contains("no weights"), "{}", r.mode_reason);
    assert!(r.final_damping);
    assert_eq!(r.policy_version, None);
}

#[test]
fn with_weights_the_loop_runs_the_policy() {
    let dir = std::env::temp_dir().join(format!("keyest-agent-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("w.safetensors");
    PolicyWeights {
        model: ActorCritic::new(
            Variant::Key1,
            NetworkConfig::cpu(),
            3,
            &candle_core::Device::Cpu,
        )
        .expect("model"),
        frame_norm: RunningNorm::new(frame::DIM),
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: 11,
        control: None,
    }
    .save(&path)
    .expect("save");
    let mut c = cfg(1.0);
    c.weights_file = Some(path);
    let r = run(c, &AtomicBool::new(false)).expect("runs");
    assert!((95..=101).contains(&r.ticks), "{} ticks", r.ticks);
    assert_eq!(r.policy_version, Some(11));
    assert_eq!(r.mode, "policy");
    // Stopped, it leaves the robot in damping rather than at the policy's last target.
    assert!(r.final_damping);
    assert_eq!(r.inference.count as u64, r.ticks);
    assert!(
        r.inference.p50_us > 0.0 && r.inference.p50_us < 10_000.0,
        "{:?}",
        r.inference
    );
    // A missing weights file is an error naming it.
    let mut c = cfg(0.1);
    c.weights_file = Some(dir.join("missing.safetensors"));
    let e = run(c, &AtomicBool::new(false)).unwrap_err().to_string();
    assert!(e.contains("missing.safetensors"), "{e}");
}
