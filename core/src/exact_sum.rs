//! The exactly rounded sum of non-negative terms: how every front adds
//! the edges' terms of ‖x(k)‖² (design.md §6, the metrics).
//!
//! An exact sum is the same in any order and any grouping, so each thread
//! of a step sums the terms of the edges it stepped, and the step merges
//! the threads' sums (design.md §5, "Threads"). A sum defined by
//! an order (the model's edge order, as until session 20) left a serial
//! pass over every edge's term at the end of each step: a read of the
//! lines the other threads had just written, in an order unrelated to the
//! slots (≈ 3% of a step split over two distant cores, BENCHMARKS.md).
//! The agents' aggregator adds the same terms as they arrive and gets the
//! same bits.
//!
//! The sum is held as a fixed-point integer in units of 2⁻¹⁰⁷⁴, the
//! smallest subnormal, in which every finite `f64` is an integer: 32-bit
//! digits, each in a `u64` whose upper half takes the carries. A term is
//! three additions with no carry chain; the digits carry once every
//! [`CARRY_EVERY`] terms and when the sum is rounded (a small
//! superaccumulator in the sense of R. M. Neal, "Fast exact summation
//! using small and large superaccumulators", 2015).

/// Digits of 32 bits: a finite term is below 2⁹⁷¹·2⁵³ = 2²⁰⁹⁸·2⁻¹⁰⁷⁴ and
/// sits in digits 0..=65 (its lowest is digit ≤ 63). A carry out of the
/// top digit is 2²¹¹² units, 2¹⁰³⁸: the rounded sum is +∞ by then.
const DIGITS: usize = 66;
const DIGIT_MASK: u64 = (1 << 32) - 1;
/// Terms between carries: each adds less than 2³² to a digit, which then
/// stays below 2⁶⁴ (the invariant: a digit ≤ (adds + 1)(2³² − 1)).
const CARRY_EVERY: u32 = 1 << 31;

/// Σ xᵢ over terms xᵢ ≥ 0, rounded once (to nearest, ties to even) by
/// [`ExactSum::sum`]. A NaN term makes the sum NaN, a +∞ term +∞, as in
/// any order of `+`; so does a negative one (NaN), which no sum of
/// squares has. On cache lines of its own: each thread of a step writes
/// one, and the calling thread reads its header and the digits in use
/// only (`used`: the terms of a network at one step sit in a few).
#[derive(Clone, Copy, Debug)]
#[repr(align(128))]
pub struct ExactSum {
    /// Terms (and merges) since the digits last carried.
    adds: u32,
    /// Bit i set: digits i, i + 1 and i + 2 may be non-zero (a term's;
    /// the digits no bit covers are 0). One `or` a term.
    used: u64,
    nan: bool,
    inf: bool,
    digits: [u64; DIGITS],
}

impl ExactSum {
    pub const ZERO: ExactSum = ExactSum {
        adds: 0,
        used: 0,
        nan: false,
        inf: false,
        digits: [0; DIGITS],
    };

    /// Add the term `x` (≥ 0) exactly.
    #[inline(always)]
    pub fn add(&mut self, x: f64) {
        let b = x.to_bits();
        // The biased exponent, the sign bit above it: 0 for 0 and the
        // subnormals, ≥ 0x7ff for NaN, ∞ and any negative number.
        let e = (b >> 52) as u32;
        if e.wrapping_sub(1) >= 0x7fe {
            self.add_unusual(x);
            return;
        }
        self.add_digits(b & ((1 << 52) - 1) | 1 << 52, e - 1);
    }

    /// `m · 2^p` in units of 2⁻¹⁰⁷⁴ (`m < 2⁵³`, `p ≤ 2045`: digit ≤ 63).
    #[inline(always)]
    fn add_digits(&mut self, m: u64, p: u32) {
        let v = u128::from(m) << (p % 32);
        let i = (p / 32) as usize & 63;
        self.digits[i] += v as u64 & DIGIT_MASK;
        self.digits[i + 1] += (v >> 32) as u64 & DIGIT_MASK;
        self.digits[i + 2] += (v >> 64) as u64;
        self.used |= 1 << i;
        self.counted();
    }

