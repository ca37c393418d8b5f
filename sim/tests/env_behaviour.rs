//! Episode mechanics on real rapier worlds: termination, randomization, seeding, vector env,
//! contact forces, configuration and recording.
mod common;
use common::*;
use keyest_proto::{frame, privileged, NUM_JOINTS};
use keyest_record::messages::{FrameTransforms, SceneUpdate};
use keyest_record::Decode;
use keyest_sim::config::{SimConfig, TerrainKind};
use keyest_sim::env::{EndReason, EnvShared};
use keyest_sim::record::Recorder;
use keyest_sim::rewards::TERM_NAMES;
use keyest_sim::vec_env::VecEnv;
use keyest_sim::Env;
use rand::{Rng, SeedableRng};

fn stiff_feedback_cfg() -> SimConfig {
    let mut cfg = flat_nominal();
    keyest_sim::stand_in::stiffen(&mut cfg);
    cfg
}

#[test]
fn forbidden_contact_ends_the_episode_as_a_failure() {
    let mut cfg = flat_nominal();
    // Only contacts may end it: no fall test.
    cfg.episode.fall_height_m = 0.0;
    cfg.episode.fall_tilt_rad = 3.2;
    let mut env = env_with(cfg, 4);
    for _ in 0..1000 {
        let r = env.step(&[0.0; NUM_JOINTS]).expect("step");
        if let Some(ep) = r.episode {
            assert_eq!(ep.reason, EndReason::ForbiddenContact);
            assert!(r.terminated && !r.truncated);
            assert!(ep.length_steps < 1000);
            assert_eq!(env.step_in_episode(), 0, "the env reset itself");
            return;
        }
    }
    panic!("the falling robot never touched the ground with a forbidden link");
}

#[test]
fn time_out_is_flagged_apart_from_failure() {
    let mut cfg = stiff_feedback_cfg();
    cfg.episode.length_s = 0.5;
    let mut env = env_with(cfg, 5);
    for i in 1..=50 {
        let t = ankle_feedback_targets(&env, 1.0, 0.1);
        env.step_physics(&t);
        let r = env.finish_step_with(&[0.0; NUM_JOINTS]).expect("step");
        if i < 50 {
            assert!(r.episode.is_none(), "ended early at {i}");
        } else {
            let ep = r.episode.expect("episode ends at 0.5 s");
            assert_eq!(ep.reason, EndReason::TimeOut);
            assert!(r.truncated && !r.terminated);
            assert_eq!(ep.length_steps, 50);
            let sum: f32 = ep.term_sums.iter().sum();
            assert!(
                (sum - ep.return_sum).abs() < 1e-3,
                "per-term sums add up to the return"
            );
        }
    }
}

#[test]
fn standing_feet_carry_the_robot_weight() {
    let mut env = env_with(stiff_feedback_cfg(), 6);
    for _ in 0..200 {
        let t = ankle_feedback_targets(&env, 1.0, 0.1);
        env.step_physics(&t);
        env.finish_step_with(&[0.0; NUM_JOINTS]).expect("step");
    }
    let fz: f32 = env.foot_force_n.iter().map(|f| f[2]).sum();
    let weight = env.physics().mass_kg() * env.config().physics.gravity_m_s2;
    assert!(
        (fz - weight).abs() < 0.03 * weight,
        "feet {fz} N vs weight {weight} N"
    );
}

/// Flat ground with the paper's randomization (every other setting the default).
fn flat_randomized() -> SimConfig {
    SimConfig {
        terrain: keyest_sim::config::TerrainConfig {
            kind: TerrainKind::Flat,
            ..Default::default()
        },
        ..Default::default()
    }
}

