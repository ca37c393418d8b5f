//! The evaluation protocol: metric functions on scripted trajectories, the success criterion on
//! scripted and simulated runs, and the protocol run on a real (untrained) policy in rapier.

use candle_core::Device;
use keyest_analysis::protocol::{
    self, final_reward, orientation_deviation, template_command, EvalConfig, Rms, TraversalJudge,
    TraversalOutcome, TrialParams,
};
use keyest_learner::metrics::IterationMetrics;
use keyest_policy::{ActorCritic, NetworkConfig, PolicyWeights, RunningNorm, Variant};
use keyest_proto::{frame, privileged};
use keyest_sim::config::{SimConfig, TerrainKind};
use keyest_sim::env::EndReason;
use keyest_sim::terrain::eval as strip;
use keyest_sim::{Env, EnvShared};

fn untrained(variant: Variant) -> PolicyWeights {
    PolicyWeights {
        model: ActorCritic::new(variant, NetworkConfig::cpu(), 3, &Device::Cpu).unwrap(),
        frame_norm: RunningNorm::new(frame::DIM),
        privileged_norm: RunningNorm::new(privileged::DIM),
        policy_version: 7,
        control: None,
    }
}

#[test]
fn rms_matches_a_hand_computed_value() {
    let mut r = Rms::default();
    for x in [3.0, -4.0, 0.0, 0.0] {
        r.push(x);
    }
    // sqrt((9 + 16) / 4) = 2.5
    assert!((r.value() - 2.5).abs() < 1e-12);
    let mut other = Rms::default();
    other.push(5.0);
    r.merge(&other);
    // sqrt(50 / 5)
    assert!((r.value() - 10f64.sqrt()).abs() < 1e-12);
    assert_eq!(Rms::default().value(), 0.0);
}

#[test]
fn orientation_deviation_of_a_scripted_tilt() {
    assert_eq!(orientation_deviation([0.0, 0.0, -1.0]), 0.0);
    // Tilted by θ about x: g_b = (0, sin θ, −cos θ) → ‖g_b − (0, 0, −1)‖ = 2 sin(θ/2).
    let th = 0.3f32;
    let d = orientation_deviation([0.0, th.sin(), -th.cos()]);
    assert!((d - 2.0 * (th as f64 / 2.0).sin()).abs() < 1e-6, "{d}");
    // A scripted 4-step trajectory: two upright, two tilted by 0.3 → RMS = d / sqrt 2.
    let mut r = Rms::default();
    for g in [
        [0.0, 0.0, -1.0],
        [0.0, 0.0, -1.0],
        [0.0, th.sin(), -th.cos()],
        [0.0, -th.sin(), -th.cos()],
    ] {
        r.push(orientation_deviation(g));
    }
    assert!((r.value() - d / 2f64.sqrt()).abs() < 1e-6);
}

#[test]
fn template_has_its_steps_and_ramps() {
    assert_eq!(template_command(0.0), [0.0, 0.0]);
    assert_eq!(template_command(5.0), [0.5, 0.0]);
    assert!((template_command(20.0)[0] - 0.75).abs() < 1e-6);
    assert_eq!(template_command(27.0), [1.0, 0.0]);
    assert!((template_command(40.0)[0] + 0.25).abs() < 1e-6);
    assert_eq!(template_command(52.0), [0.0, 0.3]);
    assert_eq!(template_command(59.9), [0.0, 0.0]);
}

#[test]
fn final_reward_is_the_last_iterations_last_ten_mean() {
    let m = |it, r| IterationMetrics {
        iteration: it,
        mean_return_last10: r,
        ..Default::default()
    };
    assert_eq!(final_reward(&[m(1, 10.0), m(2, 42.5)]), Some(42.5));
    assert_eq!(final_reward(&[]), None);
}

