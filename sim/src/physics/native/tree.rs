//! The kinematic tree's stages, in the order a step runs them: forward kinematics, velocities,
//! the mass matrix (CRBA), the bias forces (RNEA), and the sparse LTDLᵀ factorization of the
//! mass matrix with its solve (Featherstone, *Rigid Body Dynamics Algorithms*: §4.1 forward
//! kinematics, §5.3 RNEA, §6.2 CRBA, §6.5 branch-induced sparsity).
//!
//! Generalized velocity ν (18): the base's angular velocity ω and its origin's velocity v,
//! both world axes, then the 12 joint rates in body order. With the reference point `o` at the
//! base origin, the base's motion subspace is the 6×6 identity, so the base rows of the mass
//! matrix are the composite inertia of the whole robot and its columns need no transform.
//!
//! DoF parents: the base's six DoFs form a chain (0 ← 1 ← … ← 5); a joint's parent DoF is its
//! parent body's joint, or base DoF 5. The mass matrix has non-zeros only between a DoF and
//! its ancestors, and the LTDLᵀ factorization in that order fills in nothing: 117 of the 153
//! off-diagonal entries, each touched once per ancestor.

use super::spatial::{Force, Inertia, Motion};
use glam::{DMat3, DQuat, DVec3};

/// Bodies of the tree: the floating base and one body per revolute joint.
pub const NB: usize = 13;
/// Degrees of freedom: 6 for the floating base, one per joint.
pub const NV: usize = 6 + NB - 1;
/// No parent.
pub const NONE: usize = usize::MAX;

/// What never changes within an episode: the tree, its inertias (after randomization) and
/// its armature.
#[derive(Debug, Clone)]
pub struct Tree {
    /// Parent body of each body (`NONE` for the base); parents come first.
    pub parent: [usize; NB],
    /// Parent DoF of each DoF (`NONE` for DoF 0).
    pub dof_parent: [usize; NV],
    /// Body frame in its parent's frame at zero joint angle.
    pub origin_rot: [DQuat; NB],
    pub origin_pos: [DVec3; NB],
    /// Joint axis in the body's own frame (unit).
    pub axis: [DVec3; NB],
    pub mass: [f64; NB],
    /// Centre of mass, body frame.
    pub com: [DVec3; NB],
    /// Rotational inertia about the centre of mass, body frame.
    pub inertia_c: [DMat3; NB],
    /// Added to each joint DoF's diagonal (reflected rotor inertia), kg·m².
    pub armature: f64,
    /// Viscous joint damping, integrated implicitly, N·m·s/rad.
    pub damping: f64,
}

/// DoF of body `i`'s joint (`i ≥ 1`).
pub const fn dof_of(i: usize) -> usize {
    5 + i
}

/// Generalized position: base pose and joint angles (body order, `q[i]` for body `i ≥ 1`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    pub base_pos: DVec3,
    pub base_rot: DQuat,
    pub q: [f64; NB],
}

/// Everything a step computes from (position, velocity), reused by its later stages.
#[derive(Debug, Clone)]
pub struct Kinematics {
    /// Reference point of every spatial quantity: the base origin, world.
    pub o: DVec3,
    /// Body orientations and frame origins, world.
    pub rot: [DMat3; NB],
    pub pos: [DVec3; NB],
    /// Joint motion subspaces about `o` (entry 0 unused).
    pub s: [Motion; NB],
    /// Body inertias about `o`.
    pub inertia: [Inertia; NB],
    /// Body spatial velocities about `o`.
    pub vel: [Motion; NB],
}

impl Default for Kinematics {
    fn default() -> Self {
        Self {
            o: DVec3::ZERO,
            rot: [DMat3::IDENTITY; NB],
            pos: [DVec3::ZERO; NB],
            s: [Motion::ZERO; NB],
            inertia: [Inertia::default(); NB],
            vel: [Motion::ZERO; NB],
        }
    }
}

/// A dense NV×NV matrix; only a DoF's row entries at its ancestors (and the diagonal) are
/// meaningful after factorization.
pub type Matrix = [[f64; NV]; NV];

impl Tree {
    /// Joint rates of ν, body order (entry 0 unused).
    fn rate(nu: &[f64; NV], i: usize) -> f64 {
        nu[dof_of(i)]
    }

    /// Forward kinematics: body poses, joint axes as motion subspaces, inertias about `o`.
    pub fn kinematics(&self, x: &Position, k: &mut Kinematics) {
        k.o = x.base_pos;
        k.rot[0] = DMat3::from_quat(x.base_rot);
        k.pos[0] = x.base_pos;
        for i in 1..NB {
            let p = self.parent[i];
            let joint =
                DMat3::from_quat(self.origin_rot[i] * DQuat::from_axis_angle(self.axis[i], x.q[i]));
            k.rot[i] = k.rot[p] * joint;
            k.pos[i] = k.pos[p] + k.rot[p] * self.origin_pos[i];
            k.s[i] = Motion::revolute(k.rot[i] * self.axis[i], k.pos[i] - k.o);
        }
        for i in 0..NB {
            let r = k.rot[i];
            let c = k.pos[i] + r * self.com[i] - k.o;
            k.inertia[i] =
                Inertia::from_com(self.mass[i], c, r * self.inertia_c[i] * r.transpose());
        }
    }

