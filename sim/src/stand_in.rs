//! A stand-in for a policy: ankle-pitch feedback that keeps the robot standing.
//!
//! Pure PD does not hold Wukong-IV's default pose in rapier or MuJoCo (the toe-down foot
//! flattens and the robot tips back); adding `kp·pitch + kd·pitch rate` to both Ankle_Y targets
//! at 100 Hz, with the PD gains ×3, makes it stand (docs/sim.md). Tests, the demo binary
//! and the benchmark use it to exercise a standing robot before any policy exists.

use crate::config::SimConfig;
use crate::env::{base_pitch_and_rate, Env};
use keyest_proto::NUM_JOINTS;

/// Ankle_Y feedback gains of the stand-in: (rad per rad of pitch, rad per rad/s).
pub const ANKLE_FEEDBACK: (f32, f32) = (1.0, 0.1);
/// PD gain multiplier the stand-in needs.
pub const GAIN_SCALE: f32 = 3.0;
/// Ankle_Y joints in action order (right, left).
const ANKLE_Y: [usize; 2] = [4, 10];

/// Joint targets: the default pose with pitch feedback on both Ankle_Y joints.
pub fn ankle_feedback_targets(env: &Env, gains: (f32, f32)) -> [f32; NUM_JOINTS] {
    let d = env.config().control.default_angle_rad;
    let mut t: [f32; NUM_JOINTS] = std::array::from_fn(|k| d[k % 6]);
    let (pitch, rate) = base_pitch_and_rate(env);
    for k in ANKLE_Y {
        t[k] += gains.0 * pitch + gains.1 * rate;
    }
    t
}

/// Multiplies the PD gains by [`GAIN_SCALE`].
pub fn stiffen(cfg: &mut SimConfig) {
    for k in 0..6 {
        cfg.control.kp_nm_rad[k] *= GAIN_SCALE;
        cfg.control.kd_nms_rad[k] *= GAIN_SCALE;
    }
}
