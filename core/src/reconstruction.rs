//! Error reconstruction from image features (thesis Appendix A) and the
//! Gauss–Newton pose fit used to start an observer from its first image.

use crate::camera::CameraModel;
use crate::features::{FeaturePoints, Image, MAX_FEATURES};
use crate::se3::{error_vector, hat, rotation_from_sk, Pose, Vec3, Vec6};
use nalgebra::{DMatrix, DVector};

/// Predicted image `f̄` of the feature points at the estimate `ḡ`; `None`
/// when a predicted point is not imageable.
pub fn predict(model: &CameraModel, estimate: &Pose, points: &FeaturePoints) -> Option<Image> {
    let mut f = [0.0; 2 * MAX_FEATURES];
    for (k, p) in points.as_slice().iter().enumerate() {
        let q = estimate.act(p);
        if !model.is_valid(&q) {
            return None;
        }
        let uv = model.project(&q);
        f[2 * k] = uv[0];
        f[2 * k + 1] = uv[1];
    }
    Image::from_slice(&f[..2 * points.len()])
}

/// `e_e = J(ḡ)† (f − f̄)` (Appendix A): first-order estimate of
/// `e(ḡ⁻¹ g_sj)` from the measured image `f`. `None` when the estimate's
/// predicted points are not imageable (the observer then coasts). When `J`
/// or `f − f̄` is not finite the result is [`non_finite`]: the caller's
/// divergence test names it (an SVD of it would never converge).
pub fn reconstruct(
    model: &CameraModel,
    estimate: &Pose,
    points: &FeaturePoints,
    image: &Image,
) -> Option<Vec6> {
    if image.points() != points.len() {
        return None;
    }
    // Normal equations JᵀJ x = Jᵀ r accumulated point by point, without
    // forming J or allocating. Each point's 2×6 block of J is
    // `[a, b] = ∂f/∂q · R̄ · [I, −p̂_k]`; only the lower triangle of JᵀJ is
    // built (the Cholesky factorisation reads no other entry). Every entry
    // is the sum nalgebra's `blkᵀ blk` forms, in its order: bit-identical.
    let mut jtj = [[0.0f64; 6]; 6];
    let mut jtr = [0.0f64; 6];
    let f = image.as_slice();
    for (k, p) in points.as_slice().iter().enumerate() {
        let q = estimate.act(p);
        let (uv, jac) = model.valid_projection_jacobian(&q)?;
        let a = jac * estimate.r;
        // b = −a p̂ with p̂'s zeros skipped: p̂ = [[0, −z, y], [z, 0, −x], [−y, x, 0]].
        let mut blk = [[0.0f64; 6]; 2];
        for (row, out) in blk.iter_mut().enumerate() {
            let (a0, a1, a2) = (a[(row, 0)], a[(row, 1)], a[(row, 2)]);
            *out = [
                a0,
                a1,
                a2,
                -(a1 * p.z + a2 * -p.y),
                -(a0 * -p.z + a2 * p.x),
                -(a0 * p.y + a1 * -p.x),
            ];
        }
        let r = [f[2 * k] - uv[0], f[2 * k + 1] - uv[1]];
        let [b0, b1] = blk;
        // Unrolled by hand (indices known at compile time: no bounds checks).
        macro_rules! acc {
            ($($i:literal: $($j:literal)*;)*) => {$(
                $(jtj[$i][$j] += b0[$i] * b0[$j] + b1[$i] * b1[$j];)*
                jtr[$i] += b0[$i] * r[0] + b1[$i] * r[1];
            )*};
        }
        acc! {
            0: 0;
            1: 0 1;
            2: 0 1 2;
            3: 0 1 2 3;
            4: 0 1 2 3 4;
            5: 0 1 2 3 4 5;
        }
    }
    if let Some(x) = cholesky_solve6(jtj, jtr) {
        if x.iter().all(|v| v.is_finite()) {
            return Some(Vec6::from(x));
        }
    }
    // Off the hot path: only a failed Cholesky pays for this check.
    if !(jtj.iter().flatten().all(|v| v.is_finite()) && jtr.iter().all(|v| v.is_finite())) {
        return Some(non_finite());
    }
    // Rank-deficient J: the Moore–Penrose pseudo-inverse by SVD.
    reconstruct_svd(model, estimate, points, image)
}