    /// Zero (nothing to add: a step's zero terms leave its digits
    /// alone), a subnormal, NaN, +∞ or a negative term.
    #[cold]
    fn add_unusual(&mut self, x: f64) {
        if x == f64::INFINITY {
            self.inf = true;
        } else if x > 0.0 {
            // Subnormal: m = its fraction, p = 0.
            self.add_digits(x.to_bits(), 0);
        } else if x != 0.0 {
            // NaN or negative (±0 adds nothing).
            self.nan = true;
        }
    }

    /// Add every term of `o` (the sum of both, exactly).
    pub fn merge(&mut self, mut o: ExactSum) {
        self.add_sum(&mut o);
    }

    /// Add every term of `self` to `total` and leave `self` empty (a
    /// thread's sum of a step, into the step's), touching the digits in
    /// use only.
    pub fn drain_into(&mut self, total: &mut ExactSum) {
        total.add_sum(self);
        for d in digits_of(self.used) {
            self.digits[d] = 0;
        }
        (self.adds, self.used) = (0, 0);
        (self.nan, self.inf) = (false, false);
    }

    /// `self += o`, exactly (`o` keeps its value; it may carry first).
    fn add_sum(&mut self, o: &mut ExactSum) {
        if u64::from(self.adds) + u64::from(o.adds) + 1 >= u64::from(CARRY_EVERY) {
            self.carry();
            o.carry();
        }
        for d in digits_of(o.used) {
            self.digits[d] += o.digits[d];
        }
        self.used |= o.used;
        // Both digits ≤ (a + 1)(2³² − 1): their sum ≤ (a + o.a + 2)(…).
        self.adds += o.adds + 1;
        self.nan |= o.nan;
        self.inf |= o.inf;
    }

    /// One more addition to the digits; carries before the bound.
    #[inline(always)]
    fn counted(&mut self) {
        self.adds += 1;
        if self.adds >= CARRY_EVERY {
            self.carry();
        }
    }

    /// Every digit below 2³² again (the same value).
    fn carry(&mut self) {
        let (mut c, mut used) = (0, 0);
        // Past the last digit in use: the highest bit i is 63 − lz, and
        // its term's top digit i + 2.
        let top = 66 - self.used.leading_zeros() as usize;
        let mut d = self.used.trailing_zeros() as usize;
        while d < DIGITS && (d < top || c != 0) {
            let t = self.digits[d] + c;
            self.digits[d] = t & DIGIT_MASK;
            c = t >> 32;
            used |= u64::from(self.digits[d] != 0) << d.min(63);
            d += 1;
        }
        self.used = used;
        // A carry out of the top digit is 2²¹¹² units (2¹⁰³⁸): +∞.
        self.inf |= c != 0;
        self.adds = 0;
    }

