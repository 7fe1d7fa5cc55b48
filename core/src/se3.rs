//! SE(3)/SO(3) toolkit (design.md §1, thesis Appendix B).
//!
//! Poses are kept as `(R, p)` rather than 4×4 matrices: composition is a
//! 3×3 product plus a rotated translation, which is cheaper and keeps the
//! floating-point operation order fixed (the bit-exactness contract of design.md §5).

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

pub type Vec3 = Vector3<f64>;
pub type Vec6 = Vector6<f64>;
pub type Mat3 = Matrix3<f64>;
pub type Mat6 = Matrix6<f64>;

/// Iteration cap of the iterative decompositions (SVD, symmetric eigen):
/// nalgebra's defaults iterate until convergence, which never comes on a
/// non-finite matrix. Finite 6×6 problems converge in a few dozen sweeps.
pub const MAX_DECOMPOSITION_ITERATIONS: usize = 10_000;

/// Eigenvalues of a symmetric matrix, `None` unless every entry is finite
/// and the iteration converges within [`MAX_DECOMPOSITION_ITERATIONS`].
pub fn symmetric_eigenvalues<D>(
    m: nalgebra::OMatrix<f64, D, D>,
) -> Option<nalgebra::OVector<f64, D>>
where
    D: nalgebra::Dim + nalgebra::DimSub<nalgebra::U1>,
    nalgebra::DefaultAllocator: nalgebra::allocator::Allocator<D, D>
        + nalgebra::allocator::Allocator<D>
        + nalgebra::allocator::Allocator<nalgebra::DimDiff<D, nalgebra::U1>>,
{
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    nalgebra::SymmetricEigen::try_new(m, f64::EPSILON, MAX_DECOMPOSITION_ITERATIONS)
        .map(|e| e.eigenvalues)
}

/// A rigid-body pose `g = (p, R) ∈ SE(3)`.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub r: Mat3,
    pub p: Vec3,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    pub fn identity() -> Self {
        Pose {
            r: Mat3::identity(),
            p: Vec3::zeros(),
        }
    }

    pub fn new(r: Mat3, p: Vec3) -> Self {
        Pose { r, p }
    }

    /// Pose from a position and a rotation vector `ξθ` (scenario files).
    pub fn from_position_rotvec(p: Vec3, rotvec: Vec3) -> Self {
        Pose {
            r: exp_so3(&rotvec),
            p,
        }
    }

    pub fn translation(p: Vec3) -> Self {
        Pose {
            r: Mat3::identity(),
            p,
        }
    }

    /// `g₁ g₂`.
    #[inline]
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            r: self.r * other.r,
            p: self.r * other.p + self.p,
        }
    }

    /// `g⁻¹ = (Rᵀ, −Rᵀp)`.
    #[inline]
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            p: -(rt * self.p),
        }
    }

    /// `g⁻¹ h` without forming the inverse explicitly.
    #[inline]
    pub fn inv_compose(&self, other: &Pose) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt * other.r,
            p: rt * (other.p - self.p),
        }
    }

    /// Transform a point: `R x + p`.
    #[inline]
    pub fn act(&self, x: &Vec3) -> Vec3 {
        self.r * x + self.p
    }

    /// Rotation vector `ξθ` of the rotation part.
    pub fn rotvec(&self) -> Vec3 {
        log_so3(&self.r)
    }

    /// Position followed by the rotation matrix in row-major order: the
    /// canonical 12-number serialisation used by the state fingerprint.
    pub fn to_array(&self) -> [f64; 12] {
        let mut a = [0.0; 12];
        a[..3].copy_from_slice(self.p.as_slice());
        for i in 0..3 {
            for j in 0..3 {
                a[3 + 3 * i + j] = self.r[(i, j)];
            }
        }
        a
    }

    pub fn from_array(a: &[f64; 12]) -> Pose {
        let p = Vec3::new(a[0], a[1], a[2]);
        let r = Mat3::new(a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11]);
        Pose { r, p }
    }

    /// Whether all twelve numbers are finite: `x − x` is `+0` for a finite
    /// `x` and NaN for `±∞` and NaN, so their sum is finite iff every one
    /// is (one test instead of twelve tests and branches; no number of the
    /// pose is changed or returned).
    #[inline]
    #[allow(clippy::eq_op)] // `x − x` is the test
    pub fn is_finite(&self) -> bool {
        let (r, p) = (self.r.as_slice(), self.p.as_slice());
        // Two sums of alternate numbers, so that the compiler pairs them
        // in one register (the order of the sum does not change whether
        // it is finite).
        let d = |x: f64| x - x;
        let even = d(r[0]) + d(r[2]) + d(r[4]) + d(r[6]) + d(r[8]) + d(p[1]);
        let odd = d(r[1]) + d(r[3]) + d(r[5]) + d(r[7]) + d(p[0]) + d(p[2]);
        (even + odd).is_finite()
    }
}

