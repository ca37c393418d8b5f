//! The native engine checked against the algorithms' identities, against physics, and against
//! rapier's multibody (the reference) on the same URDF. Each tolerance is stated where it is
//! asserted; MuJoCo's figures come from `bench/sim_bench.sh` and docs/sim.md (MuJoCo 4.1.0 on
//! the same URDF: standing base height 0.7100 m, pure PD falls in 1.5–2.3 s).

mod common;

use common::{env_with, flat_nominal, stand};
use glam::{DQuat, DVec3};
use keyest_proto::NUM_JOINTS;
use keyest_sim::config::{Backend, SimConfig};
use keyest_sim::env::Env;
use keyest_sim::physics::native::{dof_of, NativeRobot, Position, NB, NV};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

fn native_cfg() -> SimConfig {
    let mut cfg = flat_nominal();
    cfg.physics.backend = Backend::Native;
    cfg
}

fn rapier_cfg() -> SimConfig {
    let mut cfg = flat_nominal();
    cfg.physics.backend = Backend::Rapier;
    cfg
}

fn native(env: &Env) -> &NativeRobot {
    env.physics().native().expect("native backend")
}

/// A random configuration and velocity within the joints' ranges, base in the air.
fn random_state(robot: &mut NativeRobot, rng: &mut Pcg64) {
    let mut q = robot.x.q;
    for (i, qi) in q.iter_mut().enumerate().skip(1) {
        *qi += rng.gen_range(-0.3..0.3) * (i as f64 / NB as f64 + 0.5);
    }
    let axis = DVec3::new(rng.gen(), rng.gen(), rng.gen()).normalize();
    robot.set_position(Position {
        base_pos: DVec3::new(0.3, -0.2, 5.0),
        base_rot: DQuat::from_axis_angle(axis, rng.gen_range(-1.0..1.0)),
        q,
    });
    robot.set_velocity(std::array::from_fn(|_| rng.gen_range(-1.0..1.0)));
}

#[test]
fn ltdl_solve_matches_the_mass_matrix_and_inverse_dynamics_round_trips() {
    let mut env = env_with(native_cfg(), 3);
    let mut rng = Pcg64::seed_from_u64(5);
    let robot = env_robot_mut(&mut env);
    for _ in 0..5 {
        random_state(robot, &mut rng);
        let nu_dot: [f64; NV] = std::array::from_fn(|_| rng.gen_range(-3.0..3.0));
        // CRBA's M against M ν̇ = τ − c from RNEA, column by column: 1e-9 relative.
        let tau = robot.inverse_dynamics(&nu_dot);
        let m = robot.mass_matrix();
        let c = robot.bias_forces();
        let mnd: Vec<f64> = (0..NV)
            .map(|r| (0..NV).map(|k| m[r][k] * nu_dot[k]).sum())
            .collect();
        let tmax = tau.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        for r in 0..NV {
            assert!((mnd[r] + c[r] - tau[r]).abs() <= 1e-9 * tmax, "row {r}");
        }
        // τ = M ν̇ + c by RNEA; ν̇ back by CRBA + sparse LTDLᵀ, and τ again from it: the
        // round trip τ → ν̇ → τ closes to 1e-9 of |τ| (f64). ν̇ itself comes back to 1e-7 of
        // its size: M's condition number (~1e6: 0.01 kg·m² armature beside a 45 kg base)
        // amplifies rounding, as in any solver.
        let back = robot.forward_dynamics(&tau);
        let again = robot.inverse_dynamics(&back);
        for k in 0..NV {
            assert!(
                (again[k] - tau[k]).abs() <= 1e-9 * tmax,
                "τ[{k}]: {} against {}",
                again[k],
                tau[k]
            );
        }
        let scale = nu_dot.iter().fold(0.0f64, |a, b| a.max(b.abs()));
        for k in 0..NV {
            assert!(
                (back[k] - nu_dot[k]).abs() <= 1e-7 * scale,
                "ν̇[{k}]: {} against {}",
                back[k],
                nu_dot[k]
            );
        }
    }
}

