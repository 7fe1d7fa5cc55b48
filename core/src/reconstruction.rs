//! Error reconstruction from image features (thesis Appendix A) and the
//! Gauss–Newton pose fit used to start an observer from its first image.

use crate::camera::CameraModel;
use crate::features::{FeaturePoints, Image, MAX_FEATURES};
use crate::se3::{error_vector, hat, rotation_from_sk, Pose, Vec3, Vec6};
use nalgebra::{DMatrix, DVector, Matrix6};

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
    // Normal equations JᵀJ x = Jᵀ r accumulated point by point: no allocation.
    let mut jtj = Matrix6::<f64>::zeros();
    let mut jtr = Vec6::zeros();
    let f = image.as_slice();
    for (k, p) in points.as_slice().iter().enumerate() {
        let q = estimate.act(p);
        if !model.is_valid(&q) {
            return None;
        }
        let (uv, jac) = model.project_with_jacobian(&q);
        // Block = ∂f/∂q · R̄ · [I, −p̂_k].
        let a = jac * estimate.r;
        let b = -(a * hat(p));
        let mut blk = nalgebra::Matrix2x6::<f64>::zeros();
        blk.fixed_view_mut::<2, 3>(0, 0).copy_from(&a);
        blk.fixed_view_mut::<2, 3>(0, 3).copy_from(&b);
        let r = nalgebra::Vector2::new(f[2 * k] - uv[0], f[2 * k + 1] - uv[1]);
        jtj += blk.transpose() * blk;
        jtr += blk.transpose() * r;
    }
    if let Some(ch) = jtj.cholesky() {
        let x = ch.solve(&jtr);
        if x.iter().all(|v| v.is_finite()) {
            return Some(x);
        }
    }
    // Off the hot path: only a failed Cholesky pays for this check.
    if !(jtj.iter().all(|v| v.is_finite()) && jtr.iter().all(|v| v.is_finite())) {
        return Some(non_finite());
    }
    // Rank-deficient J: the Moore–Penrose pseudo-inverse by SVD.
    reconstruct_svd(model, estimate, points, image)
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

/// Gauss–Newton fit of `g_sj` to one image, from an initial guess: iterate
/// `ḡ ← ḡ · (R(e_R), e_p)` with `e = J† (f − f̄)` until the step is tiny.
/// `None` when it does not converge to a small reprojection error.
pub fn pose_fit(
    model: &CameraModel,
    points: &FeaturePoints,
    image: &Image,
    guess: &Pose,
) -> Option<Pose> {
    let mut g = *guess;
    for _ in 0..100 {
        let e = reconstruct(model, &g, points, image)?;
        if !e.iter().all(|v| v.is_finite()) {
            return None;
        }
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
        if dp.norm() + dw.norm() < 1e-13 * scale {
            break;
        }
    }
    let f = predict(model, &g, points)?;
    let res: f64 = f
        .as_slice()
        .iter()
        .zip(image.as_slice())
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt();
    let size: f64 = image.as_slice().iter().map(|v| v * v).sum::<f64>().sqrt();
    (res <= 1e-8 * (1.0 + size)).then_some(g)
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