/// `â`: the skew-symmetric matrix with `â b = a × b`.
pub fn hat(a: &Vec3) -> Mat3 {
    Mat3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// `∨`: inverse of [`hat`] (reads the skew part of any matrix).
pub fn vee(m: &Mat3) -> Vec3 {
    Vec3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)])
}

/// `sk(R)∨ = ((R − Rᵀ)/2)∨ = ξ sin θ` (Appendix B.2.6).
pub fn sk_vee(r: &Mat3) -> Vec3 {
    Vec3::new(
        0.5 * (r[(2, 1)] - r[(1, 2)]),
        0.5 * (r[(0, 2)] - r[(2, 0)]),
        0.5 * (r[(1, 0)] - r[(0, 1)]),
    )
}

/// `sk(R) = (R − Rᵀ)/2`.
pub fn sk(r: &Mat3) -> Mat3 {
    (r - r.transpose()) * 0.5
}

/// `φ(R) = ½ tr(I − R) = 1 − cos θ`.
pub fn phi(r: &Mat3) -> f64 {
    0.5 * (3.0 - r.trace())
}

/// `ψ(g) = ½‖p‖² + φ(R)`: the storage function of Lemmas 1–3.
pub fn psi(g: &Pose) -> f64 {
    0.5 * g.p.norm_squared() + phi(&g.r)
}

/// Error vector `e(g) = [p; sk(R)∨]`.
pub fn error_vector(g: &Pose) -> Vec6 {
    let s = sk_vee(&g.r);
    Vec6::new(g.p.x, g.p.y, g.p.z, s.x, s.y, s.z)
}

/// Rodrigues' formula for `exp(ŵ)`; series near zero so the result is exact
/// to rounding for tiny angles (the observer steps are O(h)).
pub fn exp_so3(w: &Vec3) -> Mat3 {
    let th2 = w.norm_squared();
    let (a, b) = if th2 < 1e-8 {
        // sinθ/θ and (1−cosθ)/θ² to O(θ⁶).
        (
            1.0 - th2 / 6.0 + th2 * th2 / 120.0,
            0.5 - th2 / 24.0 + th2 * th2 / 720.0,
        )
    } else {
        let th = th2.sqrt();
        (th.sin() / th, (1.0 - th.cos()) / th2)
    };
    let k = hat(w);
    Mat3::identity() + k * a + (k * k) * b
}

/// Rotation vector of `R` (principal logarithm, θ ∈ [0, π]).
pub fn log_so3(r: &Mat3) -> Vec3 {
    let c = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let s = sk_vee(r);
    // atan2 keeps θ accurate at both ends, where acos alone does not.
    let th = s.norm().atan2(c);
    if th < 1e-6 {
        // θ/sinθ ≈ 1 + θ²/6.
        return s * (1.0 + th * th / 6.0);
    }
    if std::f64::consts::PI - th < 1e-3 {
        // Near π the skew part vanishes; read the axis from R + I = 2 ξξᵀ.
        let m = (r + Mat3::identity()) * 0.5;
        let (mut k, mut best) = (0, m[(0, 0)]);
        for i in 1..3 {
            if m[(i, i)] > best {
                best = m[(i, i)];
                k = i;
            }
        }
        let mut axis = m.column(k).into_owned() / best.max(1e-300).sqrt();
        axis /= axis.norm();
        // Fix the sign with the (tiny) skew part when it is informative.
        if axis.dot(&s) < 0.0 {
            axis = -axis;
        }
        return axis * th;
    }
    s * (th / th.sin())
}

