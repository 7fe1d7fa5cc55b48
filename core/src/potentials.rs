//! Collision avoidance (5.20) and visibility maintenance (5.21) potentials,
//! and the velocity terms (5.22) they add to the pose law.
//!
//! Both are evaluated on the **estimated** relative pose (the controller has
//! nothing else); the thesis notes this is exactly what may still let bodies
//! collide or lose sight (end of 5.5.2), which the scenario tests probe.

use crate::se3::{Pose, Vec3, Vec6};

/// Parameters of (5.20)–(5.22): `r_c < R_c` (m), `χ_m < χ_M` (rad).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)] // FMU state serialisation
pub struct Avoidance {
    /// Collision distance `r_c`.
    pub r_c: f64,
    /// Distance `R_c` below which the collision potential acts.
    pub big_r_c: f64,
    /// Visibility: angle `χ_m` from which the potential acts; `None` = off.
    pub chi_m: Option<f64>,
    /// Visibility: maximum view angle `χ_M` (≤ the camera's half field of view).
    pub chi_big_m: f64,
    /// Scale of the potential terms relative to the pose law's `k_c` (1 = (5.22)).
    pub gain: f64,
}

/// `∂U_ca/∂p_wi` in body i's frame (5.20): `c p_ij`, `c ≥ 0`, for
/// `r_c < ‖p‖ < R_c`; 0 outside (inside `r_c` the potential is not defined:
/// we return the largest push of a small band above `r_c` so the term stays finite).
pub fn collision_gradient(p_ij: &Vec3, r_c: f64, big_r_c: f64) -> Vec3 {
    let s = p_ij.norm_squared();
    let (r2, big2) = (r_c * r_c, big_r_c * big_r_c);
    if s >= big2 {
        return Vec3::zeros();
    }
    // Keep the denominator away from 0 (a collision already happened there).
    let s_eff = s.max(r2 + 1e-3 * (big2 - r2));
    let c = -4.0 * (big2 - r2) * (s_eff - big2) / (s_eff - r2).powi(3);
    p_ij * c
}

/// `χ_ij`: angle between the sensor z axis and the target position `q`.
pub fn view_angle(q: &Vec3) -> f64 {
    (q.x * q.x + q.y * q.y).sqrt().atan2(q.z)
}

/// `∇_q U_vm` for the sensor-frame target position `q` (5.21),
/// `U = (min{0, (χ² − χ_m²)/(χ² − χ_M²)})²`.
pub fn visibility_gradient_sensor(q: &Vec3, chi_m: f64, chi_big_m: f64) -> Vec3 {
    let chi = view_angle(q);
    let rho = (q.x * q.x + q.y * q.y).sqrt();
    let n2 = q.norm_squared();
    if chi < chi_m || rho <= 0.0 || n2 <= 0.0 {
        return Vec3::zeros();
    }
    // Beyond χ_M the potential is undefined; saturate just below it.
    let (m2, big2) = (chi_m * chi_m, chi_big_m * chi_big_m);
    let c2 = (chi * chi).min(big2 - 1e-3 * (big2 - m2));
    let c = c2.sqrt();
    let du = 4.0 * c * (c2 - m2) * (big2 - m2) / (big2 - c2).powi(3);
    // ∇χ = [z x/ρ, z y/ρ, −ρ] / ‖q‖².
    Vec3::new(q.z * q.x / rho, q.z * q.y / rho, -rho) * (du / n2)
}

/// The (5.22) correction `[∂U/∂p_wi; ∂U/∂Φ_wi]` (body frame) for one edge,
/// from the estimated sensor-frame target pose `ḡ` and the sensor pose `g_is`.
/// The law subtracts `k_c` times it from `V_wi`.
pub fn avoidance_gradient(a: &Avoidance, sensor: &Pose, estimate: &Pose) -> Vec6 {
    let q = estimate.p;
    let p_ij = sensor.act(&q);
    let mut dp = collision_gradient(&p_ij, a.r_c, a.big_r_c);
    let mut dphi = Vec3::zeros();
    if let Some(chi_m) = a.chi_m {
        // q = R_sᵀ (p_ij − p_s): a body translation δp moves q by −R_sᵀ δp,
        // a body rotation δΦ by −R_sᵀ (δΦ × p_ij).
        let g = sensor.r * visibility_gradient_sensor(&q, chi_m, a.chi_big_m);
        dp -= g;
        dphi += g.cross(&p_ij);
    }
    Vec6::new(dp.x, dp.y, dp.z, dphi.x, dphi.y, dphi.z) * a.gain
}

#[cfg(test)]
mod tests {
    use super::*;

    fn u_ca(p: &Vec3, r: f64, big: f64) -> f64 {
        let s = p.norm_squared();
        let f = ((s - big * big) / (s - r * r)).min(0.0);
        f * f
    }

    fn u_vm(q: &Vec3, m: f64, big: f64) -> f64 {
        let c = view_angle(q);
        let f = ((c * c - m * m) / (c * c - big * big)).min(0.0);
        f * f
    }

    #[test]
    fn collision_gradient_matches_finite_differences() {
        // p_ij = R_wiᵀ (p_wj − p_wi): moving body i by δp changes p_ij by −δp.
        let p = Vec3::new(0.8, -0.5, 1.1);
        let g = collision_gradient(&p, 1.0, 2.0);
        for k in 0..3 {
            let mut d = Vec3::zeros();
            d[k] = 1e-6;
            let fd = (u_ca(&(p - d), 1.0, 2.0) - u_ca(&(p + d), 1.0, 2.0)) / 2e-6;
            assert!(
                (fd - g[k]).abs() < 1e-5 * (1.0 + g[k].abs()),
                "{k}: {fd} vs {}",
                g[k]
            );
        }
        assert_eq!(
            collision_gradient(&Vec3::new(3.0, 0.0, 0.0), 1.0, 2.0),
            Vec3::zeros()
        );
    }

    #[test]
    fn visibility_gradient_matches_finite_differences_with_a_mount() {
        let sensor = Pose::from_position_rotvec(Vec3::new(0.1, 0.0, 0.2), Vec3::new(0.0, 0.3, 0.1));
        let est = Pose::translation(Vec3::new(1.5, 0.7, 4.0));
        let a = Avoidance {
            r_c: 0.1,
            big_r_c: 0.2,
            chi_m: Some(0.2),
            chi_big_m: 0.6,
            gain: 1.0,
        };
        let grad = avoidance_gradient(&a, &sensor, &est);
        let p_ij = sensor.act(&est.p);
        // U as a function of a body displacement (δp, δΦ): target in body frame becomes
        // exp(−δΦ)(p_ij − δp), then seen from the sensor.
        let u_of = |dp: Vec3, dphi: Vec3| {
            let rot = crate::se3::exp_so3(&(-dphi));
            let pij = rot * (p_ij - dp);
            let q = sensor.inverse().act(&pij);
            u_vm(&q, 0.2, 0.6)
        };
        for k in 0..6 {
            let mut e = Vec6::zeros();
            e[k] = 1e-6;
            let lin = |s: f64| Vec3::new(e[0], e[1], e[2]) * s;
            let ang = |s: f64| Vec3::new(e[3], e[4], e[5]) * s;
            let fd = (u_of(lin(1.0), ang(1.0)) - u_of(lin(-1.0), ang(-1.0))) / 2e-6;
            assert!(
                (fd - grad[k]).abs() < 1e-5 * (1.0 + grad[k].abs()),
                "{k}: {fd} vs {}",
                grad[k]
            );
        }
    }
}
