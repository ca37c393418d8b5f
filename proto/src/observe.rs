//! Building the network's inputs from physical quantities: one function each for the
//! observation `o_t` and the command block, used by the simulator and by the robot agent, so a
//! policy sees the same floats from either.

use crate::{command, frame, obs, NUM_JOINTS};

/// Proprioception in physical units (noise, where any, already added).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Proprioception {
    /// Gravity direction in the base frame (unit vector).
    pub projected_gravity: [f32; 3],
    /// Base angular velocity in the base frame, rad/s.
    pub base_ang_vel_rad_s: [f32; 3],
    /// Joint positions minus the default pose, rad, action order.
    pub joint_pos_offset_rad: [f32; NUM_JOINTS],
    pub joint_vel_rad_s: [f32; NUM_JOINTS],
    /// The previous policy action (network units, clipped).
    pub prev_action: [f32; NUM_JOINTS],
}

/// The periodic gait signal and the velocity command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandSignal {
    /// Gait phase, cycles in [0, 1).
    pub gait_phase: f32,
    pub gait_frequency_hz: f32,
    pub swing_ratio: f32,
    pub lin_vel_x_m_s: f32,
    pub lin_vel_y_m_s: f32,
    pub yaw_rate_rad_s: f32,
}

/// The scaled 42-float observation.
pub fn observation(p: &Proprioception) -> [f32; obs::DIM] {
    let f = &obs::FIELDS;
    let mut o = [0.0f32; obs::DIM];
    let mut put = |field: usize, values: &[f32]| {
        let fl = f[field];
        for (k, v) in values.iter().enumerate() {
            o[fl.offset + k] = v * fl.scale;
        }
    };
    put(obs::PROJECTED_GRAVITY, &p.projected_gravity);
    put(obs::BASE_ANG_VEL, &p.base_ang_vel_rad_s);
    put(obs::JOINT_POS, &p.joint_pos_offset_rad);
    put(obs::JOINT_VEL, &p.joint_vel_rad_s);
    put(obs::PREV_ACTION, &p.prev_action);
    o
}

/// The scaled 7-float command block (phase as sin/cos).
pub fn command_block(c: &CommandSignal) -> [f32; command::DIM] {
    let f = &command::FIELDS;
    let phase = std::f32::consts::TAU * c.gait_phase;
    [
        phase.sin() * f[command::GAIT_PHASE].scale,
        phase.cos() * f[command::GAIT_PHASE].scale,
        c.gait_frequency_hz * f[command::GAIT_FREQUENCY].scale,
        c.swing_ratio * f[command::SWING_RATIO].scale,
        c.lin_vel_x_m_s * f[command::LIN_VEL].scale,
        c.lin_vel_y_m_s * f[command::LIN_VEL].scale,
        c.yaw_rate_rad_s * f[command::YAW_RATE].scale,
    ]
}

/// The 49-float actor frame: observation then command.
pub fn actor_frame(o: &[f32; obs::DIM], c: &[f32; command::DIM]) -> [f32; frame::DIM] {
    let mut out = [0.0; frame::DIM];
    out[..obs::DIM].copy_from_slice(o);
    out[frame::COMMAND_OFFSET..].copy_from_slice(c);
    out
}
