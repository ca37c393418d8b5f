//! Contacts and joint limits as velocity-level constraints, solved by projected Gauss–Seidel.
//!
//! Each contact point gives three rows (normal, two tangents) and each joint near a limit one.
//! A sweep visits every row, computes the impulse change that would meet its target velocity,
//! projects the accumulated impulse (normal ≥ 0, tangential inside the Coulomb disk of radius
//! μλ_n) and moves the constrained velocities by it (see [`Solver`] for the constraint-space
//! form that makes a row cost a dozen multiply-adds). Sole corners keep their impulses across
//! substeps (warm start).
//!
//! Penetration is resolved softly: a penetrated normal row acts as a spring–damper of natural
//! frequency f and damping ratio ζ integrated implicitly over the step (the soft-step form of
//! a constraint: Catto, "Soft Constraints", GDC 2011), beyond an allowed penetration; a row
//! still separated by a gap s lets the point approach by at most s in the step (speculative
//! contact), so contacts neither bounce nor tunnel. Friction rows are rigid.

use super::tree::{dof_of, Kinematics, Matrix, Tree, NONE, NV};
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

/// Most constraint groups: bodies in contact and blocks of joint-limit rows.
const MAX_GROUPS: usize = 10;
/// Most group dimensions in all: 6 per body group, one per limit row.
const MAX_D: usize = 6 * (MAX_GROUPS - 2) + MAX_LIMITS;
/// Most rows: three per point, one per limit.
const MAX_ROWS: usize = 3 * MAX_POINTS + MAX_LIMITS;

/// A block of constraint space: a body's spatial velocity (6: ω then v_o), or up to six
/// joint rates with a limit row each.
#[derive(Debug, Clone, Copy)]
struct Group {
    /// Body (for a body group) or `NONE` (limit block).
    body: usize,
    /// Offset of the group in the stacked group velocity u = K ν.
    offset: usize,
    dim: usize,
    /// Rows of K (the group's Jacobian).
    k: [[f64; NV]; 6],
    /// Z = L⁻ᵀKᵀ by column (M = LᵀDL): G = Zᵀ D⁻¹ Z and M⁻¹Kᵀf = L⁻¹D⁻¹(Z f).
    z: [[f64; NV]; 6],
}

impl Default for Group {
    fn default() -> Self {
        Self {
            body: NONE,
            offset: 0,
            dim: 0,
            k: [[0.0; NV]; 6],
            z: [[0.0; NV]; 6],
        }
    }
}

/// One constraint row: a direction `e` in its group's space.
#[derive(Debug, Clone, Copy)]
struct Row {
    group: usize,
    e: [f64; 6],
    /// G e over all groups: how the stacked group velocity moves per unit impulse.
    col: [f64; MAX_D],
    inv_a: f64,
    lambda: f64,
}

impl Default for Row {
    fn default() -> Self {
        Self {
            group: 0,
            e: [0.0; 6],
            col: [0.0; MAX_D],
            inv_a: 0.0,
            lambda: 0.0,
        }
    }
}

/// The step's constraint rows and what the solve found.
///
/// The rows are solved in constraint space (the operational-space form): each body in contact
/// is a group with its 6×NV Jacobian K_b. With M = LᵀDL, Z_b = L⁻ᵀK_bᵀ stays on the body's
/// chain (six half-solves per body, not a solve per row), the Delassus matrix is
/// G = K M⁻¹ Kᵀ = Zᵀ D⁻¹ Z, and a sweep moves the stacked group velocities u = K ν (12 numbers
/// for two feet) instead of ν. At the end ν += L⁻¹D⁻¹ Σ Z_b f_b, f_b the body's accumulated
/// wrench: one half-solve for all rows.
#[derive(Debug, Clone)]
pub struct Solver {
    pub points: [ContactPoint; MAX_POINTS],
    pub num_points: usize,
    pub limits: [LimitRow; MAX_LIMITS],
    pub num_limits: usize,
    groups: Box<[Group; MAX_GROUPS]>,
    num_groups: usize,
    dim: usize,
    /// G = K M⁻¹ Kᵀ, stacked over the groups.
    g: Box<[[f64; MAX_D]; MAX_D]>,
    /// 3 rows per point (normal, t1, t2), then one per limit.
    rows: Box<[Row; MAX_ROWS]>,
    point_rows: usize,
    tangents: [[DVec3; 2]; MAX_POINTS],
    soft: [Softness; MAX_POINTS],
    /// Stacked group velocity during the sweeps.
    u: [f64; MAX_D],
    /// ν before any constraint impulse.
    nu_free: [f64; NV],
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
            groups: Box::new([Group::default(); MAX_GROUPS]),
            num_groups: 0,
            dim: 0,
            g: Box::new([[0.0; MAX_D]; MAX_D]),
            rows: Box::new([Row::default(); MAX_ROWS]),
            point_rows: 0,
            tangents: [[DVec3::X, DVec3::Y]; MAX_POINTS],
            soft: [Softness::new(30.0, 1.0, 1e-3); MAX_POINTS],
            u: [0.0; MAX_D],
            nu_free: [0.0; NV],
            warm: [[0.0; 3]; 8],
        }
    }
}