#[test]
fn randomized_parameters_stay_in_range_and_reach_the_physics() {
    let cfg = flat_randomized();
    let r = cfg.randomization.clone();
    let shared = EnvShared::wukong4(cfg).expect("shared");
    let nominal_mass = shared.model.total_mass_kg();
    let mut env = Env::new(shared, 7).expect("env");
    let mut seen_latency = [false; 3];
    let (mut lo_pay, mut hi_pay) = (f32::MAX, f32::MIN);
    for _ in 0..200 {
        env.reset().expect("reset");
        let p = *env.params();
        let rp = p.robot;
        let inside = |v: f32, r: [f32; 2]| v >= r[0] && v <= r[1];
        assert!(inside(rp.payload_kg, r.payload_kg));
        assert!(inside(rp.friction, r.friction));
        assert!(inside(rp.motor_strength, r.motor_strength));
        assert!(inside(rp.kp_factor, r.kp_factor));
        assert!(inside(rp.kd_factor, r.kd_factor));
        for a in 0..3 {
            assert!(rp.base_com_offset_m[a].abs() <= r.base_com_offset_m);
        }
        assert!(p.latency_steps <= 2);
        seen_latency[p.latency_steps] = true;
        lo_pay = lo_pay.min(rp.payload_kg);
        hi_pay = hi_pay.max(rp.payload_kg);
        // The world carries them: foot friction and total mass.
        assert_eq!(env.physics().friction(), rp.friction);
        assert!((env.physics().mass_kg() - (nominal_mass + rp.payload_kg)).abs() < 1e-3);
        let (kp, _) = env.physics().gains(2);
        assert!((kp - 240.0 * rp.kp_factor).abs() < 1e-3);
    }
    assert!(
        seen_latency.iter().all(|&s| s),
        "every latency 0..=2 occurs"
    );
    assert!(
        lo_pay < 0.0 && hi_pay > 10.0,
        "payload spans its range: {lo_pay}..{hi_pay}"
    );
}

#[test]
fn randomization_scale_shrinks_every_range_about_the_nominal_robot() {
    let cfg = flat_randomized();
    let r = cfg.randomization.clone();
    let shared = EnvShared::wukong4(cfg).expect("shared");
    let mut env = Env::new(shared, 3).expect("env");
    // Scale 0: the nominal robot, whatever the configured ranges.
    env.set_randomization_scale(0.0);
    for _ in 0..5 {
        env.reset().expect("reset");
        assert_eq!(
            env.params().robot,
            keyest_sim::physics::RobotParams::default()
        );
        assert_eq!(env.params().latency_steps, 0);
    }
    // Scale 0.5: half of each range on each side of nominal, and the half ranges are used.
    env.set_randomization_scale(0.5);
    let half = |range: [f32; 2], nominal: f32| {
        [
            nominal + 0.5 * (range[0] - nominal),
            nominal + 0.5 * (range[1] - nominal),
        ]
    };
    let pay = half(r.payload_kg, 0.0);
    let fr = half(r.friction, 1.0);
    let (mut lo_pay, mut hi_pay, mut max_com) = (f32::MAX, f32::MIN, 0.0f32);
    let mut latency_count = [0usize; 3];
    for _ in 0..200 {
        env.reset().expect("reset");
        let p = *env.params();
        let inside = |v: f32, r: [f32; 2]| v >= r[0] - 1e-6 && v <= r[1] + 1e-6;
        assert!(inside(p.robot.payload_kg, pay), "{}", p.robot.payload_kg);
        assert!(inside(p.robot.friction, fr), "{}", p.robot.friction);
        assert!(inside(p.robot.kp_factor, half(r.kp_factor, 1.0)));
        assert!(p.latency_steps <= 2);
        latency_count[p.latency_steps] += 1;
        for a in 0..3 {
            max_com = max_com.max(p.robot.base_com_offset_m[a].abs());
        }
        lo_pay = lo_pay.min(p.robot.payload_kg);
        hi_pay = hi_pay.max(p.robot.payload_kg);
    }
    assert!(
        max_com <= 0.5 * r.base_com_offset_m + 1e-6 && max_com > 0.06,
        "{max_com}"
    );
    assert!(lo_pay < -0.5 && hi_pay > 5.0, "payload {lo_pay}..{hi_pay}");
    // Latency is not shrunk (rounding would remove it): half the episodes draw from the full
    // 0..=2 steps, the rest have none, so 0 is the most common and 2 still occurs.
    let [l0, l1, l2] = latency_count;
    assert!(l1 > 10 && l2 > 10 && l0 > l1 + l2 / 2, "{latency_count:?}");
    // Even at a tenth of the ranges some episodes run with latency.
    env.set_randomization_scale(0.1);
    let delayed = (0..200)
        .filter(|_| {
            env.reset().expect("reset");
            env.params().latency_steps > 0
        })
        .count();
    assert!(
        (3..=40).contains(&delayed),
        "{delayed} of 200 delayed at scale 0.1"
    );
    // A NaN scale is refused in favour of the full ranges, and the scale clamps to [0, 1].
    env.set_randomization_scale(f32::NAN);
    assert_eq!(env.randomization_scale(), 1.0);
    env.set_randomization_scale(7.0);
    assert_eq!(env.randomization_scale(), 1.0);
}