/// Angle θ ∈ [0, π] of a rotation.
pub fn rotation_angle(r: &Mat3) -> f64 {
    // acos loses accuracy near 0; atan2 of (sin, cos) keeps it.
    let (s, c) = rotation_sin_cos(r);
    s.atan2(c)
}

/// The `(sin θ, cos θ)` that [`rotation_angle`] takes the `atan2` of:
/// `‖sk(R)∨‖` and `(tr R − 1)/2` clamped to `[−1, 1]`.
#[inline]
pub fn rotation_sin_cos(r: &Mat3) -> (f64, f64) {
    let c = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    (sk_vee(r).norm(), c)
}

/// Rotation from an sk-vector `w = ξ sin θ` (|θ| < π/2):
/// `R = exp((asin‖w‖/‖w‖) ŵ)` (design.md §1).
pub fn rotation_from_sk(w: &Vec3) -> Mat3 {
    let n = w.norm();
    if n < 1e-12 {
        return exp_so3(w);
    }
    let s = n.min(1.0).asin() / n;
    exp_so3(&(w * s))
}

/// [`exp_se3`] takes the series coefficients for `θ² <` this.
pub const EXP_SE3_SERIES_BELOW: f64 = 1e-8;

/// `(sinθ/θ, (1−cosθ)/θ², (θ−sinθ)/θ³)` of [`exp_se3`] from `θ²`, by libm.
/// One out-of-line function for the scalar path and every lane of
/// `crate::lanes` (the same machine code, so the same bits, whatever the
/// compiler would make of `sin`/`cos` inlined at two call sites).
#[inline(never)]
pub fn exp_se3_trig_coefficients(th2: f64) -> (f64, f64, f64) {
    let th = th2.sqrt();
    (
        th.sin() / th,
        (1.0 - th.cos()) / th2,
        (th - th.sin()) / (th2 * th),
    )
}

/// `exp(V̂)` on SE(3) for a twist `V = [v; ω]` (body velocity × time).
pub fn exp_se3(xi: &Vec6) -> Pose {
    let v = Vec3::new(xi[0], xi[1], xi[2]);
    let w = Vec3::new(xi[3], xi[4], xi[5]);
    let th2 = w.norm_squared();
    let (a, b, c) = if th2 < EXP_SE3_SERIES_BELOW {
        (
            1.0 - th2 / 6.0 + th2 * th2 / 120.0,
            0.5 - th2 / 24.0 + th2 * th2 / 720.0,
            1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0,
        )
    } else {
        exp_se3_trig_coefficients(th2)
    };
    let k = hat(&w);
    let k2 = k * k;
    let r = Mat3::identity() + k * a + k2 * b;
    let jl = Mat3::identity() + k * b + k2 * c;
    Pose { r, p: jl * v }
}

/// Twist `V` with `exp(V̂) = g` (inverse of [`exp_se3`]).
pub fn log_se3(g: &Pose) -> Vec6 {
    let w = log_so3(&g.r);
    let th2 = w.norm_squared();
    let k = hat(&w);
    // Inverse of the left Jacobian: I − ½ŵ + (1/θ² − (1+cosθ)/(2θ sinθ)) ŵ².
    let coef = if th2 < 1e-8 {
        1.0 / 12.0 + th2 / 720.0
    } else {
        let th = th2.sqrt();
        1.0 / th2 - (1.0 + th.cos()) / (2.0 * th * th.sin())
    };
    let jinv = Mat3::identity() - k * 0.5 + (k * k) * coef;
    let v = jinv * g.p;
    Vec6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// `Ad_g V = [R v + p̂ R ω; R ω]` (design.md §1).
#[inline]
pub fn ad_apply(g: &Pose, xi: &Vec6) -> Vec6 {
    let v = Vec3::new(xi[0], xi[1], xi[2]);
    let w = Vec3::new(xi[3], xi[4], xi[5]);
    let rw = g.r * w;
    let lin = g.r * v + g.p.cross(&rw);
    Vec6::new(lin.x, lin.y, lin.z, rw.x, rw.y, rw.z)
}

/// `Ad_g` as a 6×6 matrix.
pub fn ad_matrix(g: &Pose) -> Mat6 {
    let mut m = Mat6::zeros();
    let pr = hat(&g.p) * g.r;
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&g.r);
    m.fixed_view_mut::<3, 3>(0, 3).copy_from(&pr);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&g.r);
    m
}

