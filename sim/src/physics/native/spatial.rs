//! Spatial (6D) algebra in world axes about one reference point `o` (Featherstone, *Rigid Body
//! Dynamics Algorithms*, ch. 2).
//!
//! Every motion vector is (ω, v_o): the angular velocity and the velocity of the body-fixed
//! point that passes through `o`; every force vector is (n_o, f): the moment about `o` and the
//! force. With all quantities in one frame no coordinate transforms appear anywhere in the
//! recursions: a child's velocity is its parent's plus its joint's axis times the rate, and a
//! composite inertia is a plain sum. The engine puts `o` at the base's origin each step, so
//! lever arms stay below a few metres and f64 keeps ~1e-15 relative accuracy.

use glam::{DMat3, DVec3};
use std::ops::{Add, AddAssign, Mul, Neg, Sub};

/// A motion vector (ω, v_o).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Motion {
    pub w: DVec3,
    pub v: DVec3,
}

/// A force vector (n_o, f).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Force {
    pub n: DVec3,
    pub f: DVec3,
}

impl Motion {
    pub const ZERO: Self = Self {
        w: DVec3::ZERO,
        v: DVec3::ZERO,
    };

    /// Motion of a revolute joint with unit axis `axis` through point `at` (relative to `o`)
    /// at unit rate: the body point at `o` moves as ω × (o − at) = at × axis.
    pub fn revolute(axis: DVec3, at: DVec3) -> Self {
        Self {
            w: axis,
            v: at.cross(axis),
        }
    }

    /// Velocity of the body point at `x` (relative to `o`).
    pub fn point_velocity(&self, x: DVec3) -> DVec3 {
        self.v + self.w.cross(x)
    }

    /// Motion cross product m × m2 (the rate of change of m2 carried by a body moving at m).
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion {
            w: self.w.cross(m.w),
            v: self.w.cross(m.v) + self.v.cross(m.w),
        }
    }

    /// Force cross product m ×* f.
    pub fn cross_force(&self, f: &Force) -> Force {
        Force {
            n: self.w.cross(f.n) + self.v.cross(f.f),
            f: self.w.cross(f.f),
        }
    }

    /// The power pairing m · f.
    pub fn dot(&self, f: &Force) -> f64 {
        self.w.dot(f.n) + self.v.dot(f.f)
    }

    /// Component `k` in DoF order (ω then v).
    pub fn get(&self, k: usize) -> f64 {
        if k < 3 {
            self.w[k]
        } else {
            self.v[k - 3]
        }
    }
}

impl Force {
    pub const ZERO: Self = Self {
        n: DVec3::ZERO,
        f: DVec3::ZERO,
    };

    /// Component `k` in DoF order (moment then force, pairing with ω then v).
    pub fn get(&self, k: usize) -> f64 {
        if k < 3 {
            self.n[k]
        } else {
            self.f[k - 3]
        }
    }
}

impl Add for Motion {
    type Output = Motion;
    fn add(self, o: Motion) -> Motion {
        Motion {
            w: self.w + o.w,
            v: self.v + o.v,
        }
    }
}
impl AddAssign for Motion {
    fn add_assign(&mut self, o: Motion) {
        self.w += o.w;
        self.v += o.v;
    }
}
impl Sub for Motion {
    type Output = Motion;
    fn sub(self, o: Motion) -> Motion {
        Motion {
            w: self.w - o.w,
            v: self.v - o.v,
        }
    }
}
impl Mul<f64> for Motion {
    type Output = Motion;
    fn mul(self, s: f64) -> Motion {
        Motion {
            w: self.w * s,
            v: self.v * s,
        }
    }
}
impl Add for Force {
    type Output = Force;
    fn add(self, o: Force) -> Force {
        Force {
            n: self.n + o.n,
            f: self.f + o.f,
        }
    }
}
impl AddAssign for Force {
    fn add_assign(&mut self, o: Force) {
        self.n += o.n;
        self.f += o.f;
    }
}
impl Neg for Force {
    type Output = Force;
    fn neg(self) -> Force {
        Force {
            n: -self.n,
            f: -self.f,
        }
    }
}

/// A rigid body's (or a composite's) spatial inertia about `o`: mass m, first moment
/// h = m·c (c the centre of mass relative to `o`) and rotational inertia about `o`,
/// Ī = I_c + m(|c|²·1 − c cᵀ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertia {
    pub m: f64,
    pub h: DVec3,
    pub i_o: DMat3,
}

impl Default for Inertia {
    fn default() -> Self {
        Self {
            m: 0.0,
            h: DVec3::ZERO,
            i_o: DMat3::ZERO,
        }
    }
}

impl Inertia {
    /// A body of mass `m` with centre of mass at `c` (relative to `o`) and rotational inertia
    /// `i_c` about its centre of mass, world axes (parallel-axis theorem).
    pub fn from_com(m: f64, c: DVec3, i_c: DMat3) -> Self {
        let cc = DMat3::from_cols(c * c.x, c * c.y, c * c.z);
        Self {
            m,
            h: c * m,
            i_o: i_c + (DMat3::IDENTITY * c.length_squared() - cc) * m,
        }
    }

    /// Momentum I·m: (Ī ω + h × v, m v − h × ω).
    pub fn apply(&self, m: &Motion) -> Force {
        Force {
            n: self.i_o * m.w + self.h.cross(m.v),
            f: m.v * self.m - self.h.cross(m.w),
        }
    }

    /// Entry (r, c) of the 6×6 matrix in DoF order (ω then v).
    pub fn matrix_entry(&self, r: usize, c: usize) -> f64 {
        let mut e = Motion::ZERO;
        if c < 3 {
            e.w[c] = 1.0;
        } else {
            e.v[c - 3] = 1.0;
        }
        self.apply(&e).get(r)
    }
}

impl Add for Inertia {
    type Output = Inertia;
    fn add(self, o: Inertia) -> Inertia {
        Inertia {
            m: self.m + o.m,
            h: self.h + o.h,
            i_o: self.i_o + o.i_o,
        }
    }
}
impl AddAssign for Inertia {
    fn add_assign(&mut self, o: Inertia) {
        *self = *self + o;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn momentum_of_a_point_mass_is_m_times_its_velocity_and_r_cross_that() {
        let c = DVec3::new(0.3, -0.2, 0.5);
        let i = Inertia::from_com(2.0, c, DMat3::ZERO);
        let m = Motion {
            w: DVec3::new(0.1, 0.7, -0.4),
            v: DVec3::new(1.0, 2.0, 3.0),
        };
        let p = m.point_velocity(c) * 2.0;
        let f = i.apply(&m);
        assert!((f.f - p).length() < 1e-14);
        assert!((f.n - c.cross(p)).length() < 1e-14);
        // Kinetic energy ½ m·I·m equals ½ m |v_c|² for a point.
        assert!((m.dot(&f) - 2.0 * m.point_velocity(c).length_squared()).abs() < 1e-13);
    }
}
