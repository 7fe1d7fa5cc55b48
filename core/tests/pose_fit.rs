//! The `pose_fit` reconstruction (docs/reconstruction.md): it agrees with
//! the first-order `e_e = J†(f − f̄)` of Appendix A to first order, is exact
//! far from the truth, falls back honestly, and closes the loop where the
//! first-order reconstruction diverges (ch. 4 scenario, noise and coarse h).

mod common;
use common::load;
use visync_core::camera::CameraModel;
use visync_core::features::FeaturePoints;
use visync_core::reconstruction::{oracle_error, predict, reconstruct, reconstruct_fit};
use visync_core::scenario::{Model, Reconstruction};
use visync_core::se3::{exp_se3, Pose, Vec3, Vec6};
use visync_core::{Simulation, Summary};

/// Run to the end or to the divergence (which then shows in the summary).
fn run(model: Model) -> Simulation {
    let mut sim = Simulation::new(model).unwrap();
    let _ = sim.run();
    sim
}

fn tetrahedron() -> FeaturePoints {
    FeaturePoints::new(&[
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(0.9428, 0.0, -0.3333),
        Vec3::new(-0.4714, 0.8165, -0.3333),
        Vec3::new(-0.4714, -0.8165, -0.3333),
    ])
    .unwrap()
}

fn panoramic() -> CameraModel {
    CameraModel::Panoramic {
        lambda: 400.0,
        a: 0.0281,
        b: 0.0234,
    }
}

fn truth() -> Pose {
    Pose::from_position_rotvec(Vec3::new(6.0, 1.0, -2.0), Vec3::new(0.1, 0.3, -0.2))
}

#[test]
fn pose_fit_agrees_with_the_first_order_reconstruction_to_first_order() {
    let (model, pts, g) = (panoramic(), tetrahedron(), truth());
    let f = predict(&model, &g, &pts).unwrap();
    let dir = Vec6::new(0.3, -0.2, 0.4, 0.2, 0.1, -0.3);
    let mut prev: Option<f64> = None;
    for n in 1..=3 {
        let eps = 10f64.powi(-(n + 1));
        let est = g.compose(&exp_se3(&(dir * eps)));
        let first = reconstruct(&model, &est, &pts, &f).unwrap();
        let fit = reconstruct_fit(&model, &est, &pts, &f).unwrap();
        // The difference is second order: ×10 smaller error, ×~100 smaller gap.
        let gap = (fit - first).norm();
        assert!(gap < 50.0 * eps * eps, "eps {eps}: gap {gap}");
        if let Some(p) = prev {
            assert!(p / gap > 50.0, "gap ratio {}", p / gap);
        }
        prev = Some(gap);
        // And the fit is the exact error (the oracle's) on a noise-free image.
        assert!((fit - oracle_error(&est, &g)).norm() < 1e-9);
    }
}

#[test]
fn pose_fit_is_exact_where_the_first_order_reconstruction_is_not() {
    let (model, pts, g) = (panoramic(), tetrahedron(), truth());
    let f = predict(&model, &g, &pts).unwrap();
    // 30° about a skew axis and 0.8 m off.
    let off = Pose::from_position_rotvec(
        Vec3::new(0.5, -0.4, 0.45),
        Vec3::new(1.0, -2.0, 2.0).normalize() * 30f64.to_radians(),
    );
    let est = g.compose(&off);
    let exact = oracle_error(&est, &g);
    let fit = reconstruct_fit(&model, &est, &pts, &f).unwrap();
    let first = reconstruct(&model, &est, &pts, &f).unwrap();
    assert!((fit - exact).norm() < 1e-9 * exact.norm());
    assert!(
        (first - exact).norm() > 0.05 * exact.norm(),
        "first order is {} off",
        (first - exact).norm() / exact.norm()
    );
}

#[test]
fn a_fit_that_cannot_explain_the_image_falls_back_to_first_order() {
    let (model, pts, g) = (panoramic(), tetrahedron(), truth());
    // An image no pose of these points produces: one point moved far.
    let mut f = predict(&model, &g, &pts).unwrap();
    f.as_mut_slice()[0] += 30.0;
    let first = reconstruct(&model, &g, &pts, &f).unwrap();
    assert_eq!(reconstruct_fit(&model, &g, &pts, &f), Err(Some(first)));
}

fn pose_fit(mut m: Model) -> Model {
    m.reconstruction = Reconstruction::PoseFit;
    m
}

fn final_position_error(s: &Summary) -> f64 {
    s.edges
        .iter()
        .map(|e| e.final_position_error_m.unwrap())
        .fold(0.0, f64::max)
}

#[test]
fn noise_free_ch4_pose_fit_converges_without_fallbacks() {
    let s = Summary::of(&run(pose_fit(load("ch4_pose.toml"))), "inproc", 0.0);
    assert!(!s.diverged);
    assert!(
        final_position_error(&s) < 1e-6,
        "{}",
        final_position_error(&s)
    );
    let f: Vec<u64> = s.edges.iter().map(|e| e.fit_fallbacks).collect();
    assert_eq!(f, [0, 0, 0, 0], "fallbacks per edge");
}

#[test]
fn pose_fit_converges_under_pixel_noise_where_first_order_diverges() {
    // Measured on the first-order reconstruction: seeds 2 and 4 of 0–7
    // diverge at pixel_std = 0.01 (models/campaigns/robustness.toml pins them).
    let mut base = load("ch4_pose.toml");
    base.noise.pixel_std = 0.01;
    for seed in 0..8 {
        let mut m = base.clone();
        m.noise.seed = seed;
        let s = Summary::of(&run(pose_fit(m.clone())), "inproc", 0.0);
        assert!(!s.diverged, "seed {seed}: {:?}", s.divergence);
        let p = final_position_error(&s);
        assert!(p < 0.01, "seed {seed}: final position error {p} m");
        if seed == 2 || seed == 4 {
            assert!(Summary::of(&run(m), "inproc", 0.0).diverged, "seed {seed}");
        }
    }
}

#[test]
fn pose_fit_converges_at_h_10_ms_where_first_order_diverges() {
    let mut m = load("ch4_pose.toml");
    m.h = 0.01;
    m.steps = 500;
    assert!(Summary::of(&run(m.clone()), "inproc", 0.0).diverged);
    let s = Summary::of(&run(pose_fit(m)), "inproc", 0.0);
    assert!(!s.diverged, "{:?}", s.divergence);
    assert!(
        final_position_error(&s) < 0.01,
        "{}",
        final_position_error(&s)
    );
}
