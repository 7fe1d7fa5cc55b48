//! The four-edge batch reconstruction, pose updates, render and pose law
//! (`visync_core::lanes`) against the scalar `reconstruct`, `exp_se3`,
//! `Pose::compose`, `render_into` and `Controller::update` they must equal
//! bit for bit on every lane
//! (design.md §5: agents and FMUs step one body at a time through the
//! scalar path, `visync run` through the batch).

use proptest::prelude::*;
use visync_core::camera::CameraModel;
use visync_core::camera::{Camera, Mirror};
use visync_core::features::{render_into, set_image, Frame};
use visync_core::features::{FeaturePoints, Image};
use visync_core::lanes::{
    renders_in_lanes, Batch, MotionBatch, ReconLawBatch, RenderBatch, RenderLawBatch,
};
use visync_core::law::{Controller, Gains, LawKind, ObserverEdge, Role};
use visync_core::metrics::{EdgeErrorTerms, EdgeTerm};
use visync_core::reconstruction::{predict, reconstruct};
use visync_core::se3::{ad_apply, exp_se3, Pose, Vec3, Vec6, EXP_SE3_SERIES_BELOW};

fn bits(x: Option<Vec6>) -> Option<[u64; 6]> {
    x.map(|v| std::array::from_fn(|i| v[i].to_bits()))
}

/// One edge: camera, estimate, points and the image it reconstructs from.
#[derive(Debug, Clone)]
struct Edge {
    model: CameraModel,
    estimate: Pose,
    points: FeaturePoints,
    image: Image,
}

fn vec3(r: f64) -> impl Strategy<Value = Vec3> {
    proptest::array::uniform3(-r..r).prop_map(Vec3::from)
}

