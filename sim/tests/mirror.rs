//! The mirror map of `keyest_proto::mirror` against the engine: a robot driven with the
//! mirrored actions sees the mirrored observations.

mod common;

use common::*;
use keyest_proto::mirror::{mirror_joints_in_place, mirror_observation_in_place};
use keyest_proto::{obs, NUM_JOINTS};
use keyest_sim::env::Command;

/// An asymmetric action sequence: every joint its own frequency and phase.
fn action(step: usize) -> [f32; NUM_JOINTS] {
    let t = step as f32 * 0.01;
    std::array::from_fn(|k| {
        0.6 * (std::f32::consts::TAU * (1.0 + 0.3 * k as f32) * t + k as f32).sin()
    })
}

/// The largest difference between env B's observation and the mirror of env A's over 0.6 s,
/// B driven by `b_action` of A's action.
fn divergence(b_action: impl Fn([f32; NUM_JOINTS]) -> [f32; NUM_JOINTS]) -> f32 {
    let mut a = env_with(flat_nominal(), 11);
    let mut b = env_with(flat_nominal(), 11);
    let c = a.command;
    a.set_command(Command {
        lin_vel_x_m_s: 0.3,
        lin_vel_y_m_s: 0.2,
        yaw_rate_rad_s: 0.25,
        ..c
    });
    b.set_command(Command {
        lin_vel_x_m_s: 0.3,
        lin_vel_y_m_s: -0.2,
        yaw_rate_rad_s: -0.25,
        ..c
    });
    let mut worst = 0.0f32;
    for step in 0..60 {
        let act = action(step);
        let ra = a.step(&act).expect("step a");
        let rb = b.step(&b_action(act)).expect("step b");
        assert!(
            !ra.terminated && !rb.terminated,
            "a robot fell at step {step}"
        );
        let mut expect = [0.0; obs::DIM];
        expect.copy_from_slice(&a.frame()[..obs::DIM]);
        mirror_observation_in_place(&mut expect);
        for (x, y) in expect.iter().zip(&b.frame()[..obs::DIM]) {
            worst = worst.max((x - y).abs());
        }
    }
    worst
}

#[test]
fn the_robot_driven_with_mirrored_actions_sees_the_mirrored_observation() {
    let mirrored = divergence(|mut act| {
        mirror_joints_in_place(&mut act);
        act
    });
    // The other convention: the legs swapped and the roll and yaw joints negated, as if both
    // legs' axes pointed the same way.
    let negated = divergence(|mut act| {
        mirror_joints_in_place(&mut act);
        for k in [0, 1, 5, 6, 7, 11] {
            act[k] = -act[k];
        }
        act
    });
    let same = divergence(|act| act);
    eprintln!(
        "observations apart: mirrored {mirrored}, roll and yaw negated {negated}, same {same}"
    );
    // Not zero: the URDF's legs are not exact mirror images (masses 0.3 %, hip pitch joints
    // 2 mm apart), and the engine solves the legs' contacts in turn.
    assert!(
        mirrored < 0.1,
        "mirrored actions: observations {mirrored} apart"
    );
    assert!(
        negated > 5.0 * mirrored && same > 10.0 * mirrored,
        "only the mirror map should keep the robots mirrored: {mirrored} against {negated} \
         (roll and yaw negated) and {same} (the same actions)"
    );
}
