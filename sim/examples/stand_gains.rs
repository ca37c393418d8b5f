//! How long ankle-pitch feedback holds the nominal robot at 1×, 2× and 3× docs/robot.md's PD gains
//! (docs/learning.md, the critic-rate runs): `cargo run --release -p keyest-sim --example stand_gains`.
//!
//! No randomization, no noise, flat ground, 10 s at most. The feedback is the stand-in's
//! (`Ankle_Y target += kp·pitch + kd·pitch rate`), with (0, 0) the pure PD stand.

use keyest_proto::NUM_JOINTS;
use keyest_sim::config::{SimConfig, TerrainKind};
use keyest_sim::stand_in::ankle_feedback_targets;
use keyest_sim::{Env, EnvShared};

/// Feedback gains tried: (rad per rad of pitch, rad per rad/s of pitch rate).
const FEEDBACK: [(f32, f32); 5] = [(0.0, 0.0), (1.0, 0.1), (2.0, 0.2), (3.0, 0.3), (-1.0, -0.1)];
/// Policy steps tried (10 s at 100 Hz).
const MAX_STEPS: usize = 1000;

fn main() -> anyhow::Result<()> {
    println!("| PD gains | ankle feedback (pitch, rate) | stands for s |");
    println!("|---|---|---|");
    for gain_scale in [1.0f32, 2.0, 3.0] {
        for (kp, kd) in FEEDBACK {
            let mut cfg = SimConfig::default();
            cfg.terrain.kind = TerrainKind::Flat;
            cfg.randomization.enabled = false;
            cfg.noise.enabled = false;
            for k in 0..6 {
                cfg.control.kp_nm_rad[k] *= gain_scale;
                cfg.control.kd_nms_rad[k] *= gain_scale;
            }
            let dt = cfg.policy_dt_s();
            let mut env = Env::new(EnvShared::wukong4(cfg)?, 1)?;
            let mut steps = 0;
            while steps < MAX_STEPS {
                let target = ankle_feedback_targets(&env, (kp, kd));
                let c = &env.config().control;
                let action: [f32; NUM_JOINTS] = std::array::from_fn(|k| {
                    (target[k] - c.default_angle_rad[k % 6]) / c.action_scale[k % 6]
                });
                steps += 1;
                if env.step(&action)?.episode.is_some() {
                    break;
                }
            }
            println!(
                "| ×{gain_scale} | ({kp}, {kd}) | {:.2} |",
                steps as f32 * dt
            );
        }
    }
    Ok(())
}
