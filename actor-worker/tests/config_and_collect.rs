//! The worker's config refuses bad values by name, and a chunk it collects decodes and
//! rebuilds the histories the policy acted on.

use keyest_actor_worker::{Collector, WorkerConfig};
use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
use keyest_proto::wire::TrajectoryChunk;
use keyest_proto::{frame, privileged};
use keyest_sim::config::SimConfig;
use keyest_sim::{EnvShared, VecEnv};

#[test]
fn bad_configs_are_refused_by_name() {
    let dir = std::env::temp_dir().join(format!("keyest-worker-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let p = dir.join("w.toml");
    std::fs::write(&p, "num_envz = 4\n").expect("write");
    let e = WorkerConfig::from_file(&p).unwrap_err().to_string();
    assert!(e.contains("num_envz"), "{e}");
    let cfg = WorkerConfig {
        worker_id: "a/b".into(),
        ..Default::default()
    };
    assert!(cfg.validate().unwrap_err().contains("worker id"));
    let cfg = WorkerConfig {
        num_envs: 0,
        ..Default::default()
    };
    assert!(cfg.validate().unwrap_err().contains("num_envs"));
    assert!(WorkerConfig::default().validate().is_ok());
}

#[test]
fn a_collected_chunk_round_trips_and_continues_the_last_one() {
    let mut sim = SimConfig::default();
    sim.terrain.kind = keyest_sim::config::TerrainKind::Flat;
    let shared = EnvShared::wukong4(sim).expect("model");
    let env = VecEnv::new(shared, 2, 3).expect("env");
    let cfg = WorkerConfig {
        num_envs: 2,
        steps_per_chunk: 5,
        ..Default::default()
    };
    let mut c = Collector::new(env, &cfg);
    assert!(c.collect_chunk("w").is_err(), "no weights, no chunk");
    let model = ActorCritic::new(
        Variant::Key2,
        NetworkConfig::cpu(),
        0,
        &candle_core::Device::Cpu,
    )
    .expect("model");
    c.set_policy(
        PolicyWeights {
            model,
            frame_norm: RunningNorm::new(frame::DIM),
            privileged_norm: RunningNorm::new(privileged::DIM),
            policy_version: 7,
            control: None,
        },
        42,
    );
    let a = c.collect_chunk("w").expect("chunk");
    let b = c.collect_chunk("w").expect("chunk");
    let a2 = TrajectoryChunk::decode(&a.encode()).expect("valid on the wire");
    assert_eq!(a2, a);
    assert_eq!(
        (a.policy_version, a.learner_session, a.sequence),
        (7, 42, 0)
    );
    assert_eq!(b.sequence, 1);
    // The second chunk starts where the first ended: its first frame is the first's last,
    // and its 49 frames before end with the first chunk's frames (no episode ended here).
    let n = 2;
    let last = &a.frames[5 * n * frame::DIM..];
    assert_eq!(&b.frames[..n * frame::DIM], last);
    if !a.terminated.iter().chain(&a.truncated).any(|&d| d) {
        let b0 = &b.history_before[..(frame::HISTORY_LEN - 1) * frame::DIM];
        let a_env0_frame4 = &a.frames[4 * n * frame::DIM..4 * n * frame::DIM + frame::DIM];
        assert_eq!(&b0[b0.len() - frame::DIM..], a_env0_frame4);
    }
}