    /// Body velocities: the base's (ω, v_o), then each child its parent's plus its joint's.
    pub fn velocities(&self, nu: &[f64; NV], k: &mut Kinematics) {
        k.vel[0] = Motion {
            w: DVec3::new(nu[0], nu[1], nu[2]),
            v: DVec3::new(nu[3], nu[4], nu[5]),
        };
        for i in 1..NB {
            k.vel[i] = k.vel[self.parent[i]] + k.s[i] * Self::rate(nu, i);
        }
    }

    /// Composite-rigid-body algorithm: the joint-space mass matrix, plus armature (and
    /// `dt`·damping for implicit damping) on the joint diagonal.
    pub fn mass_matrix(&self, k: &Kinematics, dt: f64, m: &mut Matrix) {
        let mut ic = k.inertia;
        for i in (1..NB).rev() {
            let p = self.parent[i];
            let c = ic[i];
            ic[p] += c;
        }
        for r in 0..6 {
            for c in 0..6 {
                m[r][c] = ic[0].matrix_entry(r, c);
            }
        }
        for i in 1..NB {
            let f = ic[i].apply(&k.s[i]);
            let di = dof_of(i);
            m[di][di] = k.s[i].dot(&f) + self.armature + dt * self.damping;
            let mut j = self.parent[i];
            while j != 0 {
                let dj = dof_of(j);
                let e = k.s[j].dot(&f);
                m[di][dj] = e;
                m[dj][di] = e;
                j = self.parent[j];
            }
            for r in 0..6 {
                m[di][r] = f.get(r);
                m[r][di] = f.get(r);
            }
        }
    }

    /// Recursive Newton–Euler with zero acceleration: the bias forces c(q, ν) (gravity,
    /// Coriolis and centrifugal), so that M ν̇ + c = τ.
    pub fn bias_forces(
        &self,
        nu: &[f64; NV],
        k: &Kinematics,
        gravity_m_s2: f64,
        c: &mut [f64; NV],
    ) {
        self.inverse_dynamics(nu, &[0.0; NV], k, gravity_m_s2, c);
    }

    /// Recursive Newton–Euler: the generalized forces τ that give acceleration `nu_dot`
    /// (spatial base acceleration, joint accelerations) at velocity `nu`. Gravity enters as an
    /// upward acceleration of the base.
    pub fn inverse_dynamics(
        &self,
        nu: &[f64; NV],
        nu_dot: &[f64; NV],
        k: &Kinematics,
        gravity_m_s2: f64,
        tau: &mut [f64; NV],
    ) {
        let mut acc = [Motion::ZERO; NB];
        let mut f = [Force::ZERO; NB];
        acc[0] = Motion {
            w: DVec3::new(nu_dot[0], nu_dot[1], nu_dot[2]),
            v: DVec3::new(nu_dot[3], nu_dot[4], nu_dot[5] + gravity_m_s2),
        };
        for i in 0..NB {
            if i > 0 {
                let p = self.parent[i];
                acc[i] = acc[p]
                    + k.s[i] * Self::rate(nu_dot, i)
                    + k.vel[i].cross_motion(&(k.s[i] * Self::rate(nu, i)));
            }
            let momentum = k.inertia[i].apply(&k.vel[i]);
            f[i] = k.inertia[i].apply(&acc[i]) + k.vel[i].cross_force(&momentum);
        }
        for i in (1..NB).rev() {
            tau[dof_of(i)] = k.s[i].dot(&f[i]);
            let fi = f[i];
            f[self.parent[i]] += fi;
        }
        for (r, t) in tau.iter_mut().enumerate().take(6) {
            *t = f[0].get(r);
        }
    }

    /// In-place LTDLᵀ factorization along the DoF parents: afterwards `m[k][k]` is D and
    /// `m[k][i]` (i an ancestor of k) is L, with M = Lᵀ D L.
    pub fn factor(&self, m: &mut Matrix) {
        let lambda = &self.dof_parent;
        for k in (0..NV).rev() {
            let mut i = lambda[k];
            while i != NONE {
                let a = m[k][i] / m[k][k];
                let mut j = i;
                while j != NONE {
                    m[i][j] -= a * m[k][j];
                    j = lambda[j];
                }
                m[k][i] = a;
                i = lambda[i];
            }
        }
    }

    /// Solves M x = b in place with the factors of [`Tree::factor`].
    pub fn solve(&self, m: &Matrix, b: &mut [f64; NV]) {
        let lambda = &self.dof_parent;
        for i in (0..NV).rev() {
            let mut j = lambda[i];
            while j != NONE {
                b[j] -= m[i][j] * b[i];
                j = lambda[j];
            }
        }
        for i in 0..NV {
            b[i] /= m[i][i];
        }
        for i in 0..NV {
            let mut j = lambda[i];
            while j != NONE {
                b[i] -= m[i][j] * b[j];
                j = lambda[j];
            }
        }
    }

