//! Rewards of the paper's section II-C: bell-shaped kernels over tracking, gait and smoothness
//! errors. Every term is positive, so surviving pays; the total is clipped at zero.
//!
//! The printed Gaussian drops its minus sign; docs/robot.md's G(α, σ)(x) = α·exp(−(x/σ)²) is used.

use crate::config::{CauchyTerm, GaussianTerm, ProgressTerm, RewardConfig};

/// Gaussian kernel G(α, σ)(x) = α·exp(−(x/σ)²).
pub fn gaussian(alpha: f32, sigma: f32, x: f32) -> f32 {
    alpha * (-(x / sigma).powi(2)).exp()
}

/// Generalized Cauchy kernel C(α, β, σ)(x) = α / ((x/σ)^(2β) + 1); equals α/2 at x = ±σ.
pub fn cauchy(alpha: f32, beta: u32, sigma: f32, x: f32) -> f32 {
    alpha / ((x / sigma).powi(2 * beta as i32) + 1.0)
}

impl GaussianTerm {
    pub fn eval(&self, x: f32) -> f32 {
        gaussian(self.alpha, self.sigma, x)
    }
}

impl CauchyTerm {
    pub fn eval(&self, x: f32) -> f32 {
        cauchy(self.alpha, self.beta, self.sigma, x)
    }
}

impl ProgressTerm {
    /// The term for planar command `cmd` and base velocity `v` (base frame, m/s).
    pub fn eval(&self, cmd: [f32; 2], v: [f32; 2]) -> f32 {
        let c2 = cmd[0] * cmd[0] + cmd[1] * cmd[1];
        if c2 < self.min_command_m_s * self.min_command_m_s {
            return self.alpha;
        }
        self.alpha * ((v[0] * cmd[0] + v[1] * cmd[1]) / c2).clamp(0.0, 1.0)
    }
}

/// Names of the reward terms, in [`RewardTerms`] order.
pub const TERM_NAMES: [&str; NUM_TERMS] = [
    "lin_vel",
    "ang_vel",
    "orientation",
    "base_height",
    "gait_foot_vel",
    "gait_foot_force",
    "impact",
    "torque_smoothness",
    "joint_vel_smoothness",
    "cost_of_transport",
    "lin_vel_progress",
];

/// Number of reward terms.
pub const NUM_TERMS: usize = 11;

/// Per-term values of one step (or sums over an episode), [`TERM_NAMES`] order.
pub type RewardTerms = [f32; NUM_TERMS];

/// What the reward needs to know about one policy step (physical units, world or base frame
/// as noted).
#[derive(Debug, Clone, Copy, Default)]
pub struct RewardInputs {
    /// Commanded base linear velocity (x, y, 0), base frame, m/s.
    pub cmd_lin_vel: [f32; 3],
    /// Commanded base angular velocity (0, 0, yaw rate), base frame, rad/s.
    pub cmd_ang_vel: [f32; 3],
    /// Base linear velocity, base frame, m/s.
    pub base_lin_vel: [f32; 3],
    /// Base angular velocity, base frame, rad/s.
    pub base_ang_vel: [f32; 3],
    /// R₂₂: z component of the base z axis in the world frame.
    pub r22: f32,
    /// Base height above the terrain under it, m.
    pub base_height_m: f32,
    /// Base height target, m.
    pub base_height_target_m: f32,
    /// Foot speeds, right then left, m/s.
    pub foot_speed_m_s: [f32; 2],
    /// Foot contact forces (world frame), right then left, N; now and one policy step ago.
    pub foot_force_n: [[f32; 3]; 2],
    pub prev_foot_force_n: [[f32; 3]; 2],
    /// Swing indicators (1 = swing, 0 = stance), right then left.
    pub swing: [f32; 2],
    /// Joint torques and velocities, now and one policy step ago.
    pub torque_nm: [f32; 12],
    pub prev_torque_nm: [f32; 12],
    pub joint_vel_rad_s: [f32; 12],
    pub prev_joint_vel_rad_s: [f32; 12],
    /// Mechanical power Σ|τ·q̇| averaged over the policy step, W.
    pub abs_power_w: f32,
    /// Robot weight m·g, N.
    pub weight_n: f32,
}

