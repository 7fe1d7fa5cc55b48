//! Newton–Euler rigid-body dynamics (5.12)–(5.13):
//! `M V̇ + C(ω) V = F`, `M = diag(m I, J)`, `C = diag(m ω̂, −(Jω)^)`.
//! `C` is skew-symmetric, so the dynamics is passive from F to V (Lemma 11).

use crate::se3::{hat, Mat3, Vec3, Vec6};

/// Mass and inertia tensor of one body.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)] // FMU state serialisation
pub struct Dynamics {
    pub mass: f64,
    /// Inertia tensor `J` in the body frame (symmetric positive definite).
    pub inertia: Mat3,
}

impl Dynamics {
    /// `M V`.
    pub fn m_apply(&self, v: &Vec6) -> Vec6 {
        let lin = Vec3::new(v[0], v[1], v[2]) * self.mass;
        let ang = self.inertia * Vec3::new(v[3], v[4], v[5]);
        Vec6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
    }

    /// `M⁻¹ F`.
    pub fn m_inv_apply(&self, f: &Vec6) -> Vec6 {
        let lin = Vec3::new(f[0], f[1], f[2]) / self.mass;
        let jinv = self.inertia.try_inverse().unwrap_or_else(Mat3::identity);
        let ang = jinv * Vec3::new(f[3], f[4], f[5]);
        Vec6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
    }

    /// `C(ω) X` with ω the angular part of the body velocity `v`.
    pub fn c_apply(&self, v: &Vec6, x: &Vec6) -> Vec6 {
        let w = Vec3::new(v[3], v[4], v[5]);
        let lin = hat(&w) * Vec3::new(x[0], x[1], x[2]) * self.mass;
        let ang = -hat(&(self.inertia * w)) * Vec3::new(x[3], x[4], x[5]);
        Vec6::new(lin.x, lin.y, lin.z, ang.x, ang.y, ang.z)
    }

    /// One explicit step of `V̇ = M⁻¹ (F − C(ω) V)` with F held.
    pub fn velocity_step(&self, v: &Vec6, f: &Vec6, h: f64) -> Vec6 {
        v + self.m_inv_apply(&(f - self.c_apply(v, v))) * h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn c_is_skew_so_free_motion_keeps_kinetic_energy_to_first_order() {
        let d = Dynamics {
            mass: 2.0,
            inertia: Mat3::from_diagonal(&Vec3::new(0.1, 0.2, 0.3)),
        };
        let v = Vec6::new(0.3, -0.2, 0.1, 0.5, -0.4, 0.7);
        let x = Vec6::new(1.0, 2.0, -1.0, 0.3, 0.1, -0.2);
        // xᵀ C(ω) x = 0 for every x.
        assert!(x.dot(&d.c_apply(&v, &x)).abs() < 1e-15);
    }
}