    /// The first half of [`Tree::solve`], x ← L⁻ᵀ x, for an `x` that is non-zero only on
    /// DoF `top` and its ancestors: it stays on that chain, so the cost is the chain's
    /// length squared over two (a foot: 12 DoFs, ~66 multiply-adds), not the whole tree's.
    pub fn solve_lt_chain(&self, m: &Matrix, top: usize, x: &mut [f64; NV]) {
        let lambda = &self.dof_parent;
        let mut i = top;
        while i != NONE {
            let xi = x[i];
            let mut j = lambda[i];
            while j != NONE {
                x[j] -= m[i][j] * xi;
                j = lambda[j];
            }
            i = lambda[i];
        }
    }

    /// The second half of [`Tree::solve`]: x ← L⁻¹ D⁻¹ x.
    pub fn solve_dl(&self, m: &Matrix, x: &mut [f64; NV]) {
        let lambda = &self.dof_parent;
        for i in 0..NV {
            x[i] /= m[i][i];
        }
        for i in 0..NV {
            let mut j = lambda[i];
            while j != NONE {
                x[i] -= m[i][j] * x[j];
                j = lambda[j];
            }
        }
    }

    /// Ancestors of body `b`'s joint DoFs, body `b` first, the base excluded.
    pub fn for_each_joint_up(&self, b: usize, mut f: impl FnMut(usize)) {
        let mut i = b;
        while i != 0 && i != NONE {
            f(i);
            i = self.parent[i];
        }
    }

    /// The Jacobian row of direction `d` at point `x` (relative to `o`) of body `b`:
    /// J·ν = d · (velocity of that point).
    pub fn point_row(&self, k: &Kinematics, b: usize, x: DVec3, d: DVec3) -> [f64; NV] {
        let mut row = [0.0; NV];
        let xd = x.cross(d);
        row[..3].copy_from_slice(&xd.to_array());
        row[3..6].copy_from_slice(&d.to_array());
        self.for_each_joint_up(b, |i| {
            row[dof_of(i)] = d.dot(k.s[i].point_velocity(x));
        });
        row
    }

    /// Kinetic energy ½ νᵀ M ν without armature, J.
    pub fn kinetic_energy(&self, k: &Kinematics) -> f64 {
        (0..NB)
            .map(|i| 0.5 * k.vel[i].dot(&k.inertia[i].apply(&k.vel[i])))
            .sum()
    }

    /// Total spatial momentum about `o` (moment about `o`, linear momentum).
    pub fn momentum(&self, k: &Kinematics) -> Force {
        let mut h = Force::ZERO;
        for i in 0..NB {
            h += k.inertia[i].apply(&k.vel[i]);
        }
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tree of the Wukong-IV's shape: two 6-joint legs on the base.
    fn leg_tree() -> Tree {
        let mut parent = [NONE; NB];
        for i in 1..NB {
            parent[i] = if i == 1 || i == 7 { 0 } else { i - 1 };
        }
        let mut dof_parent = [NONE; NV];
        for d in 1..6 {
            dof_parent[d] = d - 1;
        }
        for i in 1..NB {
            dof_parent[dof_of(i)] = if parent[i] == 0 { 5 } else { dof_of(parent[i]) };
        }
        Tree {
            parent,
            dof_parent,
            origin_rot: [DQuat::IDENTITY; NB],
            origin_pos: [DVec3::ZERO; NB],
            axis: [DVec3::X; NB],
            mass: [1.0; NB],
            com: [DVec3::ZERO; NB],
            inertia_c: [DMat3::IDENTITY; NB],
            armature: 0.0,
            damping: 0.0,
        }
    }

    #[test]
    fn ltdl_solve_inverts_a_matrix_with_the_trees_sparsity() {
        let tree = leg_tree();
        // A = Bᵀ B + 1 restricted to ancestor pairs is not SPD in general; build M = Σ over
        // DoFs of rank-one terms along ancestor chains instead (CRBA's structure).
        let mut m = [[0.0; NV]; NV];
        for k in 0..NV {
            let mut chain = vec![k];
            let mut j = tree.dof_parent[k];
            while j != NONE {
                chain.push(j);
                j = tree.dof_parent[j];
            }
            let w: Vec<f64> = chain
                .iter()
                .map(|&c| 1.0 + ((c * 7 + k * 3) % 5) as f64 * 0.1)
                .collect();
            for (a, &ca) in chain.iter().enumerate() {
                for (b, &cb) in chain.iter().enumerate() {
                    m[ca][cb] += w[a] * w[b];
                }
            }
            m[k][k] += 1.0;
        }
        let b: [f64; NV] = std::array::from_fn(|k| (k as f64 * 0.37).sin());
        let mut f = m;
        tree.factor(&mut f);
        let mut x = b;
        tree.solve(&f, &mut x);
        for r in 0..NV {
            let mx: f64 = (0..NV).map(|c| m[r][c] * x[c]).sum();
            assert!((mx - b[r]).abs() < 1e-12, "row {r}: {mx} against {}", b[r]);
        }
    }
}