/// Two unit tangents completing `n` to a right-handed basis.
fn tangents_of(n: DVec3) -> [DVec3; 2] {
    let t1 = n.any_orthonormal_vector();
    [t1, n.cross(t1)]
}

/// The DoF at the top of body `b`'s chain: its joint's (the base's last DoF for the base).
fn top_dof(b: usize) -> usize {
    if b == 0 {
        5
    } else {
        dof_of(b)
    }
}

fn dot(a: &[f64; NV], b: &[f64; NV]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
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

    /// The group of body `b`, made (Jacobian, M⁻¹Kᵀ) on first use; `None` when full.
    fn body_group(&mut self, b: usize, tree: &Tree, k: &Kinematics, m: &Matrix) -> Option<usize> {
        if let Some(g) = (0..self.num_groups).find(|&g| self.groups[g].body == b) {
            return Some(g);
        }
        if self.num_groups + 2 > MAX_GROUPS {
            return None;
        }
        let g = self.num_groups;
        self.num_groups += 1;
        let grp = &mut self.groups[g];
        grp.body = b;
        grp.offset = self.dim;
        grp.dim = 6;
        self.dim += 6;
        for a in 0..6 {
            grp.k[a] = [0.0; NV];
            grp.k[a][a] = 1.0;
        }
        tree.for_each_joint_up(b, |i| {
            let s = k.s[i];
            let d = dof_of(i);
            for a in 0..3 {
                grp.k[a][d] = s.w[a];
                grp.k[3 + a][d] = s.v[a];
            }
        });
        for a in 0..6 {
            grp.z[a] = grp.k[a];
            tree.solve_lt_chain(m, top_dof(b), &mut grp.z[a]);
        }
        Some(g)
    }

    /// Groups of up to six limit rows each: K rows are ±unit joint rates.
    fn limit_groups(&mut self, tree: &Tree, m: &Matrix) -> [(usize, usize); MAX_LIMITS] {
        let mut at = [(0, 0); MAX_LIMITS];
        let mut l = 0;
        while l < self.num_limits {
            let g = self.num_groups;
            self.num_groups += 1;
            let n = (self.num_limits - l).min(6);
            let grp = &mut self.groups[g];
            grp.body = NONE;
            grp.offset = self.dim;
            grp.dim = n;
            self.dim += n;
            for a in 0..n {
                let lim = self.limits[l + a];
                grp.k[a] = [0.0; NV];
                grp.k[a][lim.dof] = lim.sign;
                grp.z[a] = grp.k[a];
                tree.solve_lt_chain(m, lim.dof, &mut grp.z[a]);
                at[l + a] = (g, a);
            }
            l += n;
        }
        at
    }

    /// The Delassus matrix G = K M⁻¹ Kᵀ = Zᵀ D⁻¹ Z over every group.
    fn delassus(&mut self, m: &Matrix) {
        let d_inv: [f64; NV] = std::array::from_fn(|k| 1.0 / m[k][k]);
        for h in 0..self.num_groups {
            for g in h..self.num_groups {
                let (gh, gg) = (&self.groups[h], &self.groups[g]);
                for a in 0..gh.dim {
                    let za: [f64; NV] = std::array::from_fn(|k| gh.z[a][k] * d_inv[k]);
                    for b in 0..gg.dim {
                        let e = dot(&za, &gg.z[b]);
                        self.g[gh.offset + a][gg.offset + b] = e;
                        self.g[gg.offset + b][gh.offset + a] = e;
                    }
                }
            }
        }
    }

    /// Row `r` in group `g` along `e`: its column G e and Delassus diagonal.
    fn prepare_row(&mut self, r: usize, g: usize, e: [f64; 6]) {
        let (offset, dim) = (self.groups[g].offset, self.groups[g].dim);
        let row = &mut self.rows[r];
        row.group = g;
        row.e = e;
        for (i, c) in row.col[..self.dim].iter_mut().enumerate() {
            *c = (0..dim).map(|b| self.g[i][offset + b] * e[b]).sum();
        }
        let a: f64 = (0..dim).map(|i| e[i] * row.col[offset + i]).sum();
        row.inv_a = if a > 1e-12 { 1.0 / a } else { 0.0 };
        row.lambda = 0.0;
    }

    fn velocity(&self, r: usize) -> f64 {
        let row = &self.rows[r];
        let g = &self.groups[row.group];
        (0..g.dim).map(|a| row.e[a] * self.u[g.offset + a]).sum()
    }

    fn apply(&mut self, r: usize, d: f64) {
        let row = &self.rows[r];
        for (u, c) in self.u[..self.dim].iter_mut().zip(&row.col[..self.dim]) {
            *u += c * d;
        }
    }

    /// ν of the impulses so far: ν_free + M⁻¹Kᵀf = ν_free + L⁻¹D⁻¹(Σ_g Z_g f_g).
    fn joint_velocity(&self, tree: &Tree, m: &Matrix) -> [f64; NV] {
        let mut f = [[0.0; 6]; MAX_GROUPS];
        for r in 0..self.point_rows + self.num_limits {
            let row = &self.rows[r];
            for a in 0..6 {
                f[row.group][a] += row.e[a] * row.lambda;
            }
        }
        let mut x = [0.0; NV];
        for g in 0..self.num_groups {
            let grp = &self.groups[g];
            for a in 0..grp.dim {
                if f[g][a] != 0.0 {
                    for (xk, zk) in x.iter_mut().zip(&grp.z[a]) {
                        *xk += f[g][a] * zk;
                    }
                }
            }
        }
        tree.solve_dl(m, &mut x);
        let mut nu = self.nu_free;
        for (n, d) in nu.iter_mut().zip(&x) {
            *n += d;
        }
        nu
    }

    /// Builds every row at the step's kinematics, warm-starts the sole corners and runs the
    /// biased sweeps: `nu` (the free velocity on entry) is then the velocity that moves the
    /// positions this step ([`Solver::relax`] gives the one the step ends with).
    pub fn solve(
        &mut self,
        tree: &Tree,
        k: &Kinematics,
        m: &Matrix,
        p: &SolverParams,
        nu: &mut [f64; NV],
    ) {
        self.num_groups = 0;
        self.dim = 0;
        self.nu_free = *nu;
        // Groups first (every row's column spans all of them), then rows.
        let mut kept = 0;
        let mut point_group = [0; MAX_POINTS];
        for i in 0..self.num_points {
            if let Some(g) = self.body_group(self.points[i].body, tree, k, m) {
                self.points[kept] = self.points[i];
                point_group[kept] = g;
                kept += 1;
            }
        }
        self.num_points = kept;
        let limit_at = self.limit_groups(tree, m);
        self.delassus(m);
        for i in 0..self.num_points {
            let c = self.points[i];
            let t = tangents_of(c.n);
            self.tangents[i] = t;
            self.soft[i] = Softness::new(c.stiffness_hz, p.damping_ratio, p.h);
            let x = c.x - k.o;
            for (a, d) in [c.n, t[0], t[1]].into_iter().enumerate() {
                let xd = x.cross(d);
                self.prepare_row(3 * i + a, point_group[i], [xd.x, xd.y, xd.z, d.x, d.y, d.z]);
            }
        }
        self.point_rows = 3 * self.num_points;
        for l in 0..self.num_limits {
            let (g, a) = limit_at[l];
            let mut e = [0.0; 6];
            e[a] = 1.0;
            self.prepare_row(self.point_rows + l, g, e);
        }
        for g in 0..self.num_groups {
            let grp = &self.groups[g];
            for a in 0..grp.dim {
                self.u[grp.offset + a] = dot(&grp.k[a], nu);
            }
        }
        for i in 0..self.num_points {
            if let Some(corner) = self.points[i].corner {
                // The last step's impulses (the tangent basis is a function of the normal, so
                // on the same ground facet they mean the same directions).
                let [ln, l1, l2] = self.warm[corner];
                for (a, s) in [ln.max(0.0), l1, l2].into_iter().enumerate() {
                    self.rows[3 * i + a].lambda = s;
                    self.apply(3 * i + a, s);
                }
            }
        }
        let limit_soft = Softness::new(p.limit_hz, p.damping_ratio, p.h);
        self.sweeps(p, true, &limit_soft);
        *nu = self.joint_velocity(tree, m);
    }

    fn sweeps(&mut self, p: &SolverParams, bias: bool, limit_soft: &Softness) {
        for _ in 0..p.sweeps {
            for i in 0..self.num_points {
                self.sweep_point(i, p, bias);
            }
            for l in 0..self.num_limits {
                let r = self.point_rows + l;
                let gap = self.limits[l].gap;
                let delta = self.normal_delta(r, gap, 0.0, p, limit_soft, bias);
                self.apply(r, delta);
            }
        }
    }

    /// Unbiased sweeps after the positions have taken the push-out velocity (Catto's "relax"
    /// pass, as rapier's stabilization pass): the velocity that corrected penetration is taken
    /// out again, so resolving an overlap does not launch the robot. `nu` becomes the
    /// velocity the step ends with.
    pub fn relax(&mut self, tree: &Tree, m: &Matrix, p: &SolverParams, nu: &mut [f64; NV]) {
        self.sweeps(p, false, &Softness::RIGID);
        for i in 0..self.num_points {
            if let Some(corner) = self.points[i].corner {
                self.warm[corner] = [0, 1, 2].map(|a| self.rows[3 * i + a].lambda);
            }
        }
        *nu = self.joint_velocity(tree, m);
    }

    /// The change of a unilateral row's impulse toward its target, after projection on ≥ 0.
    /// Without `bias` a penetrated row only stops approach (rigid, no push-out).
    fn normal_delta(
        &mut self,
        r: usize,
        gap: f64,
        allowed: f64,
        p: &SolverParams,
        soft: &Softness,
        bias: bool,
    ) -> f64 {
        let v = self.velocity(r);
        let row = &self.rows[r];
        let raw = if gap > 0.0 {
            // Separated: the point may approach by the gap this step, no faster.
            -row.inv_a * (v + gap / p.h)
        } else if !bias {
            -row.inv_a * v
        } else {
            let push = (soft.bias_rate * (-gap - allowed).max(0.0)).min(p.max_corrective_m_s);
            -row.inv_a * soft.mass_scale * (v - push) - soft.impulse_scale * row.lambda
        };
        let old = row.lambda;
        let new = (old + raw).max(0.0);
        self.rows[r].lambda = new;
        new - old
    }

    fn sweep_point(&mut self, i: usize, p: &SolverParams, bias: bool) {
        let c = self.points[i];
        let soft = self.soft[i];
        let dn = self.normal_delta(3 * i, c.gap, p.allowed_penetration_m, p, &soft, bias);
        self.apply(3 * i, dn);
        let limit = c.mu * self.rows[3 * i].lambda;
        let old = [self.rows[3 * i + 1].lambda, self.rows[3 * i + 2].lambda];
        let mut new = [0.0; 2];
        for a in 0..2 {
            let r = 3 * i + 1 + a;
            new[a] = old[a] - self.rows[r].inv_a * self.velocity(r);
        }
        let norm = (new[0] * new[0] + new[1] * new[1]).sqrt();
        if norm > limit {
            let s = if norm > 0.0 { limit / norm } else { 0.0 };
            new = [new[0] * s, new[1] * s];
        }
        for a in 0..2 {
            let r = 3 * i + 1 + a;
            self.rows[r].lambda = new[a];
            self.apply(r, new[a] - old[a]);
        }
    }

    /// The impulse the ground gave point `i` this step (world).
    fn point_impulse(&self, i: usize) -> DVec3 {
        let [t1, t2] = self.tangents[i];
        self.points[i].n * self.rows[3 * i].lambda
            + t1 * self.rows[3 * i + 1].lambda
            + t2 * self.rows[3 * i + 2].lambda
    }

    /// Force the ground put on the points of body `body` over the step (world, N).
    pub fn force_on(&self, body: usize, h: f64) -> DVec3 {
        let f: DVec3 = (0..self.num_points)
            .filter(|&i| self.points[i].body == body)
            .map(|i| self.point_impulse(i))
            .sum();
        f / h
    }

    /// Every point's world position and the impulse the ground gave it this step.
    pub fn impulses(&self) -> impl Iterator<Item = (DVec3, DVec3)> + '_ {
        (0..self.num_points).map(|i| (self.points[i].x, self.point_impulse(i)))
    }
}
