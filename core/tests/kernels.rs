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