#[test]
fn command_scale_shrinks_the_velocity_commands_about_standing() {
    let cfg = flat_nominal();
    let c = cfg.commands.clone();
    let g = cfg.gait.clone();
    let shared = EnvShared::wukong4(cfg).expect("shared");
    let mut env = Env::new(shared, 5).expect("env");
    // Scale 0: every command is "stand", the gait signal keeps its range.
    env.set_command_scale(0.0);
    for _ in 0..5 {
        env.reset().expect("reset");
        let cmd = env.command;
        assert_eq!(
            [cmd.lin_vel_x_m_s, cmd.lin_vel_y_m_s, cmd.yaw_rate_rad_s],
            [0.0; 3]
        );
        assert!(
            cmd.gait_frequency_hz >= g.frequency_hz[0]
                && cmd.gait_frequency_hz <= g.frequency_hz[1]
        );
    }
    // Scale 0.5: half of each range, and the half ranges are reached.
    env.set_command_scale(0.5);
    let (mut lo_x, mut hi_x) = (f32::MAX, f32::MIN);
    for _ in 0..200 {
        env.reset().expect("reset");
        let cmd = env.command;
        let inside = |v: f32, r: [f32; 2]| v >= 0.5 * r[0] - 1e-6 && v <= 0.5 * r[1] + 1e-6;
        assert!(inside(cmd.lin_vel_x_m_s, c.lin_vel_x_m_s), "{cmd:?}");
        assert!(inside(cmd.lin_vel_y_m_s, c.lin_vel_y_m_s), "{cmd:?}");
        assert!(inside(cmd.yaw_rate_rad_s, c.yaw_rate_rad_s), "{cmd:?}");
        lo_x = lo_x.min(cmd.lin_vel_x_m_s);
        hi_x = hi_x.max(cmd.lin_vel_x_m_s);
    }
    assert!(
        lo_x < 0.4 * c.lin_vel_x_m_s[0] && hi_x > 0.4 * c.lin_vel_x_m_s[1],
        "forward commands span the half range: {lo_x}..{hi_x}"
    );
    // NaN means the full ranges; the scale clamps to [0, 1].
    env.set_command_scale(f32::NAN);
    assert_eq!(env.command_scale(), 1.0);
    env.set_command_scale(-2.0);
    assert_eq!(env.command_scale(), 0.0);
}

fn rollout(seed: u64, steps: usize) -> Vec<f32> {
    let mut cfg = SimConfig::default();
    cfg.terrain.levels = 3;
    cfg.terrain.max_init_level = 2;
    let shared = EnvShared::wukong4(cfg).expect("shared");
    let mut env = Env::new(shared, seed).expect("env");
    let mut rng = rand_pcg::Pcg64::seed_from_u64(99);
    let mut out = Vec::new();
    for _ in 0..steps {
        let a: Vec<f32> = (0..NUM_JOINTS).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let r = env.step(&a).expect("step");
        out.extend_from_slice(env.frame());
        out.extend_from_slice(env.privileged());
        out.push(r.reward);
    }
    out
}

