//! Contacts and joint limits as velocity-level constraints, solved by projected Gauss–Seidel.
//!
//! Each contact point gives three rows (normal, two tangents) and each joint near a limit one;
//! a row r holds its Jacobian J_r, W_r = M⁻¹J_rᵀ (one sparse LTDLᵀ solve) and its Delassus
//! diagonal A_rr = J_r·W_r. A sweep visits every row, computes the impulse change that would
//! meet its target velocity, projects the accumulated impulse (normal ≥ 0, tangential inside
//! the Coulomb disk of radius μλ_n) and updates ν += W_r Δλ: O(NV) a row, with no Delassus
//! matrix ever assembled. Sole corners keep their impulses across substeps (warm start).
//!
//! Penetration is resolved softly: a penetrated normal row acts as a spring–damper of natural
//! frequency f and damping ratio ζ integrated implicitly over the step (the soft-step form of
//! a constraint: Catto, "Soft Constraints", GDC 2011), beyond an allowed penetration; a row
//! still separated by a gap s lets the point approach by at most s in the step (speculative
//! contact), so contacts neither bounce nor tunnel. Friction rows are rigid.

use super::tree::{Kinematics, Matrix, Tree, NV};
use glam::DVec3;

/// Most contact points in one step: 8 sole corners and the other links' points.
pub const MAX_POINTS: usize = 32;
/// Most joint-limit rows.
pub const MAX_LIMITS: usize = 12;

/// A point of body `body` touching or about to touch the ground.
#[derive(Debug, Clone, Copy, Default)]
pub struct ContactPoint {
    pub body: usize,
    /// World position of the point on the body.
    pub x: DVec3,
    /// Ground normal (unit, out of the ground).
    pub n: DVec3,
    /// Signed separation along `n` (negative: penetration), m.
    pub gap: f64,
    pub mu: f64,
    /// Natural frequency of this contact's softness, Hz.
    pub stiffness_hz: f64,
    /// Sole corner index (0..8) for warm starting, or `None`.
    pub corner: Option<usize>,
}

/// A joint near one of its limits: `sign` +1 at the lower limit, −1 at the upper.
#[derive(Debug, Clone, Copy, Default)]
pub struct LimitRow {
    pub dof: usize,
    pub sign: f64,
    /// Distance to the limit, rad (negative: past it).
    pub gap: f64,
}

/// The soft-step coefficients of a penetrated row for a step `h`: target velocity per metre
/// of penetration, and the scales of the row's mass and of its accumulated impulse.
#[derive(Debug, Clone, Copy)]
pub struct Softness {
    pub bias_rate: f64,
    pub mass_scale: f64,
    pub impulse_scale: f64,
}

impl Softness {
    /// A rigid row: full mass, no impulse feedback.
    pub const RIGID: Softness = Softness {
        bias_rate: 0.0,
        mass_scale: 1.0,
        impulse_scale: 0.0,
    };

    pub fn new(frequency_hz: f64, damping_ratio: f64, h: f64) -> Self {
        let omega = std::f64::consts::TAU * frequency_hz;
        let a = h * omega * (2.0 * damping_ratio + h * omega);
        Self {
            bias_rate: omega / (2.0 * damping_ratio + h * omega),
            mass_scale: a / (1.0 + a),
            impulse_scale: 1.0 / (1.0 + a),
        }
    }
}

/// How constraint rows are solved.
#[derive(Debug, Clone, Copy)]
pub struct SolverParams {
    pub h: f64,
    pub damping_ratio: f64,
    /// Penetration left uncorrected, m.
    pub allowed_penetration_m: f64,
    /// Fastest push-out velocity, m/s.
    pub max_corrective_m_s: f64,
    pub sweeps: usize,
    /// Frequency of joint-limit softness, Hz.
    pub limit_hz: f64,
}

#[derive(Debug, Clone, Copy)]
struct Row {
    j: [f64; NV],
    w: [f64; NV],
    inv_a: f64,
    lambda: f64,
}

impl Default for Row {
    fn default() -> Self {
        Self {
            j: [0.0; NV],
            w: [0.0; NV],
            inv_a: 0.0,
            lambda: 0.0,
        }
    }
}

/// The step's constraint rows and what the solve found.
#[derive(Debug, Clone)]
pub struct Solver {
    pub points: [ContactPoint; MAX_POINTS],
    pub num_points: usize,
    pub limits: [LimitRow; MAX_LIMITS],
    pub num_limits: usize,
    /// 3 rows per point (normal, t1, t2), then one per limit.
    rows: Box<[Row; 3 * MAX_POINTS + MAX_LIMITS]>,
    tangents: [[DVec3; 2]; MAX_POINTS],
    soft: [Softness; MAX_POINTS],
    /// Sole-corner impulses of the last step (normal, t1, t2 in that step's basis).
    pub warm: [[f64; 3]; 8],
}