/// Solve `M x = b` for a symmetric 6×6 `M` given by its lower triangle
/// (`m[row][col]`, `row ≥ col`) by Cholesky factorisation; `None` when a
/// pivot is zero, negative or NaN. Every operation is the one nalgebra's
/// `Matrix6::cholesky().solve()` performs, in its order (its `axpy`
/// `y ← (−l)·x·1 + 1·y` is `y − l·x` exactly; its dot products start at
/// +0.0), so the result is bit-identical to it, without the generic
/// views, strides and the copy of the matrix (design.md §5 digests).
#[inline]
pub fn cholesky_solve6(mut m: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    for j in 0..6 {
        for k in 0..j {
            let f = m[j][k];
            // Indexed (not `iter_mut`): the constant bounds unroll this loop.
            #[allow(clippy::needless_range_loop)]
            for r in j..6 {
                m[r][j] -= f * m[r][k];
            }
        }
        let d = m[j][j];
        // nalgebra's `sqrt_denom`: zero is refused, `try_sqrt` refuses < 0 and NaN.
        if d == 0.0 || d.is_nan() || d < 0.0 {
            return None;
        }
        let d = d.sqrt();
        m[j][j] = d;
        for row in m.iter_mut().skip(j + 1) {
            row[j] /= d;
        }
    }
    // L y = b, then Lᵀ x = y.
    for i in 0..6 {
        let c = b[i] / m[i][i];
        b[i] = c;
        for r in i + 1..6 {
            b[r] -= c * m[r][i];
        }
    }
    for i in (0..6).rev() {
        let mut dot = 0.0;
        for k in i + 1..6 {
            dot += m[k][i] * b[k];
        }
        b[i] = (b[i] - dot) / m[i][i];
    }
    Some(b)
}

/// The same `e_e` through an explicit SVD pseudo-inverse of the stacked
/// `J` (heap-allocated): the fallback for rank-deficient `J`, and the
/// baseline `visync bench` compares the normal-equation path against.
pub fn reconstruct_svd(
    model: &CameraModel,
    estimate: &Pose,
    points: &FeaturePoints,
    image: &Image,
) -> Option<Vec6> {
    let s = points.len();
    let mut j = DMatrix::<f64>::zeros(2 * s, 6);
    let mut r = DVector::<f64>::zeros(2 * s);
    let f = image.as_slice();
    for (k, p) in points.as_slice().iter().enumerate() {
        let q = estimate.act(p);
        let uv = model.project(&q);
        let a = model.jacobian(&q) * estimate.r;
        let b = -(a * hat(p));
        j.view_mut((2 * k, 0), (2, 3)).copy_from(&a);
        j.view_mut((2 * k, 3), (2, 3)).copy_from(&b);
        r[2 * k] = f[2 * k] - uv[0];
        r[2 * k + 1] = f[2 * k + 1] - uv[1];
    }
    if !(j.iter().all(|v| v.is_finite()) && r.iter().all(|v| v.is_finite())) {
        return Some(non_finite());
    }
    // nalgebra's `pseudo_inverse` with an iteration cap: same tolerance
    // (5 ε), so a converging SVD gives the same bits.
    let svd = nalgebra::SVD::try_new_unordered(
        j,
        true,
        true,
        5.0 * f64::EPSILON,
        crate::se3::MAX_DECOMPOSITION_ITERATIONS,
    );
    let Some(pinv) = svd.and_then(|s| s.pseudo_inverse(1e-12).ok()) else {
        return Some(non_finite());
    };
    let x = pinv * r;
    let out = Vec6::from_iterator(x.iter().copied());
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// The `e_e` of a reconstruction whose inputs were not finite: NaN, so that
/// the divergence test of the step ends the run naming the edge.
pub fn non_finite() -> Vec6 {
    Vec6::repeat(f64::NAN)
}

/// `e_e` for the oracle mode: the exact `e(ḡ⁻¹ g_sj)`.
pub fn oracle_error(estimate: &Pose, g_sj: &Pose) -> Vec6 {
    error_vector(&estimate.inv_compose(g_sj))
}

/// Settings of the Gauss–Newton fit [`fit_pose`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Iteration cap: the cost is bounded and the same in every front.
    pub max_iterations: u32,
    /// Converged once a step's `|δp| + |δw|` is below `step_tol · max(|p|, 1)`.
    pub step_tol: f64,
    /// Whether reaching the cap without that is a failure (the tracking
    /// fit) or the residual test alone decides (the start fit).
    pub require_convergence: bool,
    /// Accept only a reprojection residual `‖f − f̄‖ ≤ residual_tol · (1 + ‖f‖)`:
    /// a fit caught in a wrong local minimum does not explain the image.
    pub residual_tol: f64,
}

