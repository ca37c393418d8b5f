//! How a policy must be driven: the control constants a weights file carries.
//!
//! A policy's actions mean joint targets only under the PD gains, default pose, action scale
//! and clip, rates, gait signal and observation layout it was trained with. The learner writes
//! them into every weights file; the robot agent and `keyest play` compare them with their own
//! configuration and refuse a file whose constants differ, naming the field, instead of
//! driving a robot with a policy trained for another one.

use crate::layout::{command, obs, privileged, Field};
use crate::{JOINT_NAMES, NUM_JOINTS};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Per joint in the action order (right leg, then left), unless said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConstants {
    pub default_angle_rad: [f32; NUM_JOINTS],
    /// Target = default + action_scale × action.
    pub action_scale: [f32; NUM_JOINTS],
    pub kp_nm_rad: [f32; NUM_JOINTS],
    pub kd_nms_rad: [f32; NUM_JOINTS],
    /// Actions are clipped to ±action_clip.
    pub action_clip: f32,
    pub policy_hz: f32,
    /// Rate of the PD loop (the physics step in simulation).
    pub pd_hz: f32,
    /// Gait frequency and swing ratio ranges of the command signal.
    pub gait_frequency_hz: [f32; 2],
    pub swing_ratio: [f32; 2],
    /// sha256 (hex) of the observation, command and privileged layouts: names, sizes, scales.
    pub layout_sha256: String,
}

/// The sha256 of this build's layouts, as weights files carry it.
pub fn layout_sha256() -> String {
    let mut h = Sha256::new();
    let mut add = |group: &str, fields: &[Field]| {
        for f in fields {
            h.update(format!(
                "{group}.{}:{}+{}x{};",
                f.name, f.offset, f.len, f.scale
            ));
        }
    };
    add("obs", &obs::FIELDS);
    add("command", &command::FIELDS);
    add("privileged", &privileged::FIELDS);
    h.update(JOINT_NAMES.join(",").as_bytes());
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Relative tolerance of a constant read back from text.
const TOLERANCE: f32 = 1e-5;

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() <= TOLERANCE * a.abs().max(b.abs()).max(1.0)
}

impl ControlConstants {
    /// The first field where `self` (the file's) and `mine` (the receiver's) differ, named,
    /// with both values; `None` when they agree.
    pub fn difference(&self, mine: &ControlConstants) -> Option<String> {
        let arrays: [(&str, &[f32], &[f32]); 6] = [
            (
                "default_angle_rad",
                &self.default_angle_rad,
                &mine.default_angle_rad,
            ),
            ("action_scale", &self.action_scale, &mine.action_scale),
            ("kp_nm_rad", &self.kp_nm_rad, &mine.kp_nm_rad),
            ("kd_nms_rad", &self.kd_nms_rad, &mine.kd_nms_rad),
            (
                "gait_frequency_hz",
                &self.gait_frequency_hz,
                &mine.gait_frequency_hz,
            ),
            ("swing_ratio", &self.swing_ratio, &mine.swing_ratio),
        ];
        for (name, a, b) in arrays {
            if let Some(i) = (0..a.len()).find(|&i| !close(a[i], b[i])) {
                let which = if a.len() == NUM_JOINTS {
                    format!("{name}[{}]", JOINT_NAMES[i])
                } else {
                    format!("{name}[{i}]")
                };
                return Some(format!(
                    "{which}: the weights say {}, this robot {}",
                    a[i], b[i]
                ));
            }
        }
        for (name, a, b) in [
            ("action_clip", self.action_clip, mine.action_clip),
            ("policy_hz", self.policy_hz, mine.policy_hz),
            ("pd_hz", self.pd_hz, mine.pd_hz),
        ] {
            if !close(a, b) {
                return Some(format!("{name}: the weights say {a}, this robot {b}"));
            }
        }
        if self.layout_sha256 != mine.layout_sha256 {
            return Some(format!(
                "layout_sha256: the weights were trained on other observation layouts ({}…, this build {}…)",
                &self.layout_sha256.get(..12).unwrap_or(""),
                &mine.layout_sha256.get(..12).unwrap_or("")
            ));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn constants() -> ControlConstants {
        ControlConstants {
            default_angle_rad: [0.1; NUM_JOINTS],
            action_scale: [0.25; NUM_JOINTS],
            kp_nm_rad: [100.0; NUM_JOINTS],
            kd_nms_rad: [3.0; NUM_JOINTS],
            action_clip: 10.0,
            policy_hz: 100.0,
            pd_hz: 1000.0,
            gait_frequency_hz: [1.2, 1.6],
            swing_ratio: [0.4, 0.4],
            layout_sha256: layout_sha256(),
        }
    }

    #[test]
    fn a_difference_is_named_and_text_round_trips_are_equal() {
        let a = constants();
        let back: ControlConstants =
            serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
        assert_eq!(a.difference(&back), None);
        let mut b = a.clone();
        b.kp_nm_rad[7] *= 2.0;
        let d = a.difference(&b).unwrap();
        assert!(d.contains("kp_nm_rad") && d.contains(JOINT_NAMES[7]), "{d}");
        let mut b = a.clone();
        b.policy_hz = 50.0;
        assert!(a.difference(&b).unwrap().contains("policy_hz"));
        let mut b = a.clone();
        b.layout_sha256 = "0".repeat(64);
        assert!(a.difference(&b).unwrap().contains("layout_sha256"));
        assert_eq!(layout_sha256(), layout_sha256(), "deterministic");
    }
}