    /// The sum, rounded to nearest (ties to even): the `f64` nearest to
    /// the exact sum of the terms, +∞ past the largest, +0 for none.
    pub fn sum(&self) -> f64 {
        if self.nan {
            return f64::NAN;
        }
        let mut n = *self;
        n.carry();
        if n.inf {
            return f64::INFINITY;
        }
        let Some(t) = n.digits.iter().rposition(|&d| d != 0) else {
            return 0.0;
        };
        // The top four digits as one window w: the sum N = w·2^base + r,
        // r < 2^base (digits below the window; none when t < 3, where
        // the window is padded with zeros and base < 0).
        let digit = |j: usize| t.checked_sub(j).map_or(0, |k| n.digits[k]);
        let w = (0..4).fold(0u128, |w, j| w << 32 | u128::from(digit(j)));
        let base = 32 * t as i64 - 96;
        let rest = t >= 4 && n.digits[..t - 3].iter().any(|&d| d != 0);
        let top = 128 - i64::from(w.leading_zeros());
        if base + top <= 53 {
            // Below 2⁵³ units: exact, as its own bit pattern (subnormal
            // below 2⁵², exponent field 1 up to 2⁵³).
            return f64::from_bits((w >> -base) as u64);
        }
        // 53 bits of mantissa from window bit `sw` up; the round bit and
        // the sticky rest below it (sw ≥ 43: the top digit's bit is ≥ 96).
        let sw = top - 53;
        let mut m = (w >> sw) as u64;
        let round = (w >> (sw - 1)) & 1 == 1;
        let sticky = rest || w & ((1u128 << (sw - 1)) - 1) != 0;
        if round && (sticky || m & 1 == 1) {
            m += 1;
        }
        // N ≈ m·2^s with m in [2⁵², 2⁵³]: the exponent field is s + 1, and
        // m's own 2⁵² adds that 1 (a carry to 2⁵³ adds one more).
        let s = (base + sw) as u64;
        let bits = (s << 52) + m;
        if bits >= f64::INFINITY.to_bits() {
            f64::INFINITY
        } else {
            f64::from_bits(bits)
        }
    }
}

/// The digits that `used` covers (bit i: i, i + 1, i + 2), lowest first.
fn digits_of(used: u64) -> impl Iterator<Item = usize> {
    let used = u128::from(used);
    let mut mask = used | used << 1 | used << 2;
    std::iter::from_fn(move || {
        let d = mask.trailing_zeros() as usize;
        mask &= mask.wrapping_sub(1);
        (d < DIGITS).then_some(d)
    })
}