/// Mostly imageable edges near the operating point of each camera (the
/// tree benchmarks'), some far off (points behind the pinhole, on the
/// mirror axis), some with a non-finite image or estimate, some exactly at
/// the truth (a zero residual: signed zeros in `Jᵀ r`).
fn edge() -> impl Strategy<Value = Edge> {
    (
        proptest::bool::ANY,
        0.5f64..2.0,
        0u8..10,
        vec3(0.3),
        vec3(0.3),
        vec3(0.1),
        vec3(0.1),
        vec3(0.05),
        vec3(8.0),
        proptest::collection::vec(-1.0f64..1.0, 8),
    )
        .prop_map(|(pan, lambda, case, dp, dw, ep, ew, ptj, far, noise)| {
            let model = if pan {
                CameraModel::Panoramic {
                    lambda: lambda * 1000.0,
                    a: 0.0281,
                    b: 0.0234,
                }
            } else {
                CameraModel::Pinhole { lambda }
            };
            let base = if pan {
                Vec3::new(0.2, 5.0, 0.3)
            } else {
                Vec3::new(0.2, -0.1, 5.0)
            };
            let p = match case {
                0 => far,                      // anywhere: often not imageable
                1 => Vec3::new(0.0, 0.0, 5.0), // on the mirror axis
                _ => base + dp,
            };
            let truth = Pose::from_position_rotvec(p, dw);
            let estimate = Pose::from_position_rotvec(p + ep, dw + ew);
            let pts = [
                Vec3::new(0.0, 0.0, 1.0) + ptj,
                Vec3::new(0.9428, 0.0, -0.3333),
                Vec3::new(-0.4714, 0.8165, -0.3333) - ptj,
                Vec3::new(-0.4714, -0.8165, -0.3333),
            ];
            let points = FeaturePoints::new(&pts).expect("4 points");
            let mut f: Vec<f64> = match predict(&model, &truth, &points) {
                Some(img) => img.as_slice().to_vec(),
                None => noise.iter().map(|v| v * 100.0).collect(),
            };
            match case {
                2 => f[3] = f64::NAN,
                3 => f[0] = f64::INFINITY,
                4 => {
                    // The estimate at the truth: a zero residual.
                    return Edge {
                        model,
                        estimate: truth,
                        points,
                        image: predict(&model, &truth, &points)
                            .unwrap_or_else(|| Image::from_slice(&f).expect("8 values")),
                    };
                }
                _ => {
                    for (v, n) in f.iter_mut().zip(&noise) {
                        *v += n * 1e-3;
                    }
                }
            }
            let mut estimate = estimate;
            if case == 5 {
                estimate.p.x = f64::NAN;
            }
            Edge {
                model,
                estimate,
                points,
                image: Image::from_slice(&f).expect("8 values"),
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// Any number of edges (not only multiples of 4), both camera kinds
    /// interleaved (a kind change flushes a partial group): every edge's
    /// batch result is the scalar result, bit for bit, `None` included.
    #[test]
    fn batch_reconstruction_equals_the_scalar_path_bit_for_bit(
        edges in proptest::collection::vec(edge(), 1..14),
    ) {
        let mut batch = Batch::<usize>::default();
        let mut got: Vec<Option<Option<Vec6>>> = vec![None; edges.len()];
        for (i, e) in edges.iter().enumerate() {
            prop_assert!(Batch::<usize>::takes(&e.points, &e.image));
            if !batch.push(i, &e.model, &e.estimate, &e.points, &e.image) {
                batch.flush(|t, x| got[t] = Some(x));
                prop_assert!(batch.push(i, &e.model, &e.estimate, &e.points, &e.image));
            }
        }
        batch.flush(|t, x| got[t] = Some(x));
        for (i, e) in edges.iter().enumerate() {
            let want = reconstruct(&e.model, &e.estimate, &e.points, &e.image);
            let have = got[i].expect("every pushed edge is reconstructed once");
            prop_assert_eq!(bits(have), bits(want), "edge {} of {}: {:?}", i, edges.len(), e);
        }
    }
}

/// The properties above are not vacuous: the generated edges reach the
/// common path, the coasting (`None`) and the non-finite results.
#[test]
fn the_generator_reaches_every_branch() {
    use proptest::strategy::ValueTree;
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let (mut some, mut none, mut nan) = (0, 0, 0);
    for _ in 0..400 {
        let e = edge().new_tree(&mut runner).expect("edge").current();
        match reconstruct(&e.model, &e.estimate, &e.points, &e.image) {
            Some(x) if x.iter().all(|v| v.is_finite()) => some += 1,
            Some(_) => nan += 1,
            None => none += 1,
        }
    }
    assert!(some > 100 && none > 10 && nan > 10, "{some} {none} {nan}");
}

/// The bits of a pose, every NaN as one canonical NaN: which NaN (sign,
/// payload) an operation on NaN operands returns follows the operand order
/// the compiler picks at each call site, which Rust leaves open (the scalar
/// `exp_se3` inlined into this test and into the batch's own fallback gave
/// NaNs of opposite signs on the regression case), so no path, scalar or
/// batch, fixes it; the batch still hands a non-finite lane to its scalar
/// fallback (design.md §5, "Determinism").
fn pose_bits(g: &Pose) -> [u64; 12] {
    g.to_array().map(|x| {
        if x.is_nan() {
            f64::NAN.to_bits()
        } else {
            x.to_bits()
        }
    })
}

/// A twist (`h V`-sized, large, at the series bound `θ² = 1e-8` of
/// `exp_se3`, zero of either sign, or with a NaN/∞), as the observers and
/// plants feed `exp_se3`.
fn twist() -> impl Strategy<Value = Vec6> {
    (
        0u8..10,
        proptest::array::uniform6(-1.0f64..1.0),
        -1e-3f64..1e-3,
    )
        .prop_map(|(case, x, t)| {
            let mut v = Vec6::from(x);
            match case {
                0 => v *= 3.0, // θ up to ≈ 5: the trigonometric branch
                1 => {
                    // θ² just below / at / above the series bound.
                    let w = Vec3::new(v[3], v[4], v[5]).normalize()
                        * (EXP_SE3_SERIES_BELOW * (1.0 + t)).sqrt();
                    (v[3], v[4], v[5]) = (w.x, w.y, w.z);
                }
                2 => v = Vec6::zeros(),
                3 => v = -Vec6::zeros(),
                4 => v[4] = f64::NAN,
                5 => v[1] = f64::INFINITY,
                _ => v *= 1e-3 + t.abs() * 10.0, // an observer step: θ ≈ 1e-4 … 1e-2
            }
            v
        })
}

fn pose() -> impl Strategy<Value = Pose> {
    (0u8..12, vec3(10.0), vec3(3.0)).prop_map(|(case, p, w)| {
        let mut g = Pose::from_position_rotvec(p, w);
        match case {
            0 => g.r[(1, 2)] = f64::NAN,
            1 => g.p.z = f64::NEG_INFINITY,
            2 => g = Pose::identity(),
            3 => g.p = -Vec3::zeros(),
            _ => {}
        }
        g
    })
}

/// One update: an observer's `(ξ_L, ḡ, ξ_R)`, an observer's
/// `(g_is, V_wi, h, ḡ, ξ_R)` (`ξ_L` computed in the lanes) or a plant's
/// `(g, ξ)`; `Some(h)`: `ξ_R` pushed as `(ξ_R, h)`, for `ξ_R h`
/// (`push_observer_of_scaled`, `push_plant_scaled`).
#[derive(Debug, Clone)]
enum Motion {
    Observer(Vec6, Pose, Vec6),
    ObserverOf((Pose, Vec6, f64), Pose, Vec6, Option<f64>),
    Plant(Pose, Vec6, Option<f64>),
}

fn motion() -> impl Strategy<Value = Motion> {
    let of = (pose(), twist(), 1e-3f64..0.1);
    // A step far from 1 (and a negative one): `ξ_R h` differs from `ξ_R`.
    let scale = prop_oneof![Just(None), (1e-3f64..0.1).prop_map(Some), Just(Some(-7.5))];
    (0u8..3, twist(), pose(), twist(), of, scale).prop_map(|(kind, l, g, r, of, s)| match kind {
        0 => Motion::Observer(l, g, r),
        1 => Motion::ObserverOf(of, g, r, s),
        _ => Motion::Plant(g, r, s),
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// Observer and plant updates interleaved (a kind change flushes a
    /// partial group): every lane's pose is the scalar
    /// `exp_se3(ξ_L).compose(ḡ).compose(&exp_se3(ξ_R))` (`ξ_L` given, or
    /// `ad_apply(&g_is.inverse(), V_wi) * −h`) resp.
    /// `g.compose(&exp_se3(ξ))` (`Controller::advance_observers`,
    /// `Plant::advance`), bit for bit.
    #[test]
    fn batch_motion_equals_the_scalar_path_bit_for_bit(
        ms in proptest::collection::vec(motion(), 1..14),
    ) {
        let mut batch = MotionBatch::<usize>::default();
        let mut got: Vec<Option<Pose>> = vec![None; ms.len()];
        let push = |b: &mut MotionBatch<usize>, i: usize, m: &Motion| match m {
            Motion::Observer(l, g, r) => b.push_observer(i, l, g, r),
            Motion::ObserverOf((s, v, h), g, r, None) => b.push_observer_of(i, (s, v, *h), g, r),
            Motion::ObserverOf((s, v, h), g, r, Some(k)) => {
                b.push_observer_of_scaled(i, (s, v, *h), g, (r, *k))
            }
            Motion::Plant(g, r, None) => b.push_plant(i, g, r),
            Motion::Plant(g, r, Some(k)) => b.push_plant_scaled(i, g, (r, *k)),
        };
        for (i, m) in ms.iter().enumerate() {
            if !push(&mut batch, i, m) {
                batch.flush(|t, g| got[t] = Some(g));
                prop_assert!(push(&mut batch, i, m));
            }
        }
        batch.flush(|t, g| got[t] = Some(g));
        for (i, m) in ms.iter().enumerate() {
            let want = match m {
                Motion::Observer(l, g, r) => exp_se3(l).compose(g).compose(&exp_se3(r)),
                Motion::ObserverOf((s, v, h), g, r, k) => {
                    // `Controller::begin_observer_advance`'s `ξ_L`, and
                    // `observer_right_twist`'s `ξ_R = u h`.
                    let l = ad_apply(&s.inverse(), v) * -h;
                    let r = k.map_or(*r, |k| r * k);
                    exp_se3(&l).compose(g).compose(&exp_se3(&r))
                }
                // `Plant::begin_advance`'s `input * h`.
                Motion::Plant(g, r, k) => g.compose(&exp_se3(&k.map_or(*r, |k| r * k))),
            };
            let have = got[i].expect("every pushed update is computed once");
            prop_assert_eq!(pose_bits(&have), pose_bits(&want), "update {} of {}: {:?}", i, ms.len(), m);
        }
    }
}

/// The twists above reach both branches of `exp_se3` and non-finite poses.
#[test]
fn the_twists_reach_both_exp_branches() {
    use proptest::strategy::ValueTree;
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let (mut series, mut trig, mut bad) = (0, 0, 0);
    for _ in 0..400 {
        let v = twist().new_tree(&mut runner).expect("twist").current();
        let th2 = Vec3::new(v[3], v[4], v[5]).norm_squared();
        if th2 < EXP_SE3_SERIES_BELOW {
            series += 1;
        } else {
            trig += 1;
        }
        if !exp_se3(&v).is_finite() {
            bad += 1;
        }
    }
    assert!(
        series > 50 && trig > 50 && bad > 20,
        "{series} {trig} {bad}"
    );
}

/// One render: the camera, `g_is`, `g_ij`, the target's points.
#[derive(Debug, Clone)]
struct Render {
    camera: Camera,
    g_is: Pose,
    g_ij: Pose,
    points: FeaturePoints,
}

/// Both cameras (the panoramic one with the physical or the unbounded
/// mirror), mostly targets where they image them (the trees'), some
/// anywhere (behind the pinhole, off the mirror), some with a non-finite or
/// huge pose (non-finite or overflowing image values), an identity or
/// negative-zero mount.
fn render_case() -> impl Strategy<Value = Render> {
    (0u8..3).prop_flat_map(render_case_of)
}

/// [`render_case`] of one camera (0: the pinhole, 1: the panoramic camera
/// with the physical mirror, 2: with the unbounded one).
fn render_case_of(cam: u8) -> impl Strategy<Value = Render> {
    (
        (Just(cam), 0.5f64..2.0),
        0u8..12,
        vec3(0.5),
        vec3(0.3),
        vec3(0.3),
        vec3(0.05),
        vec3(8.0),
        vec3(0.2),
    )
        .prop_map(|((cam, lambda), case, dp, dw, mw, ptj, far, mp)| {
            let mut g_is = Pose::from_position_rotvec(mp, mw);
            // Pinhole targets ahead, panoramic ones near the horizon (the
            // trees'; the physical mirror sees up to 16.9° above it).
            let camera = match cam {
                0 => pinhole(lambda),
                _ => panoramic(lambda * 400.0, cam == 1),
            };
            let mut p = if cam == 0 {
                Vec3::new(0.1, -0.2, 5.0) + dp
            } else {
                Vec3::new(5.0, 0.2, -1.0) + dp * 4.0
            };
            match case {
                0 => p = far,
                1 => p.z = 1.0 + 1e-3 - 1e-12, // a point of the target at the 1 mm plane
                2 => g_is = Pose::identity(),
                3 => g_is.p = -Vec3::zeros(),
                4 => p.x = f64::NAN,
                5 => p.y = f64::INFINITY,
                6 => p.x = 1e308,
                _ => {}
            }
            let g_ij = Pose::from_position_rotvec(p, dw);
            let pts = [
                Vec3::new(0.0, 0.0, 1.0) + ptj,
                Vec3::new(0.9428, 0.0, -0.3333),
                Vec3::new(-0.4714, 0.8165, -0.3333) - ptj,
                Vec3::new(-0.4714, -0.8165, -0.3333),
            ];
            let (g_is, g_ij) = if case == 1 {
                // The target's first point at depth 1 mm − 1e-12 in the sensor frame.
                (
                    Pose::identity(),
                    Pose::translation(Vec3::new(0.0, 0.0, 1e-3 - 1e-12 - 1.0)),
                )
            } else {
                (g_is, g_ij)
            };
            Render {
                camera,
                g_is,
                g_ij,
                points: FeaturePoints::new(&pts).expect("4 points"),
            }
        })
}

fn pinhole(lambda: f64) -> Camera {
    Camera {
        model: CameraModel::Pinhole { lambda },
        mount: Pose::identity(),
        fov_half_angle: None,
        mirror: Mirror::Unbounded,
    }
}

/// The thesis' mirror (a = 0.0281, b = 0.0234), physical (3 cm rim) or unbounded.
fn panoramic(lambda: f64, physical: bool) -> Camera {
    Camera {
        model: CameraModel::Panoramic {
            lambda,
            a: 0.0281,
            b: 0.0234,
        },
        mount: Pose::identity(),
        fov_half_angle: None,
        mirror: if physical {
            Mirror::Physical { rim_radius: 0.03 }
        } else {
            Mirror::Unbounded
        },
    }
}

fn frame_bits(f: &Frame) -> Option<Vec<u64>> {
    match f {
        Frame::Image(img) => Some(img.as_slice().iter().map(|x| x.to_bits()).collect()),
        _ => None,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// Every lane's image values are the scalar `render_into` of
    /// `g_is⁻¹ g_ij` bit for bit; a lane the batch hands back (`None`) is
    /// one whose scalar frame is `Invalid` or holds a non-finite value.
    #[test]
    fn batch_render_equals_the_scalar_path_bit_for_bit(
        rs in proptest::collection::vec(render_case(), 1..14),
    ) {
        let mut batch = RenderBatch::<usize>::default();
        let mut got: Vec<Option<Option<Frame>>> = vec![None; rs.len()];
        let flush = |b: &mut RenderBatch<usize>, got: &mut Vec<Option<Option<Frame>>>| {
            b.flush(|t, uv| {
                got[t] = Some(uv.map(|uv| {
                    let mut f = Frame::Invalid;
                    set_image(&mut f, uv);
                    f
                }));
            })
        };
        for (i, r) in rs.iter().enumerate() {
            let lens = r.camera.lens();
            prop_assert!(renders_in_lanes(&lens, &r.points));
            if !batch.fits(&lens) {
                flush(&mut batch, &mut got);
            }
            prop_assert!(batch.push(i, &lens, &r.g_is, &r.g_ij, &r.points));
        }
        flush(&mut batch, &mut got);
        for (i, r) in rs.iter().enumerate() {
            let mut want = Frame::Invalid;
            render_into(&r.camera, &r.g_is.inv_compose(&r.g_ij), &r.points, &mut want);
            match got[i].expect("every pushed render is handed back once") {
                Some(have) => prop_assert_eq!(frame_bits(&have), frame_bits(&want), "render {}: {:?}", i, r),
                None => prop_assert!(
                    match &want {
                        Frame::Image(img) => img.as_slice().iter().any(|x| !x.is_finite()),
                        _ => true,
                    },
                    "render {} handed back, but the scalar path images it finitely: {:?}", i, r
                ),
            }
        }
    }
}

/// The render cases reach both sides: imaged in lanes, and handed back.
#[test]
fn the_render_cases_reach_both_paths() {
    use proptest::strategy::ValueTree;
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let (mut imaged, mut invalid) = ([0; 2], [0; 2]);
    for _ in 0..600 {
        let r = render_case().new_tree(&mut runner).expect("case").current();
        let mut f = Frame::Invalid;
        render_into(&r.camera, &r.g_is.inv_compose(&r.g_ij), &r.points, &mut f);
        let pan = matches!(r.camera.model, CameraModel::Panoramic { .. });
        match f {
            Frame::Image(_) => imaged[pan as usize] += 1,
            _ => invalid[pan as usize] += 1,
        }
    }
    assert!(
        imaged.iter().all(|&n| n > 60) && invalid.iter().all(|&n| n > 20),
        "imaged (pinhole, panoramic) {imaged:?}, invalid {invalid:?}"
    );
}

/// One pose-law controller: its sensor `g_is`, planar flag, feed-forward,
/// `V_d`, gains and per edge the bias, estimate and image.
#[derive(Debug, Clone)]
struct LawBody {
    sensor: Pose,
    planar: bool,
    feedforward: bool,
    v_d: Vec6,
    gains: Gains,
    edges: Vec<(Vec3, Pose, Option<[f64; 8]>)>,
}

fn law_body() -> impl Strategy<Value = LawBody> {
    let edge = (
        0u8..10,
        vec3(1.0),
        pose(),
        proptest::array::uniform8(-2.0f64..2.0),
    )
        .prop_map(|(case, d, est, img)| {
            let mut img = Some(img);
            let mut d = d;
            match case {
                0 => img = None, // an Invalid frame: coasting, `e_e = 0`
                1 => img.as_mut().expect("image")[3] = f64::NAN,
                2 => d = -Vec3::zeros(),
                3 => d.y = f64::INFINITY,
                _ => {}
            }
            (d, est, img)
        });
    (
        pose(),
        proptest::bool::ANY,
        proptest::bool::ANY,
        twist(),
        (0.0f64..5.0, 0.0f64..5.0),
        proptest::collection::vec(edge, 1..6),
    )
        .prop_map(
            |(sensor, planar, feedforward, v_d, (k_c, k_e), edges)| LawBody {
                sensor,
                planar,
                feedforward,
                v_d,
                gains: Gains { k_c, k_e },
                edges,
            },
        )
}

fn law_controller(b: &LawBody) -> (Controller, Vec<Frame>) {
    let points = FeaturePoints::new(&[
        Vec3::new(0.1, 0.1, 0.0),
        Vec3::new(-0.1, 0.1, 0.0),
        Vec3::new(-0.1, -0.1, 0.0),
        Vec3::new(0.1, -0.1, 0.0),
    ])
    .expect("4 points");
    let edges = b
        .edges
        .iter()
        .enumerate()
        .map(|(j, (d, _, _))| ObserverEdge::new(j, *d, points))
        .collect();
    let law = LawKind::Pose {
        v_d: b.v_d,
        feedforward: b.feedforward,
    };
    let c = Controller::new(
        Role::Follower {
            law,
            gains: b.gains,
        },
        CameraModel::Pinhole { lambda: 1.0 },
        b.sensor,
        b.planar,
        edges,
        b.edges.iter().map(|e| e.1).collect(),
    );
    let frames = b
        .edges
        .iter()
        .map(|e| match e.2 {
            Some(v) => Frame::Image(Image::from_slice(&v).expect("8 values")),
            None => Frame::Invalid,
        })
        .collect();
    (c, frames)
}

fn vec6_bits(v: &Vec6) -> [u64; 6] {
    std::array::from_fn(|i| {
        if v[i].is_nan() {
            f64::NAN.to_bits()
        } else {
            v[i].to_bits()
        }
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// The pose law in lanes (`ReconLawBatch::push_law`: each edge brings
    /// its `e_e`; groups spanning controllers,
    /// `Controller::begin_pose_law` / `set_pose_law_edge`) against the
    /// scalar `Controller::update`: the command, the observer velocity and
    /// every edge's `e_e`, `e_c`, `u`, bit for bit (NaNs as one class),
    /// with non-finite estimates, images and biases, planar and
    /// feed-forward bodies.
    #[test]
    fn batch_pose_law_equals_the_scalar_update_bit_for_bit(
        bodies in proptest::collection::vec(law_body(), 1..6),
    ) {
        let t = 0.25;
        let mut scalar = Vec::new();
        let mut lanes = Vec::new();
        for b in &bodies {
            let (mut c, frames) = law_controller(b);
            let mut d = c.clone();
            c.update(t, &frames);
            scalar.push(c);
            // The batch path: images reconstructed outside, then the law.
            for (x, f) in frames.iter().enumerate() {
                if let Frame::Image(img) = f {
                    let e_e = reconstruct(d.camera_model(), &d.estimates()[x], &d.edges()[x].points, img);
                    d.set_image_reconstruction(x, e_e);
                }
            }
            prop_assert!(d.pose_law_gains().is_some());
            d.begin_pose_law(&frames);
            lanes.push(d);
        }
        let mut batch = ReconLawBatch::<(usize, usize)>::default();
        for n in 0..lanes.len() {
            for x in 0..lanes[n].edges().len() {
                if batch.is_full() {
                    batch.flush(|(n, x), _, r| lanes[n].set_pose_law_edge(x, r));
                }
                let c = &lanes[n];
                let gains = *c.pose_law_gains().expect("pose law");
                prop_assert!(batch.push_law((n, x), c.pose_law_inputs(x), &gains));
            }
        }
        batch.flush(|(n, x), _, r| lanes[n].set_pose_law_edge(x, r));
        for (n, (s, l)) in scalar.iter().zip(&lanes).enumerate() {
            prop_assert_eq!(vec6_bits(&s.command()), vec6_bits(&l.command()), "command {}", n);
            prop_assert_eq!(vec6_bits(&s.observer_velocity()), vec6_bits(&l.observer_velocity()));
            for (a, b) in s.signals().iter().zip(l.signals()) {
                prop_assert_eq!(vec6_bits(&a.e_e), vec6_bits(&b.e_e));
                prop_assert_eq!(vec6_bits(&a.e_c), vec6_bits(&b.e_c), "e_c of body {}", n);
                prop_assert_eq!(vec6_bits(&a.u), vec6_bits(&b.u), "u of body {}", n);
                prop_assert_eq!(a.measured, b.measured);
            }
        }
    }
}

/// One pose-law controller whose images are reconstructed in the law's
/// lane groups (`ReconLawBatch`): its camera (its first edge's), sensor,
/// planar flag, feed-forward, `V_d`, gains and per edge the bias, the
/// reconstruction case of `edge()` (estimate, points, image) and whether
/// its frame is `Invalid`.
#[derive(Debug, Clone)]
struct FusedBody {
    sensor: Pose,
    planar: bool,
    feedforward: bool,
    v_d: Vec6,
    gains: Gains,
    edges: Vec<(Vec3, Edge, bool)>,
}

fn fused_body() -> impl Strategy<Value = FusedBody> {
    let edge = (0u8..8, vec3(1.0), edge()).prop_map(|(case, d, e)| {
        let mut d = d;
        match case {
            0 => return (d, e, true), // an Invalid frame: coasting, `e_e = 0`
            1 => d.y = f64::INFINITY,
            2 => d = -Vec3::zeros(),
            _ => {}
        }
        (d, e, false)
    });
    (
        pose(),
        proptest::bool::ANY,
        proptest::bool::ANY,
        twist(),
        (0.0f64..5.0, 0.0f64..5.0),
        proptest::collection::vec(edge, 1..6),
    )
        .prop_map(
            |(sensor, planar, feedforward, v_d, (k_c, k_e), edges)| FusedBody {
                sensor,
                planar,
                feedforward,
                v_d,
                gains: Gains { k_c, k_e },
                edges,
            },
        )
}

fn fused_controller(b: &FusedBody) -> (Controller, Vec<Frame>) {
    let edges = b
        .edges
        .iter()
        .enumerate()
        .map(|(j, (d, e, _))| ObserverEdge::new(j, *d, e.points))
        .collect();
    let law = LawKind::Pose {
        v_d: b.v_d,
        feedforward: b.feedforward,
    };
    let c = Controller::new(
        Role::Follower {
            law,
            gains: b.gains,
        },
        // The first edge's camera: the others' images, of the other kind
        // half the time, reconstruct with it (mostly off the common path).
        b.edges[0].1.model,
        b.sensor,
        b.planar,
        edges,
        b.edges.iter().map(|e| e.1.estimate).collect(),
    );
    let frames = b
        .edges
        .iter()
        .map(|(_, e, invalid)| {
            if *invalid {
                Frame::Invalid
            } else {
                Frame::Image(e.image)
            }
        })
        .collect();
    (c, frames)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// The reconstruction and the pose law fused in one lane group
    /// (`ReconLawBatch`, as `visync run` drives it: groups spanning
    /// controllers of either camera, `Invalid` frames pushed with their
    /// `e_e`, a camera change flushing a partial group) against the scalar
    /// `Controller::update`: the command, the observer velocity and every
    /// edge's `e_e`, `measured`, `e_c`, `u`, bit for bit (NaNs as one class).
    #[test]
    fn batch_reconstruction_and_pose_law_equal_the_scalar_update_bit_for_bit(
        bodies in proptest::collection::vec(fused_body(), 1..7),
    ) {
        let t = 0.25;
        let mut scalar = Vec::new();
        let mut lanes = Vec::new();
        let mut frames = Vec::new();
        for b in &bodies {
            let (mut c, fr) = fused_controller(b);
            let mut d = c.clone();
            c.update(t, &fr);
            scalar.push(c);
            prop_assert!(d.pose_law_gains().is_some());
            d.begin_pose_law(&fr);
            lanes.push(d);
            frames.push(fr);
        }
        let mut batch = ReconLawBatch::<(usize, usize)>::default();

        let set = |c: &mut Controller, x: usize, e_e: Option<Option<&Vec6>>, r: &_| {
            if let Some(e_e) = e_e {
                c.set_image_reconstruction(x, e_e.copied());
            }
            c.set_pose_law_edge(x, r);
        };
        for n in 0..lanes.len() {
            let gains = *lanes[n].pose_law_gains().expect("pose law");
            for (x, f) in frames[n].iter().enumerate() {
                if batch.is_full() {
                    batch.flush(|(n, x), e_e, r| set(&mut lanes[n], x, e_e, r));
                }
                let c = &lanes[n];
                let (sensor, est, d, e_e) = c.pose_law_inputs(x);
                match f {
                    Frame::Image(img) => {
                        prop_assert!(Batch::<()>::takes(&c.edges()[x].points, img));
                        if !batch.fits(c.camera_model()) {
                            batch.flush(|(n, x), e_e, r| set(&mut lanes[n], x, e_e, r));
                        }
                        let c = &lanes[n];
                        let (sensor, est, d, _) = c.pose_law_inputs(x);
                        let (model, points) = (c.camera_model(), &c.edges()[x].points);
                        prop_assert!(batch.push_image((n, x), model, (sensor, est, d), points, img, &gains));

                    }
                    _ => prop_assert!(batch.push_law((n, x), (sensor, est, d, e_e), &gains)),
                }
            }
        }
        batch.flush(|(n, x), e_e, r| set(&mut lanes[n], x, e_e, r));
        for (n, (s, l)) in scalar.iter().zip(&lanes).enumerate() {
            prop_assert_eq!(vec6_bits(&s.command()), vec6_bits(&l.command()), "command {}", n);
            prop_assert_eq!(vec6_bits(&s.observer_velocity()), vec6_bits(&l.observer_velocity()));
            for (a, b) in s.signals().iter().zip(l.signals()) {
                prop_assert_eq!(vec6_bits(&a.e_e), vec6_bits(&b.e_e), "e_e of body {}", n);
                prop_assert_eq!(a.measured, b.measured, "measured of body {}", n);
                prop_assert_eq!(vec6_bits(&a.e_c), vec6_bits(&b.e_c), "e_c of body {}", n);
                prop_assert_eq!(vec6_bits(&a.u), vec6_bits(&b.u), "u of body {}", n);
            }
        }
    }
}

/// The fused cases reach every path of `ReconLawBatch`: image lanes on the
/// common path, image lanes reconstructed by the scalar fallback (measured
/// or not), lanes pushed with their `e_e`.
#[test]
fn the_fused_cases_reach_every_path() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    let strategy = fused_body();
    let (mut common, mut unmeasured, mut invalid) = (0, 0, 0);
    for _ in 0..300 {
        let b = strategy.new_tree(&mut runner).expect("a case").current();
        let model = b.edges[0].1.model;
        for (_, e, inv) in &b.edges {
            if *inv {
                invalid += 1;
            } else if reconstruct(&model, &e.estimate, &e.points, &e.image).is_some() {
                common += 1;
            } else {
                unmeasured += 1;
            }
        }
    }
    assert!(
        common > 200 && unmeasured > 50 && invalid > 50,
        "measured {common}, unmeasured {unmeasured}, invalid {invalid}"
    );
}

/// One pose-law controller rendered, reconstructed and updated in lanes
/// (`RenderLawBatch`): its camera and sensor (its first render's), planar
/// flag, feed-forward, `V_d`, gains and per edge the bias, the render
/// (`g_ij`, points), the target's pose `g_wj = g_wi g_ij` and the estimate
/// (near `g_is⁻¹ g_ij`, or anywhere); the body's pose `g_wi`.
#[derive(Debug, Clone)]
struct RenderedBody {
    camera: Camera,
    sensor: Pose,
    g_wi: Pose,
    planar: bool,
    feedforward: bool,
    v_d: Vec6,
    gains: Gains,
    edges: Vec<(Vec3, Render, Pose, Pose)>,
}

impl RenderedBody {
    /// Edge `x`'s `g_ij = g_wi⁻¹ g_wj`, as the simulator computes it.
    fn g_ij(&self, x: usize) -> Pose {
        self.g_wi.inv_compose(&self.edges[x].3)
    }
}

fn rendered_body() -> impl Strategy<Value = RenderedBody> {
    (0u8..3).prop_flat_map(|cam| {
        let edge = (0u8..8, vec3(1.0), render_case_of(cam), vec3(0.05), pose()).prop_map(
            |(case, d, r, ew, wild)| {
                let mut d = d;
                let g_sj = r.g_is.inv_compose(&r.g_ij);
                let near = Pose::from_position_rotvec(ew, ew * 0.5);
                let mut est = g_sj.compose(&near);
                match case {
                    0 | 3 => est = wild, // anywhere: often not measured
                    1 => d.y = f64::INFINITY,
                    2 => d = -Vec3::zeros(),
                    _ => {}
                }
                (d, r, est)
            },
        );
        (
            pose(),
            proptest::bool::ANY,
            proptest::bool::ANY,
            twist(),
            (0.0f64..5.0, 0.0f64..5.0),
            proptest::collection::vec(edge, 1..6),
        )
            .prop_map(
                |(g_wi, planar, feedforward, v_d, (k_c, k_e), edges)| RenderedBody {
                    camera: edges[0].1.camera,
                    sensor: edges[0].1.g_is,
                    g_wi,
                    edges: edges
                        .into_iter()
                        .enumerate()
                        .map(|(x, (d, r, est))| {
                            // Every other body's first target turned as it
                            // is: `R_ij` within rounding of `I`, its `cos θ`
                            // clamped at 1.
                            let g_ij = if x == 0 && v_d[0] > 0.0 {
                                Pose::translation(r.g_ij.p)
                            } else {
                                r.g_ij
                            };
                            (d, r, est, g_wi.compose(&g_ij))
                        })
                        .collect(),
                    planar,
                    feedforward,
                    v_d,
                    gains: Gains { k_c, k_e },
                },
            )
    })
}

/// The body's controller and its frames as `capture_points_into` writes
/// them (`noise`: each image value `v` at index `c` made `v + 1e-3 (c + 1)`).
fn rendered_controller(b: &RenderedBody, noise: bool) -> (Controller, Vec<Frame>) {
    let edges = b
        .edges
        .iter()
        .enumerate()
        .map(|(j, (d, r, _, _))| ObserverEdge::new(j, *d, r.points))
        .collect();
    let law = LawKind::Pose {
        v_d: b.v_d,
        feedforward: b.feedforward,
    };
    let c = Controller::new(
        Role::Follower {
            law,
            gains: b.gains,
        },
        b.camera.model,
        b.sensor,
        b.planar,
        edges,
        b.edges.iter().map(|e| e.2).collect(),
    );
    let frames = b
        .edges
        .iter()
        .enumerate()
        .map(|(x, (_, r, _, _))| {
            let mut f = Frame::Invalid;
            render_into(
                &b.camera,
                &b.sensor.inv_compose(&b.g_ij(x)),
                &r.points,
                &mut f,
            );
            if let (Frame::Image(img), true) = (&f, noise) {
                f = Frame::Image(noisy(img.as_slice()));
            }
            f
        })
        .collect();
    (c, frames)
}

/// [`rendered_controller`]'s pixel noise.
fn noisy(values: &[f64]) -> Image {
    let v: Vec<f64> = values
        .iter()
        .enumerate()
        .map(|(c, v)| v + 1e-3 * (c + 1) as f64)
        .collect();
    Image::from_slice(&v).expect("8 values")
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// The render, the reconstruction and the pose law in one lane group
    /// (`RenderLawBatch`, as `visync run` drives a block's controllers
    /// whose every edge renders in lanes: groups spanning controllers, a
    /// camera change flushing a partial group, lanes off the render's
    /// common path captured by the scalar path, with and without pixel
    /// noise) against the scalar capture and `Controller::update`: the
    /// command, the observer velocity and every edge's `e_e`, `measured`,
    /// `e_c`, `u`, bit for bit (NaNs as one class).
    #[test]
    fn batch_render_reconstruction_and_pose_law_equal_the_scalar_update_bit_for_bit(
        bodies in proptest::collection::vec(rendered_body(), 1..7),
        noise in proptest::bool::ANY,
    ) {
        let t = 0.25;
        let mut scalar = Vec::new();
        let mut lanes = Vec::new();
        for b in &bodies {
            let (mut c, fr) = rendered_controller(b, noise);
            // The last step's signals, which every edge's must replace.
            for x in 0..fr.len() {
                c.set_image_reconstruction(x, Some(Vec6::repeat(0.5 + x as f64)));
            }
            let mut d = c.clone();
            c.update(t, &fr);
            scalar.push(c);
            prop_assert!(d.pose_law_gains().is_some());
            d.begin_pose_law_rendered();
            lanes.push(d);
        }
        let mut batch = RenderLawBatch::<(usize, usize)>::default();
        // Each edge's true error, `‖e_c‖² + ‖e_e‖²` and whether its
        // estimate is finite.
        type Out = Vec<Vec<Option<(EdgeErrorTerms, f64, bool)>>>;
        let mut errors: Out = bodies.iter().map(|b| vec![None; b.edges.len()]).collect();
        let flush = |batch: &mut RenderLawBatch<(usize, usize)>,
                     lanes: &mut Vec<Controller>,
                     errors: &mut Out| {
            batch.render(noise, |(n, x), uv| {
                let b = &bodies[n];
                match uv {
                    Some(uv) => Some(noisy(uv)),
                    None => {
                        let r = &b.edges[x].1;
                        let mut f = Frame::Invalid;
                        render_into(&b.camera, &b.sensor.inv_compose(&b.g_ij(x)), &r.points, &mut f);
                        match f {
                            Frame::Image(img) if noise => Some(noisy(img.as_slice())),
                            Frame::Image(img) => Some(img),
                            _ => None,
                        }
                    }
                }
            });
            batch.flush(|(n, x), e_e, r, error, x2, finite| {
                errors[n][x] = Some((*error, x2, finite));
                let c = &mut lanes[n];
                if let Some(e_e) = e_e {
                    c.set_image_reconstruction(x, e_e.copied());
                }
                c.set_pose_law_edge(x, r);
            });
        };
        for (n, b) in bodies.iter().enumerate() {
            let lens = b.camera.lens();
            let gains = *lanes[n].pose_law_gains().expect("pose law");
            for (x, (_, r, _, _)) in b.edges.iter().enumerate() {
                prop_assert!(renders_in_lanes(&lens, &r.points));
                if !batch.fits(&lens) {
                    flush(&mut batch, &mut lanes, &mut errors);
                }
                let c = &lanes[n];
                let (sensor, est, d, _) = c.pose_law_inputs(x);
                let poses = (&b.g_wi, &b.edges[x].3);
                let pushed = batch.push((n, x), &lens, poses, (sensor, est, d), &r.points, &gains);
                prop_assert!(pushed);
            }
        }
        flush(&mut batch, &mut lanes, &mut errors);
        let nan = |x: f64| if x.is_nan() { f64::NAN.to_bits() } else { x.to_bits() };
        let error_bits = |e: &EdgeErrorTerms| [e.sin, e.cos, e.position, e.distance].map(nan);
        for (n, b) in bodies.iter().enumerate() {
            for (x, (d, _, _, _)) in b.edges.iter().enumerate() {
                let want = EdgeErrorTerms::of_relative(&b.g_ij(x), d);
                let (have, x2, finite) = errors[n][x].expect("every edge's error is handed back once");
                // The health test's `Pose::is_finite` of the estimate.
                let est = &lanes[n].estimates()[x];
                prop_assert_eq!(finite, est.is_finite(), "estimate {} of body {}: {:?}", x, n, est);
                prop_assert_eq!(error_bits(&have), error_bits(&want), "error of edge {} of body {}", x, n);
                // `EdgeTerm::of` of the signals the edge left, bit for bit
                // (what the step's terms pass then skips), and of the
                // scalar update's (NaNs as one class).
                let (l, s) = (&lanes[n].signals()[x], &scalar[n].signals()[x]);
                prop_assert_eq!(x2.to_bits(), EdgeTerm::of(l).x2.to_bits(), "x2 of edge {} of body {}", x, n);
                prop_assert_eq!(nan(x2), nan(EdgeTerm::of(s).x2), "x2 of edge {} of body {}", x, n);
            }
        }
        for (n, (s, l)) in scalar.iter().zip(&lanes).enumerate() {
            prop_assert_eq!(vec6_bits(&s.command()), vec6_bits(&l.command()), "command {}", n);
            prop_assert_eq!(vec6_bits(&s.observer_velocity()), vec6_bits(&l.observer_velocity()));
            for (a, b) in s.signals().iter().zip(l.signals()) {
                prop_assert_eq!(vec6_bits(&a.e_e), vec6_bits(&b.e_e), "e_e of body {}", n);
                prop_assert_eq!(a.measured, b.measured, "measured of body {}", n);
                prop_assert_eq!(a.fit_fallback, b.fit_fallback, "fit_fallback of body {}", n);
                prop_assert_eq!(vec6_bits(&a.e_c), vec6_bits(&b.e_c), "e_c of body {}", n);
                prop_assert_eq!(vec6_bits(&a.u), vec6_bits(&b.u), "u of body {}", n);
            }
        }
    }
}

/// The rendered cases reach every path of `RenderLawBatch`: edges
/// rendered in lanes and measured, rendered but not measured, and handed
/// back to the scalar capture (invalid; the images the fallback hands
/// back are written into their lanes as the noisy ones are).
#[test]
fn the_rendered_cases_reach_every_path() {
    use proptest::strategy::ValueTree;
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let (mut measured, mut unmeasured, mut invalid) = (0, 0, 0);
    for _ in 0..300 {
        let tree = rendered_body().new_tree(&mut runner);
        let b = tree.expect("a case").current();
        let (_, frames) = rendered_controller(&b, false);
        for (f, (_, r, est, _)) in frames.iter().zip(&b.edges) {
            match f {
                Frame::Image(img) => match reconstruct(&b.camera.model, est, &r.points, img) {
                    Some(_) => measured += 1,
                    None => unmeasured += 1,
                },
                _ => invalid += 1,
            }
        }
    }
    assert!(
        measured > 200 && unmeasured > 40 && invalid > 50,
        "measured {measured}, unmeasured {unmeasured}, invalid {invalid}"
    );
}