#[test]
fn one_seed_gives_one_trajectory() {
    let a = rollout(11, 150);
    let b = rollout(11, 150);
    assert_eq!(a, b, "same seed, same actions: bit-identical");
    let c = rollout(12, 150);
    assert_ne!(
        a, c,
        "another seed differs (randomization, noise, commands)"
    );
}

#[test]
fn vec_env_steps_in_parallel_resets_and_is_reproducible() {
    let mut cfg = flat_nominal();
    cfg.episode.length_s = 0.3;
    let run = || {
        let shared = EnvShared::wukong4(cfg.clone()).expect("shared");
        let mut v = VecEnv::new(shared, 4, 21).expect("vec");
        let mut episodes = 0;
        let mut last = None;
        for _ in 0..40 {
            let s = v.step(&[0.1; 4 * NUM_JOINTS]).expect("step");
            assert_eq!(s.frames.len(), 4 * frame::DIM);
            assert_eq!(s.privileged.len(), 4 * privileged::DIM);
            episodes += s.episodes.len();
            for (i, ep) in &s.episodes {
                assert!(s.truncated[*i] || s.terminated[*i]);
                assert!(ep.length_steps <= 30);
            }
            last = Some(s.frames);
        }
        (episodes, last)
    };
    let (n1, f1) = run();
    let (n2, f2) = run();
    assert!(n1 >= 4, "every env timed out at least once: {n1}");
    assert_eq!((n1, f1), (n2, f2));
    let shared = EnvShared::wukong4(cfg.clone()).expect("shared");
    let mut v = VecEnv::new(shared, 2, 0).expect("vec");
    let e = v.step(&[0.0; 5]).unwrap_err().to_string();
    assert!(e.contains("5") && e.contains("24"), "{e}");
}

#[test]
fn nan_actions_never_reach_the_physics() {
    let mut env = env_with(flat_nominal(), 8);
    let mut a = [0.0; NUM_JOINTS];
    a[3] = f32::NAN;
    a[5] = f32::INFINITY;
    let r = env.step(&a).expect("step");
    assert!(r.reward.is_finite());
    assert!(env.frame().iter().all(|v| v.is_finite()));
    assert!(env.target_rad().iter().all(|v| v.is_finite()));
}

