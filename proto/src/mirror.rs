//! The robot's mirror image (reflection through its sagittal plane, y → −y) on the actor's
//! spaces: the frame (observation and command) and the action.
//!
//! Wukong-IV is left–right symmetric (the URDF's masses agree to 0.3 %), and its left leg's
//! roll and yaw axes (Hip_Z, Hip_X, Ankle_X) are the right leg's negated: the same joint
//! angle on both legs is a mirror-image pose. So a joint vector mirrors by swapping the legs'
//! six, with no sign change. The base's vectors follow the reflection: gravity's y and the
//! velocities' y negate, and the angular velocity (an axial vector) keeps its y and negates
//! x and z. The gait clock swings the right foot from phase 0 and the left from ½, so the
//! mirror image of phase φ is φ + ½ ((sin, cos) negated).
//!
//! What uses it: the mirror-averaged policy (`keyest eval --mirror-average`: the mean of the
//! policy's action and the mirror of its action on the mirrored history), which measures how
//! much of a policy's falls its left–right asymmetry makes.

use crate::{command, frame, obs, NUM_JOINTS};

/// Joints per leg: actions and joint fields hold the right leg's six, then the left's.
const LEG: usize = NUM_JOINTS / 2;

fn swap_legs(v: &mut [f32]) {
    let (right, left) = v.split_at_mut(LEG);
    right.swap_with_slice(left);
}

/// Mirrors a 12-joint vector (an action, joint positions or velocities) in place.
///
/// # Panics
/// If `joints` is not 12 long.
pub fn mirror_joints_in_place(joints: &mut [f32]) {
    assert_eq!(joints.len(), NUM_JOINTS, "a joint vector has 12 values");
    swap_legs(joints);
}

/// Mirrors a 42-float observation `o_t` in place.
///
/// # Panics
/// If `o` is not 42 long.
pub fn mirror_observation_in_place(o: &mut [f32]) {
    assert_eq!(o.len(), obs::DIM, "an observation has 42 values");
    let f = &obs::FIELDS;
    o[f[obs::PROJECTED_GRAVITY].offset + 1] *= -1.0;
    let w = f[obs::BASE_ANG_VEL].offset;
    o[w] *= -1.0;
    o[w + 2] *= -1.0;
    for field in [obs::JOINT_POS, obs::JOINT_VEL, obs::PREV_ACTION] {
        swap_legs(&mut o[f[field].range()]);
    }
}

/// Mirrors a 7-float command block in place: gait phase + ½, lateral velocity and yaw rate
/// negated; gait frequency and swing ratio as they are.
///
/// # Panics
/// If `c` is not 7 long.
pub fn mirror_command_in_place(c: &mut [f32]) {
    assert_eq!(c.len(), command::DIM, "a command block has 7 values");
    let f = &command::FIELDS;
    for v in &mut c[f[command::GAIT_PHASE].range()] {
        *v = -*v;
    }
    c[f[command::LIN_VEL].offset + 1] *= -1.0;
    c[f[command::YAW_RATE].offset] *= -1.0;
}

/// Mirrors a 49-float actor frame in place.
///
/// # Panics
/// If `f` is not 49 long.
pub fn mirror_frame_in_place(f: &mut [f32]) {
    assert_eq!(f.len(), frame::DIM, "a frame has 49 values");
    let (o, c) = f.split_at_mut(frame::COMMAND_OFFSET);
    mirror_observation_in_place(o);
    mirror_command_in_place(c);
}

/// Mirrors every frame of a flat run of frames (histories, `n × 50 × 49`) in place.
///
/// # Panics
/// If the length is not a multiple of 49.
pub fn mirror_frames_in_place(frames: &mut [f32]) {
    assert_eq!(
        frames.len() % frame::DIM,
        0,
        "frames come in blocks of 49 values"
    );
    for f in frames.chunks_exact_mut(frame::DIM) {
        mirror_frame_in_place(f);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observe::{command_block, CommandSignal};

    fn ramp(n: usize) -> Vec<f32> {
        (0..n).map(|i| 0.1 * i as f32 - 1.3).collect()
    }

    #[test]
    fn mirroring_twice_is_the_identity_and_once_is_not() {
        let f0 = ramp(frame::DIM * 3);
        let mut f = f0.clone();
        mirror_frames_in_place(&mut f);
        assert_ne!(f, f0);
        mirror_frames_in_place(&mut f);
        assert_eq!(f, f0);
        let a0 = ramp(NUM_JOINTS);
        let mut a = a0.clone();
        mirror_joints_in_place(&mut a);
        assert_eq!(&a[..LEG], &a0[LEG..]);
        assert_eq!(&a[LEG..], &a0[..LEG]);
    }

    #[test]
    fn the_mirrored_command_is_the_command_of_the_mirrored_gait() {
        let s = CommandSignal {
            gait_phase: 0.13,
            gait_frequency_hz: 1.5,
            swing_ratio: 0.4,
            lin_vel_x_m_s: 0.7,
            lin_vel_y_m_s: 0.2,
            yaw_rate_rad_s: -0.3,
        };
        let mut block = command_block(&s);
        mirror_command_in_place(&mut block);
        let mirrored = command_block(&CommandSignal {
            gait_phase: s.gait_phase + 0.5,
            lin_vel_y_m_s: -s.lin_vel_y_m_s,
            yaw_rate_rad_s: -s.yaw_rate_rad_s,
            ..s
        });
        for (a, b) in block.iter().zip(&mirrored) {
            assert!((a - b).abs() < 1e-6, "{block:?} against {mirrored:?}");
        }
    }

    #[test]
    #[should_panic(expected = "a frame has 49 values")]
    fn a_frame_of_the_wrong_size_is_refused() {
        mirror_frame_in_place(&mut [0.0; 48]);
    }
}
