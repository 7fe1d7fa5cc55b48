//! The four-edge batch reconstruction (`visync_core::lanes`) against the
//! scalar `reconstruct` it must equal bit for bit on every lane
//! (design.md §5: agents and FMUs step one body at a time through the
//! scalar path, `visync run` through the batch).

use proptest::prelude::*;
use visync_core::camera::CameraModel;
use visync_core::features::{FeaturePoints, Image};
use visync_core::lanes::Batch;
use visync_core::reconstruction::{predict, reconstruct};
use visync_core::se3::{Pose, Vec3, Vec6};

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