fn env_robot_mut(env: &mut Env) -> &mut NativeRobot {
    env.physics_mut().native_mut().expect("native backend")
}

/// CRBA's mass matrix against the one rapier's multibody assembles (Σ Jᵢᵀ Gᵢ Jᵢ over its body
/// Jacobians, plus armature) at the same configuration, after mapping rapier's generalized
/// velocity (root CoM velocity and ω, joints in assembly order) onto the native one. Relative
/// error ≤ 1e-5 of the largest entry (rapier computes in f32); diag(M⁻¹) against rapier's own
/// `dof_inverse_inertia` ≤ 1e-3 relative (its f32 LU).
#[test]
fn crba_matches_rapiers_mass_matrix() {
    use nalgebra::DMatrix;
    // One rapier step makes its bodies' mass properties current; then the native engine is
    // put in exactly rapier's configuration.
    let mut r_env = env_with(rapier_cfg(), 9);
    let mut n_env = env_with(native_cfg(), 9);
    r_env.step(&[0.3; NUM_JOINTS]).expect("step");
    let rr = r_env.physics().rapier().expect("rapier");
    let (pose, _, _) = rr.base_state();
    let js = rr.joint_state();
    {
        let nr = env_robot_mut(&mut n_env);
        let mut x = nr.x;
        x.base_pos = DVec3::new(
            pose.translation.x as f64,
            pose.translation.y as f64,
            pose.translation.z as f64,
        );
        x.base_rot = DQuat::from_xyzw(
            pose.rotation.x as f64,
            pose.rotation.y as f64,
            pose.rotation.z as f64,
            pose.rotation.w as f64,
        );
        for k in 0..NUM_JOINTS {
            x.q[nr.action_body[k]] = js.pos_rad[k] as f64;
        }
        nr.set_position(x);
    }
    let nr = native(&n_env);
    let world = &rr.world;
    let mut mb = world.multibody_joints[rr.robot.multibody()].clone();
    mb.forward_kinematics(&world.bodies, true);
    let ndofs = mb.ndofs();
    assert_eq!(ndofs, NV);
    let mut m_r = DMatrix::<f64>::zeros(ndofs, ndofs);
    for (id, link) in mb.links().enumerate() {
        let rb = &world.bodies[link.rigid_body_handle()];
        let j = mb.body_jacobian(id).map(|x| x as f64);
        let mp = &rb.mass_properties().local_mprops;
        let rot = glam::DMat3::from_quat(DQuat::from_xyzw(
            rb.rotation().x as f64,
            rb.rotation().y as f64,
            rb.rotation().z as f64,
            rb.rotation().w as f64,
        ));
        let il = mp.reconstruct_inertia_matrix();
        let il = glam::DMat3::from_cols(
            DVec3::new(il.x_axis.x as f64, il.x_axis.y as f64, il.x_axis.z as f64),
            DVec3::new(il.y_axis.x as f64, il.y_axis.y as f64, il.y_axis.z as f64),
            DVec3::new(il.z_axis.x as f64, il.z_axis.y as f64, il.z_axis.z as f64),
        );
        let iw = rot * il * rot.transpose();
        let mut g = DMatrix::<f64>::zeros(6, 6);
        for a in 0..3 {
            g[(a, a)] = mp.mass() as f64;
            for b in 0..3 {
                g[(3 + a, 3 + b)] = iw.col(b)[a];
            }
        }
        m_r += j.transpose() * g * &j;
    }
    for k in 0..NUM_JOINTS {
        m_r[(rr.robot.joint_dof(k), rr.robot.joint_dof(k))] +=
            r_env.config().physics.armature_kg_m2 as f64;
    }
    // ν_native = T ν_rapier: ω = root angular; v_o = v_com + ω × (o − c); joints re-indexed.
    let o = DVec3::new(
        pose.translation.x as f64,
        pose.translation.y as f64,
        pose.translation.z as f64,
    );
    let rb0 = &world.bodies[rr.robot.base()];
    let c = rb0.center_of_mass();
    let c = DVec3::new(c.x as f64, c.y as f64, c.z as f64);
    let mut t = DMatrix::<f64>::zeros(NV, NV);
    for a in 0..3 {
        t[(a, 3 + a)] = 1.0;
        t[(3 + a, a)] = 1.0;
        let e = DVec3::new(
            (a == 0) as u8 as f64,
            (a == 1) as u8 as f64,
            (a == 2) as u8 as f64,
        );
        let lever = e.cross(o - c);
        for b in 0..3 {
            t[(3 + b, 3 + a)] += lever[b];
        }
    }
    for k in 0..NUM_JOINTS {
        t[(dof_of(nr.action_body[k]), rr.robot.joint_dof(k))] = 1.0;
    }
    let m_n_native = nr.mass_matrix();
    let m_n = DMatrix::<f64>::from_fn(NV, NV, |r, k| m_n_native[r][k]);
    let m_n_in_r = t.transpose() * &m_n * &t;
    let max = m_r.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    let worst = (&m_n_in_r - &m_r)
        .iter()
        .fold(0.0f64, |a, b| a.max(b.abs()));
    assert!(worst <= 1e-5 * max, "max |ΔM| {worst:e} of max entry {max}");
    let inv = m_n_in_r.clone().try_inverse().expect("M invertible");
    let diag_r = mb.dof_inverse_inertia(&world.bodies);
    for k in 0..NV {
        let (a, b) = (inv[(k, k)], diag_r[k] as f64);
        assert!(
            (a - b).abs() <= 1e-3 * a.abs(),
            "diag(M⁻¹)[{k}]: native {a}, rapier {b}"
        );
    }
}

