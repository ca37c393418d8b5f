//! Training end to end: PPO learns a small task, every variant trains on the real simulator,
//! checkpoints resume exactly and bad ones are refused.
mod common;
use candle_core::Device;
use common::{PointTask, EPISODE_STEPS};
use keyest_learner::checkpoint::CheckpointError;
use keyest_learner::{PpoConfig, Runner, TrainConfig};
use keyest_policy::{NetworkConfig, Variant};
use keyest_sim::config::{SimConfig, TerrainKind};
use keyest_sim::{EnvShared, VecEnv};

fn small_network() -> NetworkConfig {
    NetworkConfig {
        encoder_hidden: vec![64],
        decoder_hidden: vec![32],
        backbone_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        latent_dim: 8,
        init_action_std: 0.5,
    }
}

#[test]
fn ppo_solves_the_point_task() {
    let cfg = TrainConfig {
        variant: Variant::EstNet,
        network: small_network(),
        ppo: PpoConfig {
            num_envs: 32,
            steps_per_env: EPISODE_STEPS,
            learning_rate: 1e-3,
            gamma: 0.95,
            mini_batches: 4,
            learning_epochs: 5,
            ..PpoConfig::default()
        },
        seed: 1,
        iterations: 60,
        checkpoint_every: 1000,
        randomization_curriculum: Default::default(),
        command_curriculum: Default::default(),
    };
    let mut runner = Runner::new(cfg, PointTask::new(32, 3), &Device::Cpu, 0.01).unwrap();
    let first = runner.iterate(None).unwrap().mean_return;
    let mut best = first;
    for _ in 1..60 {
        best = best.max(runner.iterate(None).unwrap().mean_return);
        if best > 24.0 {
            break;
        }
    }
    eprintln!("point task: first iteration return {first:.2}, best {best:.2} of {EPISODE_STEPS}");
    assert!(first < 16.0, "the task is not trivial: {first}");
    assert!(best > 24.0, "PPO did not learn: best return {best}");
}

fn sim_env(n: usize, seed: u64) -> (VecEnv, f64) {
    let mut sim = SimConfig::default();
    sim.terrain.kind = TerrainKind::Flat;
    let dt = sim.policy_dt_s() as f64;
    let shared = EnvShared::wukong4(sim).unwrap();
    (VecEnv::new(shared, n, seed).unwrap(), dt)
}

/// Four envs on flat ground whose episodes time out after 5 steps (curriculum tests: every
/// 8-step iteration ends at least 4 episodes).
fn five_step_env() -> (VecEnv, f64) {
    let mut sim = SimConfig::default();
    sim.terrain.kind = TerrainKind::Flat;
    sim.episode.length_s = 0.05;
    let dt = sim.policy_dt_s() as f64;
    let shared = EnvShared::wukong4(sim).unwrap();
    (VecEnv::new(shared, 4, 1).unwrap(), dt)
}

fn tiny_cfg(variant: Variant) -> TrainConfig {
    TrainConfig {
        variant,
        network: small_network(),
        ppo: PpoConfig {
            num_envs: 4,
            steps_per_env: 8,
            mini_batches: 2,
            learning_epochs: 2,
            ..PpoConfig::default()
        },
        seed: 9,
        iterations: 3,
        checkpoint_every: 2,
        randomization_curriculum: Default::default(),
        command_curriculum: Default::default(),
    }
}

fn params(r: &Runner<VecEnv>) -> Vec<Vec<f32>> {
    r.ppo
        .model
        .named_parameters()
        .iter()
        .map(|(_, v)| {
            v.as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        })
        .collect()
}