impl FitOptions {
    /// The observer start from the first image: converge fully on a
    /// noise-free image, from a guess that may be far off.
    pub const START: FitOptions = FitOptions {
        max_iterations: 100,
        step_tol: 1e-13,
        require_convergence: false,
        residual_tol: 1e-8,
    };
    /// The per-step `pose_fit` reconstruction: warm-started from the
    /// current estimate (already close), so a few iterations converge
    /// (quadratically on a noise-free image: a step below 10⁻⁶ leaves an
    /// error of order 10⁻¹², while the panoramic images of ch. 4, |f| ≈
    /// 1200, put the rounding floor of a step near 10⁻⁸); the cap lets a
    /// fit from a far estimate (the desired pose, 10 m off) converge too
    /// (9–17 iterations measured). The residual bound admits pixel noise and
    /// rejects a wrong minimum (its residual is of the order of the image).
    pub const TRACK: FitOptions = FitOptions {
        max_iterations: 20,
        step_tol: 1e-6,
        require_convergence: true,
        residual_tol: 1e-2,
    };
}

/// Why [`fit_pose`] gave no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FitFailure {
    /// A predicted point left the imageable set, or the image does not match the points.
    NotImageable,
    /// The iteration cap was reached before the step became tiny.
    NotConverged,
    /// Converged, but the pose does not explain the image (residual above the bound).
    Residual,
}

impl FitFailure {
    pub fn reason(self) -> &'static str {
        match self {
            FitFailure::NotImageable => "a predicted feature point is not imageable",
            FitFailure::NotConverged => "Gauss-Newton did not converge within its iteration cap",
            FitFailure::Residual => "Gauss-Newton did not converge to a small reprojection error",
        }
    }
}

/// An accepted fit: the pose and the iterations it took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub pose: Pose,
    pub iterations: u32,
}

/// Gauss–Newton fit of `g_sj` to one image, from an initial guess: iterate
/// `ḡ ← ḡ · (R(e_R), e_p)` with `e = J(ḡ)† (f − f̄)` (the Appendix A
/// reconstruction at the current iterate) until the step is tiny, with a
/// trust region on each step. The first step is exactly the first-order
/// `e_e` at the guess, returned as `first` whenever it exists (the
/// fallback of the `pose_fit` reconstruction).
pub fn fit_pose(
    model: &CameraModel,
    points: &FeaturePoints,
    image: &Image,
    guess: &Pose,
    opts: &FitOptions,
) -> (Result<Fit, FitFailure>, Option<Vec6>) {
    let mut g = *guess;
    let mut first = None;
    let mut converged = false;
    let mut iterations = 0;
    while iterations < opts.max_iterations {
        iterations += 1;
        let Some(e) = reconstruct(model, &g, points, image) else {
            return (Err(FitFailure::NotImageable), first);
        };
        // A non-finite step would poison the pose (and never converge).
        if !e.iter().all(|v| v.is_finite()) {
            return (Err(FitFailure::NotImageable), first);
        }
        first.get_or_insert(e);
        let mut dp = Vec3::new(e[0], e[1], e[2]);
        let mut dw = Vec3::new(e[3], e[4], e[5]);
        // Trust region: an sk-vector must stay inside the unit ball, and a
        // long position step is shortened to keep the points imageable.
        let scale = g.p.norm().max(1.0);
        if dp.norm() > 0.5 * scale {
            dp *= 0.5 * scale / dp.norm();
        }
        if dw.norm() > 0.5 {
            dw *= 0.5 / dw.norm();
        }
        g = g.compose(&Pose::new(rotation_from_sk(&dw), dp));
        if dp.norm() + dw.norm() < opts.step_tol * scale {
            converged = true;
            break;
        }
    }
    if opts.require_convergence && !converged {
        return (Err(FitFailure::NotConverged), first);
    }
    let Some(f) = predict(model, &g, points) else {
        return (Err(FitFailure::NotImageable), first);
    };
    let res: f64 = f
        .as_slice()
        .iter()
        .zip(image.as_slice())
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    let size: f64 = image.as_slice().iter().map(|v| v * v).sum::<f64>().sqrt();
    if res <= opts.residual_tol * (1.0 + size) {
        (
            Ok(Fit {
                pose: g,
                iterations,
            }),
            first,
        )
    } else {
        (Err(FitFailure::Residual), first)
    }
}

/// The observer start: [`fit_pose`] with [`FitOptions::START`].
pub fn pose_fit(
    model: &CameraModel,
    points: &FeaturePoints,
    image: &Image,
    guess: &Pose,
) -> Option<Pose> {
    fit_pose(model, points, image, guess, &FitOptions::START)
        .0
        .ok()
        .map(|f| f.pose)
}