/// `Ad_R V = [R v; R ω]`.
pub fn ad_rotation_apply(r: &Mat3, xi: &Vec6) -> Vec6 {
    let v = r * Vec3::new(xi[0], xi[1], xi[2]);
    let w = r * Vec3::new(xi[3], xi[4], xi[5]);
    Vec6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// `Ad_(I,d) V = [v + d × ω; ω]`: the bias adjoint of the pose law (4.1a).
pub fn ad_translation_apply(d: &Vec3, xi: &Vec6) -> Vec6 {
    let w = Vec3::new(xi[3], xi[4], xi[5]);
    let lin = Vec3::new(xi[0], xi[1], xi[2]) + d.cross(&w);
    Vec6::new(lin.x, lin.y, lin.z, w.x, w.y, w.z)
}

pub fn linear(xi: &Vec6) -> Vec3 {
    Vec3::new(xi[0], xi[1], xi[2])
}

pub fn angular(xi: &Vec6) -> Vec3 {
    Vec3::new(xi[3], xi[4], xi[5])
}

pub fn twist(v: &Vec3, w: &Vec3) -> Vec6 {
    Vec6::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `Pose::is_finite` (a sum of `x − x`) against the twelve tests it
    /// replaces: every number alone NaN, `±∞`, or the largest finite one.
    #[test]
    fn is_finite_tests_every_number() {
        let base = Pose::from_position_rotvec(Vec3::new(1.0, -2.0, 3.0), Vec3::new(0.1, 0.2, -0.3));
        assert!(base.is_finite());
        for k in 0..12 {
            for v in [
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::MAX,
                -f64::MAX,
                -0.0,
            ] {
                let mut g = base;
                if k < 9 {
                    g.r[(k / 3, k % 3)] = v;
                } else {
                    g.p[k - 9] = v;
                }
                let want = g.r.iter().all(|x| x.is_finite()) && g.p.iter().all(|x| x.is_finite());
                assert_eq!(g.is_finite(), want, "number {k} = {v}");
            }
        }
    }

    fn sample_pose(seed: u64) -> Pose {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let w = Vec3::new(next(), next(), next()) * 2.0;
        let p = Vec3::new(next(), next(), next()) * 5.0;
        Pose::from_position_rotvec(p, w)
    }

    fn close(a: &Pose, b: &Pose, tol: f64) -> bool {
        (a.r - b.r).norm() < tol && (a.p - b.p).norm() < tol
    }

    #[test]
    fn hat_vee_round_trip_and_cross_product() {
        let a = Vec3::new(0.3, -1.2, 2.5);
        let b = Vec3::new(-0.7, 0.1, 0.9);
        assert_eq!(vee(&hat(&a)), a);
        assert!((hat(&a) * b - a.cross(&b)).norm() < 1e-15);
        assert!((hat(&a) + hat(&a).transpose()).norm() == 0.0);
    }

    #[test]
    fn exp_log_so3_round_trip_including_small_and_near_pi() {
        for w in [
            Vec3::new(0.1, -0.2, 0.3),
            Vec3::new(1e-9, 2e-9, -1e-9),
            Vec3::new(0.0, 0.0, std::f64::consts::PI - 1e-4),
            Vec3::new(2.0, 1.0, -0.5),
        ] {
            let r = exp_so3(&w);
            assert!((r.transpose() * r - Mat3::identity()).norm() < 1e-14);
            assert!((r.determinant() - 1.0).abs() < 1e-14);
            let back = log_so3(&r);
            assert!((back - w).norm() < 1e-9, "{w:?} -> {back:?}");
        }
    }

    #[test]
    fn exp_log_se3_round_trip() {
        for seed in 0..50 {
            let g = sample_pose(seed);
            let xi = log_se3(&g);
            let back = exp_se3(&xi);
            assert!(close(&g, &back, 1e-10), "seed {seed}");
        }
    }

    #[test]
    fn exp_se3_matches_series_of_matrix_exponential() {
        // exp of the 4×4 twist matrix by a long Taylor series.
        let xi = Vec6::new(0.4, -0.3, 1.1, 0.7, -0.2, 0.5);
        let mut m = nalgebra::Matrix4::<f64>::zeros();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&hat(&angular(&xi)));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&linear(&xi));
        let mut term = nalgebra::Matrix4::<f64>::identity();
        let mut sum = term;
        for n in 1..40 {
            term = term * m / n as f64;
            sum += term;
        }
        let g = exp_se3(&xi);
        assert!((sum.fixed_view::<3, 3>(0, 0) - g.r).norm() < 1e-13);
        assert!((sum.fixed_view::<3, 1>(0, 3) - g.p).norm() < 1e-13);
    }

    #[test]
    fn adjoint_is_a_homomorphism_and_conjugates_twists() {
        for seed in 0..20 {
            let g1 = sample_pose(seed);
            let g2 = sample_pose(seed + 100);
            let lhs = ad_matrix(&g1.compose(&g2));
            let rhs = ad_matrix(&g1) * ad_matrix(&g2);
            assert!((lhs - rhs).norm() < 1e-11);
            assert!((ad_matrix(&g1.inverse()) * ad_matrix(&g1) - Mat6::identity()).norm() < 1e-12);
            // g exp(V̂) g⁻¹ = exp((Ad_g V)^).
            let xi = Vec6::new(0.1, 0.2, -0.3, 0.05, -0.4, 0.2);
            let a = g1.compose(&exp_se3(&xi)).compose(&g1.inverse());
            let b = exp_se3(&ad_apply(&g1, &xi));
            assert!(close(&a, &b, 1e-11));
            assert!((ad_apply(&g1, &xi) - ad_matrix(&g1) * xi).norm() < 1e-12);
        }
    }

    #[test]
    fn appendix_b_formulas() {
        let w = Vec3::new(0.3, -0.5, 0.4);
        let r = exp_so3(&w);
        let th = w.norm();
        // B.2.6: sk(R)∨ = ξ sin θ.
        assert!((sk_vee(&r) - w / th * th.sin()).norm() < 1e-15);
        assert!((vee(&sk(&r)) - sk_vee(&r)).norm() < 1e-15);
        // φ(R) = 1 − cos θ.
        assert!((phi(&r) - (1.0 - th.cos())).abs() < 1e-15);
        // B.1.2: aᵀ â b = 0.
        let b = Vec3::new(1.0, 2.0, 3.0);
        assert!(w.dot(&(hat(&w) * b)).abs() < 1e-15);
        // B.2.7: R sk(R)∨ = sk(R)∨ (the axis is fixed).
        assert!((r * sk_vee(&r) - sk_vee(&r)).norm() < 1e-15);
        // Rotation from an sk-vector inverts sk∨ for |θ| < π/2.
        assert!((rotation_from_sk(&sk_vee(&r)) - r).norm() < 1e-14);
        assert!((rotation_angle(&r) - th).abs() < 1e-15);
    }

    #[test]
    fn inverse_and_inv_compose_agree() {
        let g = sample_pose(3);
        let h = sample_pose(4);
        assert!(close(&g.compose(&g.inverse()), &Pose::identity(), 1e-14));
        assert!(close(&g.inv_compose(&h), &g.inverse().compose(&h), 1e-13));
        assert_eq!(Pose::from_array(&g.to_array()), g);
    }

    #[test]
    fn derivative_of_phi_is_sk_dot_omega() {
        // d/dt φ(R exp(tω̂)) at t=0 equals sk(R)∨ᵀ ω (used by Lemma 1).
        let r = exp_so3(&Vec3::new(0.4, 0.2, -0.6));
        let w = Vec3::new(0.3, -0.1, 0.8);
        let eps = 1e-6;
        let fd = (phi(&(r * exp_so3(&(w * eps)))) - phi(&(r * exp_so3(&(w * -eps))))) / (2.0 * eps);
        assert!((fd - sk_vee(&r).dot(&w)).abs() < 1e-9);
    }
}