#[test]
fn every_variant_trains_one_iteration_on_the_simulator() {
    for v in Variant::ALL {
        let (env, dt) = sim_env(4, 1);
        let mut r = Runner::new(tiny_cfg(v), env, &Device::Cpu, dt).unwrap();
        let before = params(&r);
        let m = r.iterate(None).unwrap().clone();
        assert!(
            m.update.value.is_finite() && m.update.surrogate.is_finite(),
            "{v}"
        );
        assert_eq!(m.estimate_rms.len(), v.estimates().len(), "{v}");
        assert_eq!(
            m.update.vae_kl > 0.0,
            v.has_latent(),
            "{v}: KL {}",
            m.update.vae_kl
        );
        let after = params(&r);
        assert_ne!(before, after, "{v}: the update changed the weights");
    }
}

#[test]
fn a_resumed_run_continues_exactly_like_an_uninterrupted_one() {
    let dir = std::env::temp_dir().join(format!("keyest-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = tiny_cfg(Variant::Key2);
    // Uninterrupted: 3 iterations (a checkpoint boundary after the 2nd).
    let (env, dt) = sim_env(4, 1);
    let mut a = Runner::new(cfg.clone(), env, &Device::Cpu, dt).unwrap();
    for _ in 0..3 {
        a.iterate(Some(&dir)).unwrap();
    }
    // Interrupted after the checkpoint at 2, resumed in a fresh runner and env.
    let (env, dt) = sim_env(4, 1);
    let mut b =
        Runner::resume(cfg.clone(), env, &Device::Cpu, dt, &dir.join("checkpoints")).unwrap();
    assert_eq!(b.iteration, 2);
    assert_eq!(b.metrics.len(), 2);
    b.iterate(None).unwrap();
    assert_eq!(
        params(&a),
        params(&b),
        "iteration 3 is bit-identical after resuming"
    );
    assert_eq!(a.ppo.learning_rate, b.ppo.learning_rate);
    assert_eq!(a.frame_norm, b.frame_norm);

    // A missing checkpoint is an error, never a silent fresh start.
    let (env, dt) = sim_env(4, 1);
    let e = Runner::resume(cfg.clone(), env, &Device::Cpu, dt, &dir.join("nowhere"))
        .err()
        .expect("refused");
    assert!(e.to_string().contains("no checkpoint"), "{e}");
    // A truncated policy file.
    let ck = dir.join("checkpoints").join(
        std::fs::read_to_string(dir.join("checkpoints/latest"))
            .unwrap()
            .trim(),
    );
    let p = ck.join("policy.safetensors");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 3]).unwrap();
    let (env, dt) = sim_env(4, 1);
    let e = Runner::resume(cfg.clone(), env, &Device::Cpu, dt, &dir.join("checkpoints"))
        .err()
        .expect("refused");
    assert!(
        e.to_string().contains("truncated") || e.to_string().contains("safetensors"),
        "{e}"
    );
    // A policy file from before the base-height field was centred: the same file less its
    // metadata key is refused, naming the migration.
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta = header.metadata().clone().unwrap();
    assert!(meta
        .remove(keyest_policy::weights::BASE_HEIGHT_REFERENCE_KEY)
        .is_some());
    let old = safetensors::serialize(st.tensors(), Some(meta)).unwrap();
    std::fs::write(&p, &old).unwrap();
    let (env, dt) = sim_env(4, 1);
    let e = Runner::resume(cfg.clone(), env, &Device::Cpu, dt, &dir.join("checkpoints"))
        .err()
        .expect("refused");
    assert!(e.to_string().contains("center_base_height.py"), "{e}");
    std::fs::write(&p, &bytes).unwrap();
    // A checkpoint of another variant.
    let (env, dt) = sim_env(4, 1);
    let e = Runner::resume(
        tiny_cfg(Variant::Key1),
        env,
        &Device::Cpu,
        dt,
        &dir.join("checkpoints"),
    )
    .err()
    .expect("refused");
    let e = e.downcast::<CheckpointError>().expect("a checkpoint error");
    assert!(
        e.to_string().contains("Key2") && e.to_string().contains("Key1"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_malformed_training_config_names_the_field() {
    let good = TrainConfig::preset(keyest_learner::Preset::Cpu, Variant::Key2).to_toml();
    assert!(TrainConfig::from_toml_str(&good, "t").is_ok());
    let e = TrainConfig::from_toml_str(&good.replace("gamma = 0.996", "gamma = 1.5"), "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("ppo.gamma"), "{e}");
    let e = TrainConfig::from_toml_str(
        &good.replace("variant = \"Key2\"", "variant = \"Key9\""),
        "t",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("Key9") || e.contains("variant"), "{e}");
    let e = TrainConfig::from_toml_str(&format!("{good}\nbogus = 1\n"), "t")
        .unwrap_err()
        .to_string();
    assert!(e.contains("bogus"), "{e}");
}

#[test]
fn the_behaviour_policy_recorded_in_a_rollout_is_the_policy_the_update_sees() {
    // Before any update, the update's recomputed log-probabilities and means must equal what
    // the runner recorded while acting: ratio 1 and KL 0 on every sample.
    let (env, dt) = sim_env(4, 2);
    let mut r = Runner::new(tiny_cfg(Variant::Key2), env, &Device::Cpu, dt).unwrap();
    let rollout = r.collect().unwrap();
    let idx: Vec<usize> = (0..rollout.len()).collect();
    let ones = vec![1.0f32; rollout.len()];
    let mut rng = <rand_pcg::Pcg64 as rand::SeedableRng>::seed_from_u64(0);
    let mb = r.ppo.minibatch(&rollout, &idx, &ones, &mut rng).unwrap();
    let l = keyest_learner::ppo::losses(&r.ppo.model, &r.ppo.cfg, &mb).unwrap();
    let kl = l.approx_kl.to_scalar::<f32>().unwrap();
    let surr = l.surrogate.to_scalar::<f32>().unwrap();
    assert!(kl.abs() < 1e-5, "KL {kl}");
    assert!(
        (surr + 1.0).abs() < 1e-4,
        "with A = 1 and ratio 1 the surrogate is -1: {surr}"
    );
}

#[test]
fn the_randomization_curriculum_widens_on_long_episodes_and_resumes_exactly() {
    // 5-step episodes in 16-step rollouts: after a checkpoint's cut each env's first episode
    // is staggered (left out of the statistics), and at least two whole ones follow.
    let mut cfg = tiny_cfg(Variant::EstNet);
    cfg.ppo.steps_per_env = 16;
    cfg.randomization_curriculum = keyest_learner::config::RandomizationCurriculumConfig {
        enabled: true,
        initial_scale: 0.0,
        step: 0.5,
        raise_at_episode_s: 0.04,
        min_episodes: 4,
        wait_for_full_commands: false,
    };
    let dir = std::env::temp_dir().join(format!("keyest-dr-curriculum-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (env, dt) = five_step_env();
    let mut a = Runner::new(cfg.clone(), env, &Device::Cpu, dt).unwrap();
    // The first episodes run on the nominal robot.
    assert!(a
        .env
        .envs()
        .iter()
        .all(|e| e.params().robot == keyest_sim::physics::RobotParams::default()));
    for _ in 0..3 {
        a.iterate(Some(&dir)).unwrap();
    }
    let scales: Vec<f64> = a.metrics.iter().map(|m| m.randomization_scale).collect();
    assert_eq!(
        scales,
        vec![0.0, 0.5, 1.0],
        "raised once per iteration, capped at 1"
    );
    assert_eq!(a.env.randomization_scale(), 1.0);
    assert!(a
        .env
        .envs()
        .iter()
        .any(|e| e.params().robot != keyest_sim::physics::RobotParams::default()));
    // Resumed from the checkpoint after iteration 2: the same scale, the same iteration 3.
    let (env, dt) = five_step_env();
    let mut b =
        Runner::resume(cfg.clone(), env, &Device::Cpu, dt, &dir.join("checkpoints")).unwrap();
    assert_eq!(b.env.randomization_scale(), 1.0);
    b.iterate(None).unwrap();
    assert_eq!(params(&a), params(&b));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_command_curriculum_widens_only_while_the_robot_tracks_and_resumes_exactly() {
    // 5-step episodes: a standing robot tracks the zero command, not a 0.5-scale one.
    let full = SimConfig::default().commands;
    let mut cfg = tiny_cfg(Variant::EstNet);
    cfg.command_curriculum = keyest_learner::config::CommandCurriculumConfig {
        enabled: true,
        initial_scale: 0.0,
        step: 0.5,
        raise_at_episode_s: 0.04,
        raise_below_rms_error_m_s: 0.15,
        min_episodes: 4,
    };
    let dir = std::env::temp_dir().join(format!("keyest-cmd-curriculum-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (env, dt) = five_step_env();
    let mut a = Runner::new(cfg.clone(), env, &Device::Cpu, dt).unwrap();
    assert!(a.env.envs().iter().all(|e| e.command.lin_vel_x_m_s == 0.0));
    for _ in 0..3 {
        a.iterate(Some(&dir)).unwrap();
    }
    let scales: Vec<f64> = a.metrics.iter().map(|m| m.command_scale).collect();
    assert_eq!(
        scales,
        vec![0.0, 0.5, 0.5],
        "raised on standing at the zero command, held once the commands ask for motion"
    );
    for e in a.env.envs() {
        let x = e.command.lin_vel_x_m_s;
        assert!(x >= 0.5 * full.lin_vel_x_m_s[0] && x <= 0.5 * full.lin_vel_x_m_s[1]);
    }
    assert!(a.env.envs().iter().any(|e| e.command.lin_vel_x_m_s != 0.0));
    // Resumed from the checkpoint after iteration 2: the same scale, the same iteration 3.
    let (env, dt) = five_step_env();
    let mut b =
        Runner::resume(cfg.clone(), env, &Device::Cpu, dt, &dir.join("checkpoints")).unwrap();
    assert_eq!(b.env.command_scale(), 0.5);
    b.iterate(None).unwrap();
    assert_eq!(params(&a), params(&b));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn checkpoints_that_cut_episodes_before_their_time_out_are_flagged() {
    let mut cfg = TrainConfig::preset(keyest_learner::Preset::Cpu, Variant::Key2);
    // The preset: 100 × 48 steps × 10 ms = 48 s between cuts, over twice a 20 s episode.
    assert!((cfg.episode_cut_interval_s(0.01) - 48.0).abs() < 1e-9);
    assert_eq!(cfg.episode_cut_warning(0.01, 20.0), None);
    // the earlier runs: every 25 iterations = 12 s, shorter than the episode itself.
    cfg.checkpoint_every = 25;
    let w = cfg.episode_cut_warning(0.01, 20.0).expect("flagged");
    assert!(w.contains("12.0 s") && w.contains("at least 84"), "{w}");
}

/// Every config the repository ships loads: training configs (most extend the preset's
/// `key2-cpu.toml`) and simulator configs, presets and recipes in `configs/` and single
/// experiments in `configs/experiments/`, each validated.
#[test]
fn every_shipped_config_loads() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut n = 0;
    for dir in [root.clone(), root.join("experiments")] {
        for entry in std::fs::read_dir(&dir).expect("configs/") {
            let p = entry.expect("entry").path();
            if p.extension().and_then(|e| e.to_str()) != Some("toml") {
                continue;
            }
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if name.starts_with("key2-") {
                let c = TrainConfig::from_file(&p).unwrap_or_else(|e| panic!("{name}: {e}"));
                assert_eq!(c.variant, keyest_policy::Variant::Key2, "{name}");
            } else {
                keyest_sim::config::SimConfig::from_file(&p)
                    .unwrap_or_else(|e| panic!("{name}: {e}"));
            }
            n += 1;
        }
    }
    assert!(n >= 20, "{n} configs");
}