fn norm(v: &[f32]) -> f32 {
    v.iter().map(|x| x * x).sum::<f32>().sqrt()
}

fn diff_norm(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        .sqrt()
}

/// Evaluates every term; returns the terms and their total (clipped at zero).
pub fn compute(cfg: &RewardConfig, r: &RewardInputs) -> (RewardTerms, f32) {
    let clip = cfg.contact_force_clip_n;
    let force = |f: &[f32; 3]| norm(f).min(clip);
    let speed = norm(&r.base_lin_vel).max(cfg.speed_floor_m_s);
    let stance = [1.0 - r.swing[0], 1.0 - r.swing[1]];
    let gait_vel = stance[0] * r.foot_speed_m_s[0] + stance[1] * r.foot_speed_m_s[1];
    let gait_frc = r.swing[0] * force(&r.foot_force_n[0]) + r.swing[1] * force(&r.foot_force_n[1]);
    let clipped = |f: &[[f32; 3]; 2]| -> [f32; 6] {
        let mut out = [0.0; 6];
        for k in 0..2 {
            let s = (clip / norm(&f[k]).max(1e-6)).min(1.0);
            for a in 0..3 {
                out[3 * k + a] = f[k][a] * s;
            }
        }
        out
    };
    let impact = diff_norm(&clipped(&r.foot_force_n), &clipped(&r.prev_foot_force_n)) / r.weight_n;
    let terms = [
        cfg.lin_vel.eval(diff_norm(&r.cmd_lin_vel, &r.base_lin_vel)),
        cfg.ang_vel.eval(diff_norm(&r.cmd_ang_vel, &r.base_ang_vel)),
        cfg.orientation.eval(1.0 - r.r22 * r.r22),
        cfg.base_height
            .eval((r.base_height_target_m - r.base_height_m).abs()),
        cfg.gait_foot_vel.eval(gait_vel),
        cfg.gait_foot_force.eval(gait_frc),
        cfg.impact.eval(impact),
        cfg.torque_smoothness
            .eval(diff_norm(&r.torque_nm, &r.prev_torque_nm)),
        cfg.joint_vel_smoothness
            .eval(diff_norm(&r.joint_vel_rad_s, &r.prev_joint_vel_rad_s) / speed),
        cfg.cost_of_transport
            .eval(r.abs_power_w / (r.weight_n * speed)),
        cfg.lin_vel_progress.eval(
            [r.cmd_lin_vel[0], r.cmd_lin_vel[1]],
            [r.base_lin_vel[0], r.base_lin_vel[1]],
        ),
    ];
    let total = terms.iter().sum::<f32>().max(0.0);
    (terms, total)
}