impl FromIterator<f64> for ExactSum {
    fn from_iter<I: IntoIterator<Item = f64>>(terms: I) -> Self {
        let mut s = ExactSum::ZERO;
        for x in terms {
            s.add(x);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The correctly rounded sum by another method (Shewchuk's exact
    /// partials, then the half-way correction of Python's `math.fsum`):
    /// the reference, for terms whose partial sums stay finite.
    fn fsum(xs: &[f64]) -> f64 {
        let mut partials: Vec<f64> = Vec::new();
        for &x0 in xs {
            let mut x = x0;
            let mut i = 0;
            for j in 0..partials.len() {
                let mut y = partials[j];
                if x.abs() < y.abs() {
                    std::mem::swap(&mut x, &mut y);
                }
                let hi = x + y;
                let lo = y - (hi - x);
                if lo != 0.0 {
                    partials[i] = lo;
                    i += 1;
                }
                x = hi;
            }
            partials.truncate(i);
            partials.push(x);
        }
        let mut n = partials.len();
        if n == 0 {
            return 0.0;
        }
        n -= 1;
        let mut hi = partials[n];
        let mut lo = 0.0;
        while n > 0 {
            let x = hi;
            n -= 1;
            let y = partials[n];
            hi = x + y;
            lo = y - (hi - x);
            if lo != 0.0 {
                break;
            }
        }
        if n > 0 && ((lo < 0.0 && partials[n - 1] < 0.0) || (lo > 0.0 && partials[n - 1] > 0.0)) {
            let y = lo * 2.0;
            let x = hi + y;
            if y == x - hi {
                hi = x;
            }
        }
        hi
    }

    /// The digits `used` does not cover are 0.
    fn in_range(s: &ExactSum) -> bool {
        let covered: Vec<usize> = digits_of(s.used).collect();
        s.digits
            .iter()
            .enumerate()
            .all(|(d, &v)| v == 0 || covered.contains(&d))
    }

    fn exact(xs: &[f64]) -> f64 {
        xs.iter().copied().collect::<ExactSum>().sum()
    }

    /// Non-negative terms over the whole range: subnormals, ordinary
    /// magnitudes, huge ones, zeros, and neighbours of one value (ties).
    fn term() -> impl Strategy<Value = f64> {
        prop_oneof![
            3 => (0u64..0x7ff0_0000_0000_0000).prop_map(f64::from_bits),
            3 => 0.0f64..1e3,
            1 => (0u64..1 << 52).prop_map(f64::from_bits),
            1 => Just(0.0),
            1 => (0u64..8).prop_map(|k| f64::from_bits(1.0f64.to_bits() + k)),
            1 => (-60i32..60).prop_map(|k| 2f64.powi(k)),
        ]
    }

    /// Terms whose sums stay finite: ordinary, tiny (their bits below
    /// 2⁶⁰, rounding's sticky part) and huge.
    fn wide() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => 0.0f64..1e3,
            1 => (0u64..1 << 60).prop_map(f64::from_bits),
            1 => 1e290f64..1e300,
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        /// Two terms: IEEE addition is itself correctly rounded, so the
        /// exact sum is `a + b`, overflow to +∞ and subnormals included.
        #[test]
        fn two_terms_are_ieee_addition(a in term(), b in term()) {
            prop_assert_eq!(exact(&[a, b]).to_bits(), (a + b).to_bits());
        }

        /// Many terms: the same bits as exact partials, and the same in
        /// any order and any grouping into merged sums.
        #[test]
        fn many_terms_round_once_in_any_order(
            xs in prop::collection::vec(wide(), 0..60),
            cut in 0usize..60,
            seed in any::<u64>(),
        ) {
            let want = fsum(&xs);
            prop_assert_eq!(exact(&xs).to_bits(), want.to_bits(), "{:?}", xs);
            let mut rev = xs.clone();
            rev.reverse();
            prop_assert_eq!(exact(&rev).to_bits(), want.to_bits());
            // A shuffle (xorshift) cut in two sums, merged.
            let mut sh = xs.clone();
            let mut r = seed | 1;
            for i in (1..sh.len()).rev() {
                r ^= r << 13; r ^= r >> 7; r ^= r << 17;
                sh.swap(i, (r % (i as u64 + 1)) as usize);
            }
            let (a, b) = sh.split_at(cut.min(sh.len()));
            let mut s: ExactSum = a.iter().copied().collect();
            s.merge(b.iter().copied().collect());
            prop_assert!(in_range(&s));
            prop_assert_eq!(s.sum().to_bits(), want.to_bits());
            // Drained, as a step drains its threads' sums: the total has
            // every term, and the drained sum none.
            let (b, c) = b.split_at(b.len() / 2);
            let mut total = ExactSum::ZERO;
            for part in [a, b, c] {
                let mut t: ExactSum = part.iter().copied().collect();
                t.drain_into(&mut total);
                prop_assert!(t.digits.iter().all(|&d| d == 0) && t.sum() == 0.0 && t.used == 0);
                prop_assert!(in_range(&total));
            }
            prop_assert_eq!(total.sum().to_bits(), want.to_bits());
        }

        /// Integer terms below 2⁴⁰: their sum is exact in a u64, and the
        /// conversion to f64 rounds to nearest even.
        #[test]
        fn integers_sum_as_integers(
            xs in prop::collection::vec(0u64..1 << 40, 0..200),
            scale in -1000i32..900,
        ) {
            let want = xs.iter().sum::<u64>() as f64;
            let fs: Vec<f64> = xs.iter().map(|&x| x as f64).collect();
            prop_assert_eq!(exact(&fs).to_bits(), want.to_bits());
            // Scaled by a power of two the sum scales exactly while it
            // and the terms stay normal (2⁻¹⁰²² … 2¹⁰²³).
            let p = 2f64.powi(scale);
            let scaled: Vec<f64> = fs.iter().map(|x| x * p).collect();
            if scaled.iter().all(|x| *x == 0.0 || x.is_normal()) && (want * p).is_normal() {
                prop_assert_eq!(exact(&scaled).to_bits(), (want * p).to_bits());
            }
        }
    }

    #[test]
    fn specials() {
        assert_eq!(exact(&[]).to_bits(), 0.0f64.to_bits());
        assert_eq!(exact(&[0.0, -0.0, 0.0]).to_bits(), 0.0f64.to_bits());
        // Zeros touch no digit: a step's sum drains only the digits its
        // other terms use.
        assert_eq!([0.0, -0.0].into_iter().collect::<ExactSum>().used, 0);
        assert!(exact(&[1.0, f64::NAN, 2.0]).is_nan());
        assert!(exact(&[f64::INFINITY, f64::NAN]).is_nan());
        assert_eq!(exact(&[1.0, f64::INFINITY]), f64::INFINITY);
        assert!(
            exact(&[1.0, -1.0]).is_nan(),
            "a negative term is outside the contract"
        );
        assert_eq!(exact(&[f64::MAX, f64::MAX]), f64::INFINITY);
        // 2¹⁰²³(2 − 2⁻⁵³) rounds to 2¹⁰²⁴: +∞ (ties to even).
        let half_ulp = 2f64.powi(1023 - 53);
        assert_eq!(exact(&[f64::MAX, half_ulp]), f64::INFINITY);
        assert_eq!(exact(&[f64::MAX, half_ulp / 2.0]), f64::MAX);
        // Ties to even at 1: 1 + 2⁻⁵³ rounds to 1, 1 + 2⁻⁵³ + 2⁻¹⁰⁷⁴ up.
        let e = 2f64.powi(-53);
        assert_eq!(exact(&[1.0, e]), 1.0);
        assert_eq!(exact(&[1.0, e, f64::from_bits(1)]), 1.0 + 2.0 * e);
        // A case sequential addition rounds twice and gets wrong.
        assert_eq!(exact(&[1.0, e, e]), 1.0 + 2.0 * e);
        assert_eq!((1.0 + e) + e, 1.0);
        // The smallest subnormals, exactly.
        assert_eq!(exact(&[f64::from_bits(1); 3]).to_bits(), 3);
    }

    /// The carries keep the value: digits carried part-way, and merges
    /// that reach the carry bound, give the same bits.
    #[test]
    fn carries_keep_the_value() {
        let xs: Vec<f64> = (0..500)
            .map(|i| f64::from(i) * 0.37 + 1e-300 * f64::from(i))
            .collect();
        let want = exact(&xs);
        assert_eq!(want.to_bits(), fsum(&xs).to_bits());
        let mut s = ExactSum::ZERO;
        for (i, &x) in xs.iter().enumerate() {
            s.add(x);
            if i % 97 == 0 {
                s.carry();
                assert!(in_range(&s));
            }
        }
        assert_eq!(s.sum().to_bits(), want.to_bits());
        // A carry past the top digit in use: each of these terms adds
        // ≈ 2²⁰ to its top digit (its mantissa of 53 ones, 31 bits up).
        let x = f64::from_bits((352 << 52) | ((1 << 52) - 1));
        let mut s: ExactSum = std::iter::repeat_n(x, 5000).collect();
        let top = s.used.leading_zeros();
        s.carry();
        assert!(s.used.leading_zeros() < top && in_range(&s));
        assert_eq!(s.sum().to_bits(), fsum(&[x; 5000]).to_bits());
        let (a, b) = xs.split_at(200);
        let mut l: ExactSum = a.iter().copied().collect();
        let mut r: ExactSum = b.iter().copied().collect();
        // As if each had taken almost a bound's worth of terms: the merge
        // carries both first (the digits hold far less than the bound).
        l.adds = CARRY_EVERY - 2;
        r.adds = CARRY_EVERY - 2;
        l.merge(r);
        assert!(in_range(&l));
        assert!(l.adds < 10, "merged after carrying: {}", l.adds);
        assert!(l.digits.iter().all(|&d| d < 1 << 33));
        assert_eq!(l.sum().to_bits(), want.to_bits());
    }
}