/// Free flight without gravity, contact, damping, torques or limits, the base tumbling at
/// 0.86 rad/s and drifting at 0.4 m/s, every joint swinging at up to 0.5 rad/s: linear
/// momentum conserved to 1e-9 relative, angular momentum about the CoM drifting < 1e-5 per
/// second, kinetic energy drifting < 0.1 % over 10 s.
#[test]
fn free_flight_conserves_momentum_and_energy() {
    let mut env = env_with(native_cfg(), 4);
    let dt = robot_dt(&env);
    let robot = env_robot_mut(&mut env);
    robot.set_gravity(0.0);
    robot.clear_joint_limits();
    let mut x = robot.x;
    x.base_pos.z = 5.0;
    robot.set_position(x);
    let mut nu = [0.0; NV];
    nu[0] = 0.5;
    nu[1] = -0.7;
    nu[3] = 0.4;
    for (k, v) in nu.iter_mut().enumerate().skip(6) {
        *v = 0.5 * (k as f64 * 1.3).sin();
    }
    robot.set_velocity(nu);
    let measure = |r: &NativeRobot| {
        let h = r.tree.momentum(&r.kin);
        let m: f64 = r.tree.mass.iter().sum();
        // Angular momentum about the CoM: L_o − c × p (c relative to o).
        let c = (0..NB)
            .map(|i| r.kin.inertia[i].h)
            .fold(DVec3::ZERO, |a, b| a + b)
            / m;
        (
            h.f,
            h.n - c.cross(h.f),
            r.tree.kinetic_energy(&r.kin) + armature_energy(r),
        )
    };
    let (p0, l0, e0) = measure(robot);
    let seconds = 10.0;
    let mut worst_p = 0.0f64;
    for _ in 0..(seconds / dt).round() as usize {
        robot.step(&[0.0; NUM_JOINTS]);
        let (p, _, _) = measure(robot);
        worst_p = worst_p.max((p - p0).length() / p0.length());
    }
    let (_, l1, e1) = measure(robot);
    let l_drift = (l1 - l0).length() / l0.length() / seconds;
    let e_drift = (e1 - e0).abs() / e0;
    println!(
        "linear momentum {worst_p:e} relative; angular drift {l_drift:e}/s; energy {e_drift:e}"
    );
    assert!(
        worst_p <= 1e-9,
        "linear momentum drifted {worst_p:e} relative"
    );
    assert!(
        l_drift < 1e-5,
        "angular momentum about the CoM drifted {l_drift:e} per s"
    );
    assert!(
        e_drift < 1e-3,
        "kinetic energy drifted {e_drift:e} in {seconds} s"
    );
}

