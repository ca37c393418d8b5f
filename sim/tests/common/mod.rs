//! Helpers shared by the sim integration tests.
#![allow(dead_code)]

use keyest_proto::NUM_JOINTS;
use keyest_sim::config::{SimConfig, TerrainKind};
use keyest_sim::env::{Env, EnvShared};
use std::sync::Arc;

/// Flat ground, no randomization, no noise: the deterministic lab setting.
pub fn flat_nominal() -> SimConfig {
    let mut cfg = SimConfig::default();
    cfg.terrain.kind = TerrainKind::Flat;
    cfg.randomization.enabled = false;
    cfg.noise.enabled = false;
    cfg.episode.spawn_offset_m = 0.0;
    cfg
}

pub fn env_with(cfg: SimConfig, seed: u64) -> Env {
    let shared: Arc<EnvShared> = EnvShared::wukong4(cfg).expect("env shared");
    Env::new(shared, seed).expect("env")
}

/// The stand-in for a policy (keyest_sim::stand_in) with explicit gains.
pub fn ankle_feedback_targets(env: &Env, kp: f32, kd: f32) -> [f32; NUM_JOINTS] {
    keyest_sim::stand_in::ankle_feedback_targets(env, (kp, kd))
}

/// Runs a stand-in controller; returns (seconds survived, base height at the end).
pub fn stand(env: &mut Env, seconds: f32, feedback: Option<(f32, f32)>) -> (f32, f32) {
    let dt = env.config().policy_dt_s();
    let steps = (seconds / dt).round() as usize;
    for i in 0..steps {
        let t = match feedback {
            Some((kp, kd)) => ankle_feedback_targets(env, kp, kd),
            None => {
                let d = env.config().control.default_angle_rad;
                std::array::from_fn(|k| d[k % 6])
            }
        };
        env.step_physics(&t);
        let (pose, _, _) = env.base_state();
        let h = pose.translation.z;
        let up = pose.rotation * rapier3d::math::Vector::Z;
        if h < 0.45 || up.z < 0.7 || !h.is_finite() {
            return ((i + 1) as f32 * dt, h);
        }
        let _ = env.finish_step_with(&[0.0; NUM_JOINTS]);
    }
    (seconds, env.base_state().0.translation.z)
}