impl Default for Solver {
    fn default() -> Self {
        Self {
            points: [ContactPoint::default(); MAX_POINTS],
            num_points: 0,
            limits: [LimitRow::default(); MAX_LIMITS],
            num_limits: 0,
            rows: Box::new([Row::default(); 3 * MAX_POINTS + MAX_LIMITS]),
            tangents: [[DVec3::X, DVec3::Y]; MAX_POINTS],
            soft: [Softness::new(30.0, 1.0, 1e-3); MAX_POINTS],
            warm: [[0.0; 3]; 8],
        }
    }
}

/// Two unit tangents completing `n` to a right-handed basis.
fn tangents_of(n: DVec3) -> [DVec3; 2] {
    let t1 = n.any_orthonormal_vector();
    [t1, n.cross(t1)]
}

impl Solver {
    pub fn clear(&mut self) {
        self.num_points = 0;
        self.num_limits = 0;
    }

    pub fn push_point(&mut self, p: ContactPoint) {
        if self.num_points < MAX_POINTS {
            self.points[self.num_points] = p;
            self.num_points += 1;
        }
    }

    pub fn push_limit(&mut self, l: LimitRow) {
        if self.num_limits < MAX_LIMITS {
            self.limits[self.num_limits] = l;
            self.num_limits += 1;
        }
    }

    fn prepare(&mut self, r: usize, j: [f64; NV], tree: &Tree, m: &Matrix) {
        let row = &mut self.rows[r];
        row.j = j;
        row.w = j;
        tree.solve(m, &mut row.w);
        let a: f64 = row.j.iter().zip(&row.w).map(|(a, b)| a * b).sum();
        row.inv_a = if a > 1e-12 { 1.0 / a } else { 0.0 };
        row.lambda = 0.0;
    }

    fn apply(&self, r: usize, d: f64, nu: &mut [f64; NV]) {
        let w = &self.rows[r].w;
        for k in 0..NV {
            nu[k] += w[k] * d;
        }
    }

    fn velocity(&self, r: usize, nu: &[f64; NV]) -> f64 {
        self.rows[r].j.iter().zip(nu).map(|(a, b)| a * b).sum()
    }

    /// Builds every row at the step's kinematics, warm-starts the sole corners and runs the
    /// biased sweeps: `nu` is then the velocity that moves the positions this step
    /// ([`Solver::relax`] gives the one the step ends with).
    pub fn solve(
        &mut self,
        tree: &Tree,
        k: &Kinematics,
        m: &Matrix,
        p: &SolverParams,
        nu: &mut [f64; NV],
    ) {
        for i in 0..self.num_points {
            let c = self.points[i];
            let t = tangents_of(c.n);
            self.tangents[i] = t;
            self.soft[i] = Softness::new(c.stiffness_hz, p.damping_ratio, p.h);
            let x = c.x - k.o;
            self.prepare(3 * i, tree.point_row(k, c.body, x, c.n), tree, m);
            self.prepare(3 * i + 1, tree.point_row(k, c.body, x, t[0]), tree, m);
            self.prepare(3 * i + 2, tree.point_row(k, c.body, x, t[1]), tree, m);
            if let Some(corner) = c.corner {
                // The last step's impulses (the tangent basis is a function of the normal, so
                // on the same ground facet they mean the same directions).
                let [ln, l1, l2] = self.warm[corner];
                let start = [ln.max(0.0), l1, l2];
                for (a, s) in start.iter().enumerate() {
                    self.rows[3 * i + a].lambda = *s;
                    self.apply(3 * i + a, *s, nu);
                }
            }
        }
        let base = 3 * self.num_points;
        for l in 0..self.num_limits {
            let mut j = [0.0; NV];
            j[self.limits[l].dof] = self.limits[l].sign;
            self.prepare(base + l, j, tree, m);
        }
        let limit_soft = Softness::new(p.limit_hz, p.damping_ratio, p.h);
        for _ in 0..p.sweeps {
            for i in 0..self.num_points {
                self.sweep_point(i, p, nu);
            }
            for l in 0..self.num_limits {
                let r = base + l;
                let gap = self.limits[l].gap;
                let delta = self.normal_delta(r, gap, 0.0, p, &limit_soft, nu, true);
                self.apply(r, delta, nu);
            }
        }
    }