/// Smoothed swing indicator of a foot whose swing starts at phase `start` and lasts `ratio`
/// of the cycle; `phase` in [0, 1). Logistic edges of width `width` (periodic reward
/// composition: swing penalizes force, stance penalizes foot speed).
pub fn swing_indicator(phase: f32, start: f32, ratio: f32, width: f32) -> f32 {
    let p = (phase - start).rem_euclid(1.0);
    let s = |x: f32| 1.0 / (1.0 + (-x / width).exp());
    // Rising at 0 (and at 1 for the wrap), falling at `ratio`.
    (s(p) - s(p - ratio) + s(p - 1.0)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_at_known_points() {
        assert_eq!(gaussian(0.1, 0.02, 0.0), 0.1);
        assert!((gaussian(0.2, 0.5, 0.5) - 0.2 * (-1.0f32).exp()).abs() < 1e-7);
        assert!((gaussian(1.0, 2.0, 4.0) - (-4.0f32).exp()).abs() < 1e-7);
        // Cauchy: α at 0, α/2 at ±σ for every β, α/(2^(2β)+1) at 2σ.
        for beta in 1..=3 {
            assert_eq!(cauchy(0.1, beta, 8.0, 0.0), 0.1);
            assert!((cauchy(0.1, beta, 8.0, 8.0) - 0.05).abs() < 1e-7);
            assert!((cauchy(0.1, beta, 8.0, -8.0) - 0.05).abs() < 1e-7);
            let expect = 0.1 / (2f32.powi(2 * beta as i32) + 1.0);
            assert!((cauchy(0.1, beta, 8.0, 16.0) - expect).abs() < 1e-7);
        }
    }

    #[test]
    fn swing_indicator_follows_the_phase() {
        let (r, w) = (0.4, 0.02);
        assert!(swing_indicator(0.2, 0.0, r, w) > 0.99);
        assert!(swing_indicator(0.7, 0.0, r, w) < 0.01);
        assert!((swing_indicator(0.4, 0.0, r, w) - 0.5).abs() < 0.01);
        // The other foot is half a cycle later.
        assert!(swing_indicator(0.7, 0.5, r, w) > 0.99);
        assert!(swing_indicator(0.2, 0.5, r, w) < 0.01);
    }

    #[test]
    fn perfect_tracking_earns_every_tracking_term() {
        let cfg = RewardConfig::default();
        let inp = RewardInputs {
            r22: 1.0,
            base_height_m: 0.71,
            base_height_target_m: 0.71,
            weight_n: 450.0,
            ..Default::default()
        };
        let (terms, total) = compute(&cfg, &inp);
        assert_eq!(terms[0], cfg.lin_vel.alpha);
        assert_eq!(terms[3], cfg.base_height.alpha);
        let max: f32 = [
            cfg.lin_vel.alpha,
            cfg.ang_vel.alpha,
            cfg.orientation.alpha,
            cfg.base_height.alpha,
            cfg.gait_foot_vel.alpha,
            cfg.gait_foot_force.alpha,
            cfg.impact.alpha,
            cfg.torque_smoothness.alpha,
            cfg.joint_vel_smoothness.alpha,
            cfg.cost_of_transport.alpha,
            cfg.lin_vel_progress.alpha,
        ]
        .iter()
        .sum();
        assert!((total - max).abs() < 1e-6, "{total} vs {max}");
        // A 0.02 m/s velocity error costs lin_vel exactly a factor e.
        let slow = RewardInputs {
            base_lin_vel: [0.02, 0.0, 0.0],
            ..inp
        };
        let (t2, _) = compute(&cfg, &slow);
        assert!((t2[0] - 0.1 * (-1.0f32).exp()).abs() < 1e-6);
    }

    #[test]
    fn progress_pays_the_share_of_the_command_made_good() {
        let p = ProgressTerm {
            alpha: 0.3,
            min_command_m_s: 0.1,
        };
        // Standing under −1 m/s earns nothing, half the speed backward half the term: the
        // gradient is there where the tracking kernel is flat.
        assert_eq!(p.eval([-1.0, 0.0], [0.0, 0.0]), 0.0);
        assert!((p.eval([-1.0, 0.0], [-0.5, 0.0]) - 0.15).abs() < 1e-6);
        // Sideways: only the part along the command counts, overshoot and wrong way clip.
        assert!((p.eval([0.0, 0.2], [0.3, 0.1]) - 0.15).abs() < 1e-6);
        assert_eq!(p.eval([0.0, 0.2], [0.0, 0.5]), 0.3);
        assert_eq!(p.eval([0.0, 0.2], [0.0, -0.2]), 0.0);
        // A standing command pays the whole term whatever the robot does.
        assert_eq!(p.eval([0.05, 0.0], [0.4, 0.0]), 0.3);
        // Off by default: the paper's reward is unchanged.
        let off = RewardConfig::default().lin_vel_progress;
        assert_eq!(off.eval([-1.0, 0.0], [-1.0, 0.0]), 0.0);
    }
}