#[test]
fn success_criterion_on_scripted_trajectories() {
    let dt = 0.01;
    // A traversal: the base advances 1 cm per step from the start line to past the goal.
    let mut j = TraversalJudge::new(strip::GOAL_X_M, 30.0, dt);
    let mut x = strip::START_X_M;
    let outcome = loop {
        x += 0.01;
        if let Some(o) = j.observe(x, None) {
            break o;
        }
    };
    match outcome {
        TraversalOutcome::Success { time_s } => {
            let expected = (strip::GOAL_X_M - strip::START_X_M) / 0.01 * dt;
            assert!((time_s - expected).abs() < 0.02, "{time_s} vs {expected}");
        }
        other => panic!("a traversal judged {other:?}"),
    }
    // A fall on the stairs at x = 5.6 m.
    let mut j = TraversalJudge::new(strip::GOAL_X_M, 30.0, dt);
    let mut x = strip::START_X_M;
    let mut outcome = None;
    for k in 0..400 {
        x += 0.01;
        let ended = (k == 360).then_some(EndReason::Fall);
        if let Some(o) = j.observe(x, ended) {
            outcome = Some(o);
            break;
        }
    }
    assert!(
        matches!(outcome, Some(TraversalOutcome::Failed { x_m }) if (x_m - 5.61).abs() < 0.01),
        "{outcome:?}"
    );
    // Standing still: the time limit decides, not a success.
    let mut j = TraversalJudge::new(strip::GOAL_X_M, 1.0, dt);
    let o = (0..200).find_map(|_| j.observe(strip::START_X_M, None));
    assert!(
        matches!(o, Some(TraversalOutcome::TimedOut { .. })),
        "{o:?}"
    );
    assert!(!o.is_some_and(|o| o.is_success()));
}

#[test]
fn success_criterion_fires_on_a_simulated_fall_on_the_stairs() {
    // Zero actions: pure PD cannot hold the default pose (docs/sim.md); the robot falls near
    // the start line, and the judge must call it a failure.
    let mut cfg = SimConfig::default();
    cfg.terrain.kind = TerrainKind::EvalStairs;
    cfg.randomization.enabled = false;
    cfg.noise.enabled = false;
    let border = cfg.terrain.border_m;
    let dt = cfg.policy_dt_s();
    let mut env = Env::new(EnvShared::wukong4(cfg).unwrap(), 1).unwrap();
    let mut j = TraversalJudge::new(strip::GOAL_X_M, 10.0, dt);
    let mut outcome = None;
    for _ in 0..1000 {
        let before = env.base_xy()[0] - border;
        let r = env.step(&[0.0; 12]).unwrap();
        let ended = r.episode.as_ref().map(|e| e.reason);
        let x = if ended.is_some() {
            before
        } else {
            env.base_xy()[0] - border
        };
        if let Some(o) = j.observe(x, ended) {
            outcome = Some(o);
            break;
        }
    }
    match outcome {
        Some(TraversalOutcome::Failed { x_m }) => {
            assert!((x_m - strip::START_X_M).abs() < 1.0, "fell at {x_m}")
        }
        other => panic!("a falling robot judged {other:?}"),
    }
}

#[test]
fn protocol_runs_a_real_policy_and_its_figures_agree_with_its_trials() {
    let w = untrained(Variant::FullEst);
    let mut sim = SimConfig::default();
    sim.terrain.kind = TerrainKind::Flat;
    let cfg = EvalConfig {
        num_envs: 4,
        tracking_commands: 6,
        tracking_duration_s: 0.5,
        template_trials: 2,
        traversal_trials: 2,
        traversal_time_limit_s: 1.0,
        ..Default::default()
    };
    let e = protocol::evaluate(&w, "sha".into(), &sim, &cfg, None).unwrap();
    let t = &e.tracking;
    assert_eq!(t.trials.len(), 6);
    for tr in &t.trials {
        assert!(tr.upright_s <= 0.5 + 1e-6 && tr.upright_s >= 0.0);
        assert!(tr.rms_planar_m_s >= tr.rms_sagittal_m_s.max(tr.rms_coronal_m_s) - 1e-9);
        let (lo, hi) = (cfg.tracking_lin_vel_x_m_s, cfg.tracking_lin_vel_y_m_s);
        assert!(tr.command_m_s[0] >= lo[0] && tr.command_m_s[0] <= lo[1]);
        assert!(tr.command_m_s[1] >= hi[0] && tr.command_m_s[1] <= hi[1]);
    }
    // The pooled RMS lies within the trials' range.
    let (min, max) = t.trials.iter().fold((f64::MAX, 0.0f64), |(a, b), tr| {
        (a.min(tr.rms_planar_m_s), b.max(tr.rms_planar_m_s))
    });
    assert!(t.rms_planar_m_s >= min - 1e-9 && t.rms_planar_m_s <= max + 1e-9);
    let falls = t.trials.iter().filter(|tr| tr.fell).count() as f64 / 6.0;
    assert_eq!(t.fall_fraction, falls);
    // FullEst estimates velocity, foot heightmap and base height.
    let names: Vec<&str> = t.estimate_rms.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names.len(), 3, "{names:?}");
    assert!(t
        .estimate_rms
        .iter()
        .all(|(_, v)| v.is_finite() && *v > 0.0));
    assert_eq!(e.template.upright_s.len(), 2);
    assert!(e.template.rms_orientation.is_finite() && e.template.rms_orientation > 0.0);
    assert_eq!(e.template.measured_x_m_s.len(), 2);
    assert_eq!(e.traversal.len(), 4);
    for tr in &e.traversal {
        assert_eq!(tr.outcomes.len(), 2);
        // An untrained policy does not cross 10 m in 1 s.
        assert_eq!(tr.success_rate, 0.0, "{}", tr.terrain);
        assert!(!tr.snapshot.links.is_empty() && tr.snapshot.profile_m.len() > 100);
    }
    // The same seed gives the same evaluation.
    let again = protocol::evaluate(&w, "sha".into(), &sim, &cfg, None).unwrap();
    assert_eq!(again.tracking.rms_planar_m_s, t.rms_planar_m_s);
}

