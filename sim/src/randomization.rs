//! The draw of an episode's robot: the paper's domain randomization (Appendix table I), each
//! range shrunk toward the nominal robot by the randomization scale.
//!
//! One option leaves the paper's uniform draw: `lateral_com_outer_fraction` draws that share of
//! episodes' lateral CoM offsets from the outer half of the range. The base is the merged upper
//! body (26 kg of the robot's 46), so its ±0.15 m offset moves the whole robot's CoM by up to
//! 0.10 m sideways, past the centre of a sole (±0.076 m at the default pose): that robot stands
//! on one foot, and must carry its CoM 0.15 m to lift it. Those robots make most of the falls
//! (docs/learning.md, "Where the falls are"), and a training run may want more of them than the
//! uniform draw gives.

use crate::config::RandomizationConfig;
use crate::physics::{RobotParams, Vector};
use rand::Rng;
use rand_pcg::Pcg64;

/// Sampled per-episode randomization, for inspection and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeParams {
    pub robot: RobotParams,
    pub latency_steps: usize,
    /// The randomization scale the episode was drawn at (a curriculum judges a scale by the
    /// episodes that ran under it, not by those that merely ended after it was raised).
    pub randomization_scale: f32,
}

/// Uniform in `r`, or `r[0]` for an empty range.
pub(crate) fn uniform(rng: &mut Pcg64, r: [f32; 2]) -> f32 {
    if r[1] > r[0] {
        rng.gen_range(r[0]..=r[1])
    } else {
        r[0]
    }
}

/// An episode's robot at randomization scale `s` (0: the nominal robot, 1: the configured
/// ranges).
pub fn draw(r: &RandomizationConfig, s: f32, rng: &mut Pcg64) -> EpisodeParams {
    if !r.enabled {
        return EpisodeParams {
            robot: RobotParams::default(),
            latency_steps: 0,
            randomization_scale: s,
        };
    }
    let nominal = RobotParams::default();
    // Each range shrinks toward the nominal value, so scale 0 is the unrandomized robot.
    let about = |range: [f32; 2], nominal: f32| {
        [
            nominal + s * (range[0] - nominal),
            nominal + s * (range[1] - nominal),
        ]
    };
    let c = s * r.base_com_offset_m;
    let com_x = uniform(rng, [-c, c]);
    let mut com_y = uniform(rng, [-c, c]);
    let com_z = uniform(rng, [-c, c]);
    // Latency is a whole number of policy steps, so shrinking its range would round it away
    // below scale 0.25: instead an episode draws from the full range with probability `s`
    // (else the shortest latency), and any scale above 0 meets every latency. (The draws keep
    // the order they have always had, so a seed gives the robots it gave before.)
    let full_range_latency = rng.gen::<f32>() < s;
    let payload_kg = uniform(rng, about(r.payload_kg, nominal.payload_kg));
    let friction = r
        .friction_combine
        .effective(uniform(rng, about(r.friction, nominal.friction)));
    let motor_strength = uniform(rng, about(r.motor_strength, nominal.motor_strength));
    let kp_factor = uniform(rng, about(r.kp_factor, nominal.kp_factor));
    let kd_factor = uniform(rng, about(r.kd_factor, nominal.kd_factor));
    let [lat_lo, lat_hi] = r.latency_steps;
    let latency_steps = if full_range_latency {
        rng.gen_range(lat_lo..=lat_hi)
    } else {
        lat_lo
    };
    // Drawn after every other draw, and only when asked: a fraction of 0 leaves every run's
    // random sequence as it was.
    if r.lateral_com_outer_fraction > 0.0 && rng.gen::<f32>() < r.lateral_com_outer_fraction {
        let magnitude = uniform(rng, [0.5 * c, c]);
        com_y = if rng.gen::<bool>() {
            magnitude
        } else {
            -magnitude
        };
    }
    EpisodeParams {
        robot: RobotParams {
            base_com_offset_m: Vector::new(com_x, com_y, com_z),
            payload_kg,
            friction,
            motor_strength,
            kp_factor,
            kd_factor,
        },
        latency_steps,
        randomization_scale: s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn draws(fraction: f32, n: u64) -> Vec<EpisodeParams> {
        let cfg = RandomizationConfig {
            lateral_com_outer_fraction: fraction,
            ..RandomizationConfig::default()
        };
        (0..n)
            .map(|seed| draw(&cfg, 1.0, &mut Pcg64::seed_from_u64(seed)))
            .collect()
    }

    #[test]
    fn the_outer_fraction_moves_only_the_lateral_offset_to_the_outer_half() {
        let c = RandomizationConfig::default().base_com_offset_m;
        let uniform = draws(0.0, 400);
        let outer = draws(1.0, 400);
        let inner_share = |d: &[EpisodeParams]| {
            d.iter()
                .filter(|p| p.robot.base_com_offset_m.y.abs() < 0.5 * c)
                .count() as f32
                / d.len() as f32
        };
        let u = inner_share(&uniform);
        assert!(
            (0.4..0.6).contains(&u),
            "uniform: {u} of draws in the inner half"
        );
        assert_eq!(inner_share(&outer), 0.0, "fraction 1: every draw outer");
        let left = outer
            .iter()
            .filter(|p| p.robot.base_com_offset_m.y > 0.0)
            .count();
        assert!((150..250).contains(&left), "both sides: {left} of 400 left");
        assert!(outer
            .iter()
            .all(|p| p.robot.base_com_offset_m.y.abs() <= c + 1e-6));
        // Every other draw is the one the uniform run made with the same seed.
        for (a, b) in uniform.iter().zip(&outer) {
            let (mut a, mut b) = (*a, *b);
            a.robot.base_com_offset_m.y = 0.0;
            b.robot.base_com_offset_m.y = 0.0;
            assert_eq!(a, b);
        }
        let half = inner_share(&draws(0.5, 400));
        assert!(
            (0.15..0.35).contains(&half),
            "fraction 0.5: {half} inner (0.25 expected)"
        );
    }

    #[test]
    fn scale_zero_is_the_nominal_robot_with_the_outer_fraction_too() {
        let cfg = RandomizationConfig {
            lateral_com_outer_fraction: 1.0,
            ..RandomizationConfig::default()
        };
        let p = draw(&cfg, 0.0, &mut Pcg64::seed_from_u64(3));
        assert_eq!(p.robot.base_com_offset_m, Vector::ZERO);
        assert_eq!(p.robot.payload_kg, RobotParams::default().payload_kg);
        assert_eq!(p.latency_steps, cfg.latency_steps[0]);
    }

    #[test]
    fn a_fraction_outside_zero_to_one_is_refused_naming_the_field() {
        let mut cfg = crate::SimConfig::default();
        for bad in [-0.1, 1.5, f32::NAN] {
            cfg.randomization.lateral_com_outer_fraction = bad;
            let e = cfg.validate().unwrap_err().to_string();
            assert!(
                e.contains("randomization.lateral_com_outer_fraction"),
                "{e}"
            );
        }
        cfg.randomization.lateral_com_outer_fraction = 0.5;
        assert!(cfg.validate().is_ok());
    }
}