    /// Unbiased sweeps after the positions have taken the push-out velocity (Catto's "relax"
    /// pass, as rapier's stabilization pass): the velocity that corrected penetration is taken
    /// out again, so resolving an overlap does not launch the robot.
    pub fn relax(&mut self, p: &SolverParams, nu: &mut [f64; NV]) {
        let base = 3 * self.num_points;
        for _ in 0..p.sweeps {
            for i in 0..self.num_points {
                self.sweep_point_with(i, p, nu, false);
            }
            for l in 0..self.num_limits {
                let r = base + l;
                let gap = self.limits[l].gap;
                let rigid = Softness::RIGID;
                let delta = self.normal_delta(r, gap, 0.0, p, &rigid, nu, false);
                self.apply(r, delta, nu);
            }
        }
        for i in 0..self.num_points {
            if let Some(corner) = self.points[i].corner {
                self.warm[corner] = [0, 1, 2].map(|a| self.rows[3 * i + a].lambda);
            }
        }
    }

    /// The change of a unilateral row's impulse toward its target, after projection on ≥ 0.
    /// Without `bias` a penetrated row only stops approach (rigid, no push-out).
    #[allow(clippy::too_many_arguments)]
    fn normal_delta(
        &mut self,
        r: usize,
        gap: f64,
        allowed: f64,
        p: &SolverParams,
        soft: &Softness,
        nu: &[f64; NV],
        bias: bool,
    ) -> f64 {
        let v = self.velocity(r, nu);
        let row = self.rows[r];
        let raw = if gap > 0.0 {
            // Separated: the point may approach by the gap this step, no faster.
            -row.inv_a * (v + gap / p.h)
        } else if !bias {
            -row.inv_a * v
        } else {
            let push = (soft.bias_rate * (-gap - allowed).max(0.0)).min(p.max_corrective_m_s);
            -row.inv_a * soft.mass_scale * (v - push) - soft.impulse_scale * row.lambda
        };
        let new = (row.lambda + raw).max(0.0);
        self.rows[r].lambda = new;
        new - row.lambda
    }

    fn sweep_point(&mut self, i: usize, p: &SolverParams, nu: &mut [f64; NV]) {
        self.sweep_point_with(i, p, nu, true);
    }

    fn sweep_point_with(&mut self, i: usize, p: &SolverParams, nu: &mut [f64; NV], bias: bool) {
        let c = self.points[i];
        let soft = self.soft[i];
        let dn = self.normal_delta(3 * i, c.gap, p.allowed_penetration_m, p, &soft, nu, bias);
        self.apply(3 * i, dn, nu);
        let limit = c.mu * self.rows[3 * i].lambda;
        let old = [self.rows[3 * i + 1].lambda, self.rows[3 * i + 2].lambda];
        let mut new = [0.0; 2];
        for a in 0..2 {
            let r = 3 * i + 1 + a;
            let v = self.velocity(r, nu);
            new[a] = old[a] - self.rows[r].inv_a * v;
        }
        let norm = (new[0] * new[0] + new[1] * new[1]).sqrt();
        if norm > limit {
            let s = if norm > 0.0 { limit / norm } else { 0.0 };
            new = [new[0] * s, new[1] * s];
        }
        for a in 0..2 {
            let r = 3 * i + 1 + a;
            self.rows[r].lambda = new[a];
            self.apply(r, new[a] - old[a], nu);
        }
    }

    /// Force the ground put on the points of body `body` over the step (world, N).
    pub fn force_on(&self, body: usize, h: f64) -> DVec3 {
        let mut f = DVec3::ZERO;
        for i in 0..self.num_points {
            if self.points[i].body == body {
                let [t1, t2] = self.tangents[i];
                f += self.points[i].n * self.rows[3 * i].lambda
                    + t1 * self.rows[3 * i + 1].lambda
                    + t2 * self.rows[3 * i + 2].lambda;
            }
        }
        f / h
    }

    /// Every point's world position and the impulse the ground gave it this step.
    pub fn impulses(&self) -> impl Iterator<Item = (DVec3, DVec3)> + '_ {
        (0..self.num_points).map(|i| {
            let [t1, t2] = self.tangents[i];
            let imp = self.points[i].n * self.rows[3 * i].lambda
                + t1 * self.rows[3 * i + 1].lambda
                + t2 * self.rows[3 * i + 2].lambda;
            (self.points[i].x, imp)
        })
    }

    /// Whether any point of body `body` carries a normal impulse.
    pub fn body_loaded(&self, body: usize) -> bool {
        (0..self.num_points).any(|i| self.points[i].body == body && self.rows[3 * i].lambda > 0.0)
    }
}
