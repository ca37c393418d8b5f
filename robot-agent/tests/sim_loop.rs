//! The loop on the simulated robot: fixed rate, damping without weights, policy with them.

use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
use keyest_proto::{frame, privileged};
use keyest_robot_agent::{run, AgentConfig};
use std::sync::atomic::AtomicBool;

fn cfg(seconds: f64) -> AgentConfig {
    AgentConfig {
        seconds,
        // No learner: a session with no endpoints, and so no signer to trust.
        net: keyest_net::NetConfig::default(),
        allow_unsigned_weights: true,
        ..Default::default()
    }
}

#[test]
fn without_a_trusted_key_the_agent_refuses_to_start() {
    let c = AgentConfig {
        allow_unsigned_weights: false,
        ..cfg(0.1)
    };
    let e = run(c, &AtomicBool::new(false)).unwrap_err().to_string();
    assert!(
        e.contains("--trusted-key") && e.contains("keyest keygen"),
        "{e}"
    );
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
    assert!(!r.weights_authenticated, "opted out of signatures");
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

/// Polls `f` every 10 ms for up to 5 s.
fn eventually(what: &str, mut f: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while t0.elapsed() < std::time::Duration::from_secs(5) {
        if f() {
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    panic!("not within 5 s: {what}");
}

#[test]
fn the_simulated_robot_moves_on_its_own_clock_toward_the_newest_targets() {
    use keyest_proto::wire::JointTargets;
    use keyest_robot_agent::{RobotInterface, SimRobot};
    let sim = keyest_sim::config::SimConfig::default();
    let default_rad: [f32; keyest_proto::NUM_JOINTS] =
        std::array::from_fn(|j| sim.control.default_angle_rad[j % 6]);
    let mut robot = SimRobot::new(sim, 3).expect("robot");
    let s0 = robot.read_state().expect("state");
    // Nobody sends: the robot still advances (damping), as a body does between commands.
    eventually("ten policy periods pass without a command", || {
        let s = robot.read_state().expect("state");
        s.sequence >= s0.sequence + 10 && s.stamp_s >= s0.stamp_s + 0.09
    });
    // A target for one knee: the physics follows it once sent, from the agent's thread.
    let mut target = default_rad;
    target[3] += 0.15;
    robot
        .send(&JointTargets {
            sequence: 1,
            stamp_s: 0.0,
            joint_pos_target_rad: target,
            damping: false,
            policy_version: 0,
        })
        .expect("send");
    eventually("the knee bends toward its target", || {
        let s = robot.read_state().expect("state");
        s.joint_pos_rad[3] - default_rad[3] > 0.07
    });
    assert_eq!(robot.name(), "sim");
}