/// The `pose_fit` reconstruction of one edge-step: `e_e = e(ḡ⁻¹ ĝ)` with
/// `ĝ` the pose that best explains the image, fitted from the estimate `ḡ`
/// ([`FitOptions::TRACK`]). Its first Gauss–Newton step is the first-order
/// `J(ḡ)† (f − f̄)`, and the later steps change it only at second order in
/// the error, so the two agree to first order; beyond, this one is exact on
/// noise-free images. `Ok` = the fit's `e_e`; `Err(Some(e))` = the fit
/// failed and `e` is the first-order `e_e` to fall back on; `Err(None)` =
/// not even that exists (the observer coasts, as with the first-order one).
pub fn reconstruct_fit(
    model: &CameraModel,
    estimate: &Pose,
    points: &FeaturePoints,
    image: &Image,
) -> Result<Vec6, Option<Vec6>> {
    let (fit, first) = fit_pose(model, points, image, estimate, &FitOptions::TRACK);
    fit.ok()
        .map(|f| error_vector(&estimate.inv_compose(&f.pose)))
        .filter(|e| e.iter().all(|v| v.is_finite()))
        .ok_or(first)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{exp_se3, Vec3};

    fn tetrahedron() -> FeaturePoints {
        FeaturePoints::new(&[
            Vec3::new(0.0, 0.0, 1.0),
            Vec3::new(0.9428, 0.0, -0.3333),
            Vec3::new(-0.4714, 0.8165, -0.3333),
            Vec3::new(-0.4714, -0.8165, -0.3333),
        ])
        .unwrap()
    }

    fn image_of(model: &CameraModel, g: &Pose) -> Image {
        predict(model, g, &tetrahedron()).unwrap()
    }

    fn check_first_order(model: CameraModel, truth: Pose) {
        let pts = tetrahedron();
        let f = image_of(&model, &truth);
        // Errors shrink by 10 per step: the reconstruction residual must shrink by ~100.
        let dir = Vec6::new(0.3, -0.2, 0.4, 0.2, 0.1, -0.3);
        let mut prev = None;
        for n in 1..=3 {
            let eps = 10f64.powi(-(n + 1));
            let estimate = truth.compose(&exp_se3(&(dir * eps)));
            let e_e = reconstruct(&model, &estimate, &pts, &f).unwrap();
            let exact = oracle_error(&estimate, &truth);
            let res = (e_e - exact).norm();
            assert!(
                res < 10.0 * eps * eps * (1.0 + truth.p.norm()),
                "eps {eps}: {res}"
            );
            if let Some(p) = prev {
                let ratio: f64 = p / res;
                assert!(ratio > 50.0, "residual ratio {ratio}");
            }
            prev = Some(res);
        }
    }

    #[test]
    fn reconstruction_is_first_order_accurate_pinhole() {
        check_first_order(
            CameraModel::Pinhole { lambda: 1.0 },
            Pose::from_position_rotvec(Vec3::new(0.5, -0.3, 6.0), Vec3::new(0.2, -0.4, 0.1)),
        );
    }

    #[test]
    fn reconstruction_is_first_order_accurate_panoramic() {
        check_first_order(
            CameraModel::Panoramic {
                lambda: 400.0,
                a: 0.0281,
                b: 0.0234,
            },
            Pose::from_position_rotvec(Vec3::new(6.0, 1.0, -2.0), Vec3::new(0.1, 0.3, -0.2)),
        );
    }

    #[test]
    fn reconstruction_is_zero_at_the_truth() {
        let model = CameraModel::Pinhole { lambda: 1.0 };
        let truth = Pose::from_position_rotvec(Vec3::new(0.1, 0.2, 5.0), Vec3::new(0.0, 0.3, 0.0));
        let e = reconstruct(&model, &truth, &tetrahedron(), &image_of(&model, &truth)).unwrap();
        assert!(e.norm() < 1e-12);
    }

    #[test]
    fn pose_fit_recovers_the_pose_from_one_image() {
        let model = CameraModel::Pinhole { lambda: 1.0 };
        let truth =
            Pose::from_position_rotvec(Vec3::new(0.4, -0.2, 7.0), Vec3::new(0.3, -0.5, 0.2));
        let guess = Pose::translation(Vec3::new(0.0, 0.0, 5.0));
        let g = pose_fit(&model, &tetrahedron(), &image_of(&model, &truth), &guess).unwrap();
        assert!((g.p - truth.p).norm() < 1e-8);
        assert!((g.r - truth.r).norm() < 1e-8);
    }
}