#[test]
fn broken_eval_configs_are_refused_by_field() {
    let c = EvalConfig {
        tracking_duration_s: f32::NAN,
        ..Default::default()
    };
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("tracking_duration_s"), "{e}");
    let c = EvalConfig {
        tracking_lin_vel_x_m_s: [1.0, -1.0],
        ..Default::default()
    };
    assert!(c
        .validate()
        .unwrap_err()
        .to_string()
        .contains("tracking_lin_vel_x_m_s"));
    for bad in [f32::NAN, -0.1, 1.5] {
        let c = EvalConfig {
            randomization_scale: bad,
            ..Default::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("randomization_scale"), "{e}");
    }
    let e = toml::from_str::<EvalConfig>("tracking_comands = 3")
        .unwrap_err()
        .to_string();
    assert!(e.contains("tracking_comands"), "{e}");
}

#[test]
fn the_randomization_scale_changes_the_evaluated_robots() {
    let w = untrained(Variant::Key2);
    let mut sim = SimConfig::default();
    sim.terrain.kind = TerrainKind::Flat;
    let full = EvalConfig {
        num_envs: 2,
        tracking_commands: 2,
        tracking_duration_s: 0.3,
        ..Default::default()
    };
    let nominal = EvalConfig {
        randomization_scale: 0.0,
        ..full.clone()
    };
    let a = protocol::tracking(&w, &sim, &full).unwrap();
    let b = protocol::tracking(&w, &sim, &nominal).unwrap();
    let again = protocol::tracking(&w, &sim, &nominal).unwrap();
    // The same commands (one seed), other robots: other trajectories; the same scale twice
    // gives the same ones.
    assert_eq!(a.trials[0].command_m_s, b.trials[0].command_m_s);
    assert_ne!(a.rms_planar_m_s, b.rms_planar_m_s);
    assert_eq!(b.rms_planar_m_s, again.rms_planar_m_s);
}

#[test]
fn paired_trials_meet_the_same_robot_whichever_env_runs_them() {
    let w = untrained(Variant::Key2);
    let mut sim = SimConfig::default();
    sim.terrain.kind = TerrainKind::Flat;
    let robots = |num_envs: usize, paired_trials: bool| -> Vec<TrialParams> {
        let cfg = EvalConfig {
            num_envs,
            tracking_commands: 3,
            tracking_duration_s: 0.2,
            paired_trials,
            ..Default::default()
        };
        protocol::tracking(&w, &sim, &cfg)
            .unwrap()
            .trials
            .iter()
            .map(|t| t.params.expect("every trial records its robot"))
            .collect()
    };
    // One env runs the three trials one after another, three envs run one each: unpaired,
    // trial 1's robot is env 0's second draw in one and env 1's first in the other.
    assert_ne!(robots(1, false), robots(3, false));
    let paired = robots(1, true);
    assert_eq!(paired, robots(3, true));
    assert_ne!(paired[0], paired[1], "each trial draws its own robot");
}