#[test]
fn malformed_config_is_rejected_naming_the_field() {
    let e = SimConfig::from_toml_str("[physics]\ndt_seconds = 0.001\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("dt_seconds"), "unknown key: {e}");
    let e = SimConfig::from_toml_str("[physics]\nsubsteps = \"ten\"\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("substeps"), "wrong type: {e}");
    let e = SimConfig::from_toml_str("[physics]\ndt_s = -0.001\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("physics.dt_s"), "out of range: {e}");
    let e = SimConfig::from_toml_str("[randomization]\nfriction = [1.5, 0.2]\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("randomization.friction"), "{e}");
    let e = SimConfig::from_toml_str("[rewards.lin_vel]\nalpha = 0.1\nsigma = 0.0\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("rewards.lin_vel.sigma"), "{e}");
    let e = SimConfig::from_toml_str("[terrain]\nkind = \"moon\"\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("moon") || e.contains("kind"), "{e}");
    let e = SimConfig::from_toml_str("[physics]\nbackend = \"mujoco\"\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("mujoco") && e.contains("native") && e.contains("rapier"),
        "{e}"
    );
    let e = SimConfig::from_toml_str("[physics]\ncontact_iterations = 0\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("physics.contact_iterations"), "{e}");
    // The shipped default file parses to the defaults.
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml");
    assert_eq!(
        SimConfig::from_file(&shipped).expect("default.toml"),
        SimConfig::default()
    );
    // And a round trip through TOML keeps every value.
    let again =
        SimConfig::from_toml_str(&SimConfig::default().to_toml(), "roundtrip").expect("roundtrip");
    assert_eq!(again, SimConfig::default());
}

#[test]
fn an_episode_recording_reads_back_with_the_mcap_crate() {
    let mut env = env_with(flat_nominal(), 9);
    let dir = std::env::temp_dir().join(format!("keyest-sim-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let path = dir.join("episode.mcap");
    let mut rec =
        Recorder::create(keyest_record::Sinks::file(&path), env.model(), &[]).expect("create");
    let dt = env.config().policy_dt_s() as f64;
    for i in 0..25 {
        let r = env.step(&[0.0; NUM_JOINTS]).expect("step");
        rec.record(&env, (i + 1) as f64 * dt, Some(r.reward))
            .expect("record");
    }
    rec.finish().expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let mut per_topic = std::collections::BTreeMap::<String, usize>::new();
    let (mut tf_links, mut scene) = (0, None);
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        *per_topic.entry(m.channel.topic.clone()).or_default() += 1;
        // Unix-epoch log times (after 2023-11), not time since the start.
        assert!(m.log_time > 1_700_000_000_000_000_000, "{}", m.log_time);
        let schema = m.channel.schema.as_ref().expect("a schema");
        match m.channel.topic.as_str() {
            // Foxglove's typed schemas, protobuf with the descriptors in the file.
            "/tf" => {
                assert_eq!(schema.name, "foxglove.FrameTransforms");
                assert_eq!(m.channel.message_encoding, "protobuf");
                let tf = FrameTransforms::decode(&m.data[..]).expect("FrameTransforms");
                tf_links = tf.transforms.len();
                assert_eq!(tf.transforms[0].parent_frame_id, "world");
                let stamp = tf.transforms[0].timestamp.expect("stamped");
                assert_eq!(stamp.total_nanos(), m.log_time);
            }
            "/robot" => {
                assert_eq!(schema.name, "foxglove.SceneUpdate");
                scene = Some(SceneUpdate::decode(&m.data[..]).expect("SceneUpdate"));
            }
            topic => {
                assert_eq!(m.channel.message_encoding, "json", "{topic}");
                let v: serde_json::Value = serde_json::from_slice(&m.data).expect("json");
                // Every field a message carries is declared in its channel's schema.
                let schema: serde_json::Value =
                    serde_json::from_slice(&schema.data).expect("schema json");
                for key in v.as_object().expect("an object").keys() {
                    assert!(
                        schema["properties"].get(key).is_some(),
                        "{topic}: {key} is not in its schema"
                    );
                }
                if topic == "/rewards" {
                    for name in TERM_NAMES {
                        assert!(v["terms"][name].is_number(), "{name}");
                    }
                }
            }
        }
    }
    for topic in ["/tf", "/joint_states", "/rewards", "/base"] {
        assert_eq!(per_topic.get(topic), Some(&25), "{topic}: {per_topic:?}");
    }
    // The body is sent once at the start (0.5 s of steps: no resend yet), one entity per body,
    // each drawn in its own frame with the URDF's primitives.
    assert_eq!(per_topic.get("/robot"), Some(&1), "{per_topic:?}");
    let scene = scene.expect("a /robot message");
    assert_eq!(scene.entities.len(), env.model().bodies.len());
    let shapes: usize = env.model().bodies.iter().map(|b| b.collisions.len()).sum();
    let drawn: usize = scene
        .entities
        .iter()
        .map(|e| e.cubes.len() + e.cylinders.len() + e.spheres.len())
        .sum();
    assert_eq!(drawn, shapes);
    for (e, body) in scene.entities.iter().zip(&env.model().bodies) {
        assert_eq!(e.frame_id, body.name);
        assert!(e.frame_locked);
    }
    assert_eq!(tf_links, 13);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn spawn_is_at_the_default_pose_and_torques_respect_effort_limits() {
    let mut env = env_with(flat_nominal(), 10);
    let d = env.config().control.default_angle_rad;
    let js = env.joint_state();
    for k in 0..NUM_JOINTS {
        assert!(
            (js.pos_rad[k] - d[k % 6]).abs() < 1e-5,
            "joint {k}: {}",
            js.pos_rad[k]
        );
        assert_eq!(js.vel_rad_s[k], 0.0);
    }
    // A target far outside the range saturates every joint at its URDF effort.
    let far = [10.0; NUM_JOINTS];
    let tau = env.physics().pd_torques(&js, &far);
    for (k, t) in tau.iter().enumerate() {
        assert_eq!(*t, env.physics().joint_limits(k).effort_nm, "joint {k}");
    }
    // During a violent episode the applied torques never exceed the limits.
    let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
    for _ in 0..200 {
        let a: Vec<f32> = (0..NUM_JOINTS)
            .map(|_| rng.gen_range(-10.0..10.0))
            .collect();
        env.step(&a).expect("step");
        for k in 0..NUM_JOINTS {
            assert!(env.torque_nm[k].abs() <= env.physics().joint_limits(k).effort_nm + 1e-4);
        }
    }
}

/// Runs pure PD until the episode ends; returns the base path and the episode.
/// `margin` sets both proximity culling (m) and joint-limit activation (rad).
fn fall_with_culling(margin: f32) -> (Vec<[f32; 3]>, keyest_sim::EpisodeInfo, usize) {
    let mut cfg = flat_nominal();
    cfg.physics.proximity_culling_m = margin;
    cfg.physics.joint_limit_margin_rad = margin;
    cfg.episode.fall_height_m = 0.0;
    cfg.episode.fall_tilt_rad = 3.2;
    let mut env = env_with(cfg, 13);
    let mut path = Vec::new();
    let mut fewest_active = usize::MAX;
    for _ in 0..2000 {
        let r = env.step(&[0.0; NUM_JOINTS]).expect("step");
        if let Some(ep) = r.episode {
            return (path, ep, fewest_active);
        }
        fewest_active = fewest_active.min(env.physics().active_link_colliders());
        path.push(env.base_state().0.translation.to_array());
    }
    panic!("never ended");
}

#[test]
fn culling_and_limit_activation_change_nothing_but_speed() {
    let (full, ep_full, active_full) = fall_with_culling(0.0);
    let (culled, ep_culled, active_culled) = fall_with_culling(0.1);
    assert_eq!(ep_full.reason, EndReason::ForbiddenContact);
    assert_eq!(ep_culled.reason, ep_full.reason);
    let max_dev = full
        .iter()
        .zip(&culled)
        .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
        .fold(0.0f32, f32::max);
    eprintln!(
        "lengths {} vs {}, max base deviation {max_dev} m",
        ep_full.length_steps, ep_culled.length_steps
    );
    assert_eq!(ep_culled.length_steps, ep_full.length_steps);
    // Parking a collider re-sums its body's (unchanged) mass properties: float-level
    // differences that a chaotic fall grows to about a millimetre.
    assert!(max_dev < 5e-3, "culling moved the base by {max_dev} m");
    // Culling really parked colliders while the robot was up, and none without it: the 19
    // non-sole colliders (torso, arms, hands, ilia, thighs, shanks).
    assert_eq!(active_full, 19);
    assert!(
        active_culled < 8,
        "{active_culled} of 19 active at the fewest"
    );
}

#[test]
fn joint_limits_hold_when_their_rows_are_built_on_demand() {
    let on_demand = worst_limit_violation(0.1);
    let always = worst_limit_violation(0.0);
    eprintln!("worst violation: on demand {on_demand} rad, always built {always} rad");
    assert!(
        on_demand <= always + 0.02,
        "on demand {on_demand} vs always {always}"
    );
    assert!(
        on_demand < 0.1,
        "a joint went {on_demand} rad past its limit"
    );
}

fn worst_limit_violation(margin_rad: f32) -> f32 {
    let mut cfg = flat_nominal();
    cfg.physics.joint_limit_margin_rad = margin_rad;
    // Limit rows on demand are rapier's (the native engine builds a row only within reach).
    cfg.physics.backend = keyest_sim::config::Backend::Rapier;
    let mut env = env_with(cfg, 14);
    let mut fewest = usize::MAX;
    for _ in 0..20 {
        env.step(&[0.0; NUM_JOINTS]).expect("step");
        fewest = fewest.min(
            env.physics()
                .rapier()
                .expect("rapier backend")
                .active_joint_limits(),
        );
    }
    if margin_rad > 0.0 {
        assert!(
            fewest < 12,
            "near the default pose some limits are dropped: {fewest}"
        );
    } else {
        assert_eq!(fewest, 12);
    }
    // Saturating random actions drive joints into their limits; they must hold.
    let mut rng = rand_pcg::Pcg64::seed_from_u64(6);
    let mut worst = 0.0f32;
    for _ in 0..400 {
        let a: Vec<f32> = (0..NUM_JOINTS)
            .map(|_| if rng.gen_bool(0.5) { 10.0 } else { -10.0 })
            .collect();
        env.step(&a).expect("step");
        let js = env.joint_state();
        for k in 0..NUM_JOINTS {
            let l = env.physics().joint_limits(k);
            worst = worst
                .max(l.lower_rad - js.pos_rad[k])
                .max(js.pos_rad[k] - l.upper_rad);
        }
    }
    worst
}

/// An episode reports the randomization scale its robot was drawn at, not the one set while it
/// ran: a curriculum that raises the scale judges the new scale by episodes run under it.
#[test]
fn an_episode_reports_the_randomization_scale_it_was_drawn_at() {
    let shared = EnvShared::wukong4(flat_randomized()).expect("shared");
    let mut env = Env::new(shared, 11).expect("env");
    env.set_randomization_scale(0.3);
    env.reset().expect("reset");
    assert_eq!(env.params().randomization_scale, 0.3);
    env.set_randomization_scale(0.8);
    let ended = (0..3000)
        .find_map(|_| env.step(&[0.0; 12]).expect("step").episode)
        .expect("an unpowered robot falls within 30 s");
    assert_eq!(ended.randomization_scale, 0.3);
    // The next episode is drawn at the new scale.
    assert_eq!(env.params().randomization_scale, 0.8);
}

#[test]
fn an_episode_reports_the_command_scale_it_began_at() {
    let shared = EnvShared::wukong4(flat_randomized()).expect("shared");
    let mut env = Env::new(shared, 12).expect("env");
    env.set_command_scale(0.4);
    env.reset().expect("reset");
    env.set_command_scale(0.9);
    let ended = (0..3000)
        .find_map(|_| env.step(&[0.0; 12]).expect("step").episode)
        .expect("an unpowered robot falls within 30 s");
    assert_eq!(ended.command_scale, 0.4);
    let next = (0..3000)
        .find_map(|_| env.step(&[0.0; 12]).expect("step").episode)
        .expect("and falls again");
    assert_eq!(next.command_scale, 0.9);
}

/// A config that extends another takes the base's values and overrides its own, table by
/// table; a cycle and a missing base are errors naming the file.
#[test]
fn a_config_extends_its_base_and_overrides_only_what_it_sets() {
    let dir = std::env::temp_dir().join(format!("keyest-sim-extends-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("sub")).expect("tmp dir");
    std::fs::write(
        dir.join("base.toml"),
        "[physics]\ndt_s = 0.002\nsubsteps = 5\n[episode]\nlength_s = 7.0\n",
    )
    .expect("write");
    std::fs::write(
        dir.join("sub/recipe.toml"),
        "extends = \"../base.toml\"\n[physics]\nsubsteps = 4\n",
    )
    .expect("write");
    let c = SimConfig::from_file(&dir.join("sub/recipe.toml")).expect("overlay");
    assert_eq!(c.physics.substeps, 4, "the recipe's own value");
    assert_eq!(c.physics.dt_s, 0.002, "the base's value in the same table");
    assert_eq!(c.episode.length_s, 7.0, "the base's table");
    assert_eq!(
        c.terrain,
        SimConfig::default().terrain,
        "defaults below both"
    );
    std::fs::write(dir.join("a.toml"), "extends = \"b.toml\"\n").expect("write");
    std::fs::write(dir.join("b.toml"), "extends = \"a.toml\"\n").expect("write");
    let e = SimConfig::from_file(&dir.join("a.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("cycle"), "{e}");
    std::fs::write(dir.join("orphan.toml"), "extends = \"gone.toml\"\n").expect("write");
    let e = SimConfig::from_file(&dir.join("orphan.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("gone.toml"), "{e}");
}

#[test]
fn staggered_clocks_spread_the_first_time_outs_and_leave_later_episodes_whole() {
    let mut cfg = flat_nominal();
    cfg.episode.length_s = 0.3;
    let shared = EnvShared::wukong4(cfg).expect("shared");
    let n = 8;
    let mut v = VecEnv::new(shared, n, 5).expect("vec");
    v.stagger_episode_clocks();
    let mut first = vec![None; n];
    let mut second = vec![None; n];
    for _ in 0..60 {
        let s = v.step(&[0.0; 8 * NUM_JOINTS]).expect("step");
        for (i, ep) in s.episodes {
            assert_eq!(ep.reason, EndReason::TimeOut, "env {i} stands for 0.3 s");
            let slot = if first[i].is_none() {
                &mut first
            } else {
                &mut second
            };
            slot[i].get_or_insert(ep.length_steps);
        }
    }
    let first: Vec<usize> = first
        .into_iter()
        .map(|l| l.expect("a first episode"))
        .collect();
    assert!(first.iter().all(|&l| (1..=30).contains(&l)), "{first:?}");
    let distinct: std::collections::BTreeSet<_> = first.iter().collect();
    assert!(
        distinct.len() >= 4,
        "first time-outs spread over the episode: {first:?}"
    );
    for l in second {
        assert_eq!(
            l,
            Some(30),
            "after the first reset an episode runs its whole length"
        );
    }
}

#[test]
fn single_axis_commands_give_each_direction_its_share_and_zero_leaves_the_box_as_it_was() {
    let mut cfg = flat_nominal();
    let box_commands = |cfg: &keyest_sim::config::SimConfig| {
        let mut env = Env::new(EnvShared::wukong4(cfg.clone()).expect("shared"), 9).expect("env");
        (0..400)
            .map(|_| {
                env.reset().expect("reset");
                let c = env.command;
                [c.lin_vel_x_m_s, c.lin_vel_y_m_s, c.yaw_rate_rad_s]
            })
            .collect::<Vec<_>>()
    };
    let uniform = box_commands(&cfg);
    // Every component drawn: no command lies on an axis.
    assert!(uniform.iter().all(|c| c.iter().all(|&v| v != 0.0)));
    cfg.commands.single_axis_fraction = 0.5;
    let mixed = box_commands(&cfg);
    let on_axis: Vec<&[f32; 3]> = mixed
        .iter()
        .filter(|c| c.iter().filter(|&&v| v == 0.0).count() == 2)
        .collect();
    let share = on_axis.len() as f32 / mixed.len() as f32;
    assert!((0.4..0.6).contains(&share), "single-axis share {share}");
    let count = |f: &dyn Fn(&[f32; 3]) -> bool| on_axis.iter().filter(|c| f(c)).count();
    let per_kind = [
        count(&|c| c[0] > 0.0),
        count(&|c| c[0] < 0.0),
        count(&|c| c[1] != 0.0),
        count(&|c| c[2] != 0.0),
    ];
    for (k, n) in per_kind.iter().enumerate() {
        assert!(
            (25..=75).contains(n),
            "direction {k}: {n} of {} (forward, backward, lateral, yaw)",
            on_axis.len()
        );
    }
    let r = &cfg.commands;
    assert!(mixed
        .iter()
        .all(|c| c[0] >= r.lin_vel_x_m_s[0] && c[0] <= r.lin_vel_x_m_s[1]));
    // A fraction past 1 is refused, naming the field.
    cfg.commands.single_axis_fraction = 1.5;
    let e = cfg.validate().unwrap_err().to_string();
    assert!(e.contains("single_axis_fraction"), "{e}");
}