fn robot_dt(env: &Env) -> f64 {
    env.config().physics.dt_s as f64
}

fn armature_energy(r: &NativeRobot) -> f64 {
    (1..NB)
        .map(|i| 0.5 * r.tree.armature * r.nu[dof_of(i)].powi(2))
        .sum()
}

/// Under gravity alone (no contact) the CoM accelerates at g, whatever the joints do.
#[test]
fn under_gravity_alone_the_com_falls_at_g() {
    let mut env = env_with(native_cfg(), 4);
    let robot = env_robot_mut(&mut env);
    robot.clear_joint_limits();
    let mut rng = Pcg64::seed_from_u64(2);
    random_state(robot, &mut rng);
    let com_velocity = |r: &NativeRobot| {
        let h = r.tree.momentum(&r.kin);
        h.f / r.tree.mass.iter().sum::<f64>()
    };
    let v0 = com_velocity(robot);
    let steps = 500;
    for _ in 0..steps {
        robot.step(&[0.0; NUM_JOINTS]);
    }
    let cfg = env.config().physics.clone();
    let t = steps as f64 * cfg.dt_s as f64;
    let g = cfg.gravity_m_s2 as f64;
    let robot = native(&env);
    let a = (com_velocity(robot) - v0) / t;
    // 1e-9 m/s² of 9.81: the step's momentum change is the gravity impulse exactly.
    assert!(
        (a - DVec3::new(0.0, 0.0, -g)).length() < 1e-9,
        "CoM acceleration {a}"
    );
}

/// Standing at the default pose (the stand-in's ankle feedback, gains ×3): the feet carry
/// m·g within 1 %, the base height holds within 1 mm, the soles slip less than 1 mm, 10 s.
#[test]
fn standing_carries_the_weight_without_sinking_or_slipping() {
    let mut cfg = native_cfg();
    keyest_sim::stand_in::stiffen(&mut cfg);
    let mut env = env_with(cfg, 1);
    let weight = env.physics().mass_kg() * 9.81;
    let fb = keyest_sim::stand_in::ANKLE_FEEDBACK;
    stand(&mut env, 1.0, Some(fb));
    let sole0 = [0, 1].map(|k| env.physics().sole_pose(k).translation);
    let mut heights = Vec::new();
    let mut force_sum = 0.0;
    let steps = 900;
    for _ in 0..steps {
        let t = common::ankle_feedback_targets(&env, fb.0, fb.1);
        env.step_physics(&t);
        let _ = env.finish_step_with(&[0.0; NUM_JOINTS]);
        heights.push(env.base_state().0.translation.z);
        force_sum += env.foot_force_n[0][2] + env.foot_force_n[1][2];
    }
    // Steady: the mean height of the last second within 1 mm of the second after settling
    // (the stand-in's ankle feedback rocks the base by about a millimetre in either engine).
    let mean = |s: &[f32]| s.iter().sum::<f32>() / s.len() as f32;
    let drift = mean(&heights[steps - 100..]) - mean(&heights[..100]);
    let mean_force = force_sum / steps as f32;
    assert!(
        (mean_force - weight).abs() < 0.01 * weight,
        "feet carry {mean_force} N of {weight} N"
    );
    assert!(drift.abs() < 1e-3, "base height drifted {} mm", drift * 1e3);
    for (k, start) in sole0.iter().enumerate() {
        let slip = (env.physics().sole_pose(k).translation - *start)
            .truncate()
            .length();
        assert!(slip < 1e-3, "sole {k} slipped {} mm", slip * 1e3);
    }
}

