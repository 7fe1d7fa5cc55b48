//! The hand-written kernels of the hot path against the library code they
//! replace: the same operations in the same order, so the same bits
//! (design.md §5: every front's digest stays the same).

use visync_core::reconstruction::cholesky_solve6;
use visync_core::se3::Vec6;

/// nalgebra's `cholesky().solve()` on the same lower triangle, the
/// reference the hand-written factorisation must equal bit for bit.
fn nalgebra_solve(m: &[[f64; 6]; 6], b: &[f64; 6]) -> Option<[f64; 6]> {
    let mut a = nalgebra::Matrix6::<f64>::zeros();
    for r in 0..6 {
        for c in 0..=r {
            a[(r, c)] = m[r][c];
        }
    }
    let x = a.cholesky()?.solve(&Vec6::from(*b));
    Some(x.into())
}

fn bits(x: Option<[f64; 6]>) -> Option<[u64; 6]> {
    x.map(|v| v.map(f64::to_bits))
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(400))]
    /// SPD matrices `AᵀA + δI` (the normal equations' shape, including
    /// near-singular ones), and arbitrary symmetric ones (failed
    /// pivots, signed zeros): the same `Some`/`None` and the same bits.
    #[test]
    fn cholesky_solve6_is_nalgebras_bit_for_bit(
        a in proptest::collection::vec(-3.0f64..3.0, 48),
        b in proptest::array::uniform6(-10.0f64..10.0),
        delta in proptest::prop_oneof![proptest::strategy::Just(0.0), 0.0f64..1e-3],
        raw in proptest::bool::ANY,
        zero in 0usize..36,
    ) {
        let mut m = [[0.0f64; 6]; 6];
        for r in 0..6 {
            for c in 0..=r {
                m[r][c] = if raw {
                    a[(r * 6 + c) % 48]
                } else {
                    (0..8).map(|k| a[k * 6 + r] * a[k * 6 + c]).sum::<f64>()
                        + if r == c { delta } else { 0.0 }
                };
            }
        }
        // A zero entry (an unobservable direction, a ±0 product).
        m[zero / 6][(zero % 6).min(zero / 6)] = if raw { -0.0 } else { m[zero / 6][(zero % 6).min(zero / 6)] };
        proptest::prop_assert_eq!(bits(cholesky_solve6(m, b)), bits(nalgebra_solve(&m, &b)));
    }
}

/// A signal component: ordinary, huge (a squared norm overflows), tiny,
/// signed zero, or not finite.
fn component() -> impl proptest::strategy::Strategy<Value = f64> {
    proptest::prop_oneof![
        -10.0f64..10.0,
        proptest::strategy::Just(1e200),
        proptest::strategy::Just(-1e-310),
        proptest::strategy::Just(-0.0),
        proptest::strategy::Just(f64::NAN),
        proptest::strategy::Just(f64::NEG_INFINITY),
    ]
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(400))]
    /// Telemetry format 9 sends `‖e_e‖²`, `‖e_c‖²` and finiteness flags in
    /// place of the signals: the coordinator's summary term and recorded
    /// norms from them are `visync run`'s from the vectors, bit for bit, and
    /// the flags say what `visync run`'s divergence report checks.
    #[test]
    fn edge_telemetry_folds_as_the_signals_it_came_from(
        e_e in proptest::array::uniform6(component()),
        e_c in proptest::array::uniform6(component()),
        u in proptest::array::uniform6(component()),
        measured in proptest::bool::ANY,
        fit_fallback in proptest::bool::ANY,
    ) {
        use visync_core::aggregate::EdgeTelemetry;
        use visync_core::law::EdgeSignals;
        use visync_core::metrics::EdgeTerm;
        use visync_core::sim::EdgeQuantities;
        let s = EdgeSignals {
            e_e: Vec6::from(e_e),
            e_c: Vec6::from(e_c),
            u: Vec6::from(u),
            measured,
            fit_fallback,
        };
        let est = visync_core::se3::Pose::identity();
        let t = EdgeTelemetry::new(3, &est, &s);
        let (a, b) = (t.term(), EdgeTerm::of(&s));
        proptest::prop_assert_eq!(a.x2.to_bits(), b.x2.to_bits());
        proptest::prop_assert_eq!((a.measured, a.fit_fallback), (b.measured, b.fit_fallback));
        let (ee, ec) = t.norms();
        proptest::prop_assert_eq!(ee.to_bits(), s.e_e.norm().to_bits());
        proptest::prop_assert_eq!(ec.to_bits(), s.e_c.norm().to_bits());
        let q = EdgeQuantities::of(3, &s, &est);
        proptest::prop_assert_eq!(
            (t.e_e_finite, t.e_c_finite, t.u_finite),
            (q.e_e_finite, q.e_c_finite, q.u_finite)
        );
    }
}