/// The same URDF in three engines: standing base height after 10 s within 2 mm of rapier's and
/// of MuJoCo's 0.7100 m; pure PD falls inside MuJoCo's 1.5–2.3 s.
#[test]
fn standing_height_and_pure_pd_fall_match_rapier_and_mujoco() {
    let fb = keyest_sim::stand_in::ANKLE_FEEDBACK;
    let mut heights = Vec::new();
    for cfg in [native_cfg(), rapier_cfg()] {
        let mut cfg = cfg;
        keyest_sim::stand_in::stiffen(&mut cfg);
        let mut env = env_with(cfg, 1);
        let (t, h) = stand(&mut env, 10.0, Some(fb));
        assert_eq!(t, 10.0, "{:?} fell", env.physics().backend());
        heights.push(h);
    }
    let (native_h, rapier_h) = (heights[0], heights[1]);
    println!("base height: native {native_h:.4} m, rapier {rapier_h:.4} m, MuJoCo 0.7100 m");
    assert!(
        (native_h - rapier_h).abs() < 2e-3,
        "native {native_h}, rapier {rapier_h}"
    );
    assert!(
        (native_h - 0.7100).abs() < 2e-3,
        "native {native_h}, MuJoCo 0.7100"
    );
    let mut env = env_with(native_cfg(), 1);
    let (t, _) = stand(&mut env, 5.0, None);
    assert!(
        (1.5..=2.3).contains(&t),
        "pure PD fell after {t} s; MuJoCo: 1.5–2.3 s"
    );
}

/// One action sequence (every joint swinging at 1.5 Hz, ±0.2 in action units: a policy's
/// range near standing) replayed in both engines from the same start: joint trajectories within
/// 0.02 rad RMS over 0.5 s, mean vertical foot forces within 5 %.
#[test]
fn replayed_actions_track_rapier() {
    let mut envs = [env_with(native_cfg(), 6), env_with(rapier_cfg(), 6)];
    let mut sq = 0.0f64;
    let mut n = 0usize;
    let mut force = [0.0f32; 2];
    for step in 0..50 {
        let t = step as f32 * 0.01;
        let action: [f32; NUM_JOINTS] =
            std::array::from_fn(|k| 0.2 * (std::f32::consts::TAU * 1.5 * t + k as f32).sin());
        let mut q = [[0.0f32; NUM_JOINTS]; 2];
        for (e, env) in envs.iter_mut().enumerate() {
            env.step(&action).expect("step");
            q[e] = env.joint_state().pos_rad;
            force[e] += env.foot_force_n[0][2] + env.foot_force_n[1][2];
        }
        for (a, b) in q[0].iter().zip(&q[1]) {
            sq += ((a - b) as f64).powi(2);
            n += 1;
        }
    }
    let rms = (sq / n as f64).sqrt();
    println!(
        "joint RMS difference {rms:.4} rad; foot forces native {} rapier {}",
        force[0] / 50.0,
        force[1] / 50.0
    );
    assert!(rms < 0.02, "joint trajectories differ by {rms} rad RMS");
    assert!(
        (force[0] - force[1]).abs() < 0.05 * force[1],
        "foot forces {force:?}"
    );
}

/// Same seed, same trajectory, bit for bit.
#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    let mut cfg = native_cfg();
    cfg.randomization.enabled = true;
    cfg.noise.enabled = true;
    let mut a = env_with(cfg.clone(), 21);
    let mut b = env_with(cfg, 21);
    let mut rng = Pcg64::seed_from_u64(1);
    for _ in 0..300 {
        let action: [f32; NUM_JOINTS] = std::array::from_fn(|_| rng.gen_range(-1.0..1.0));
        let ra = a.step(&action).expect("a");
        let rb = b.step(&action).expect("b");
        assert_eq!(ra.reward.to_bits(), rb.reward.to_bits());
        assert_eq!(a.frame().map(f32::to_bits), b.frame().map(f32::to_bits));
        assert_eq!(
            native(&a).nu.map(f64::to_bits),
            native(&b).nu.map(f64::to_bits)
        );
    }
}
