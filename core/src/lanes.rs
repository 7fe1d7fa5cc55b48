//! The image reconstruction `e_e = J(ḡ)† (f − f̄)` (2.5)/(2.8), Appendix A,
//! for four edges at once: each `f64` of the scalar path
//! ([`reconstruct`]) becomes a lane group `[f64; 4]` over four edges, with
//! exactly the scalar operations in the scalar order per lane (no fused
//! multiply-add, no reassociation), so every lane is bit-identical to the
//! scalar call on its edge (design.md §5: the agents and FMUs step one body
//! at a time through the scalar path). A lane that leaves the common path
//! (a point not imageable, a failed Cholesky pivot, a non-finite result)
//! is recomputed by the scalar [`reconstruct`], which then takes its
//! coasting, non-finite or SVD branch.

use crate::camera::{CameraModel, PINHOLE_MIN_DEPTH};
use crate::features::{FeaturePoints, Image};
use crate::law::{pose_law_edge, Gains, PoseLawEdge};
use crate::metrics::EdgeErrorTerms;
use crate::reconstruction::reconstruct;
use crate::se3::{
    ad_apply, exp_se3, exp_se3_trig_coefficients, Pose, Vec3, Vec6, EXP_SE3_SERIES_BELOW,
};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A method compiled three times: `$name` runs `$lanes` compiled for
/// AVX-512 F + VL (in `$avx512`) when the CPU has it, else for AVX (in
/// `$avx`), else for the baseline. Only the instruction encoding differs:
/// AVX holds a lane group in one 256-bit register instead of two SSE2
/// ones (half the register spills); AVX-512 VL keeps the same 256-bit
/// groups but has 32 registers instead of 16 (fewer spills again, ≈ 3%
/// of a step, BENCHMARKS.md session 13). IEEE `+ − × ÷ √` round the same
/// in all three, and none enables fused multiply-add (Rust never
/// contracts `a * b + c`), so the bits are the same (the `twins` tests).
macro_rules! avx_twin {
    // Both forms end in the one below; `self` is taken from the
    // invocation (`$s`): a `self` the macro wrote would not name the
    // receiver. First `&mut self`, a kernel that writes into its batch.
    ($(#[$doc:meta])* fn $name:ident / $avx:ident / $avx512:ident => $lanes:ident(&mut $s:ident $(, $arg:ident: $ty:ty)?) -> $ret:ty) => {
        avx_twin!(@ [&mut $s] $s $(#[$doc])* $name $avx $avx512 $lanes ($($arg: $ty)?) $ret);
    };
    ($(#[$doc:meta])* fn $name:ident / $avx:ident / $avx512:ident => $lanes:ident(&$s:ident $(, $arg:ident: $ty:ty)?) -> $ret:ty) => {
        avx_twin!(@ [&$s] $s $(#[$doc])* $name $avx $avx512 $lanes ($($arg: $ty)?) $ret);
    };
    (@ [$($recv:tt)+] $s:ident $(#[$doc:meta])* $name:ident $avx:ident $avx512:ident $lanes:ident ($($arg:ident: $ty:ty)?) $ret:ty) => {
        $(#[$doc])*
        fn $name($($recv)+ $(, $arg: $ty)?) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx512vl") {
                // SAFETY: the CPU supports AVX-512 F and VL (checked just above).
                return unsafe { $s.$avx512($($arg)?) };
            }
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx") {
                // SAFETY: the CPU supports AVX (checked just above).
                return unsafe { $s.$avx($($arg)?) };
            }
            $s.$lanes($($arg)?)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx")]
        unsafe fn $avx($($recv)+ $(, $arg: $ty)?) -> $ret {
            $s.$lanes($($arg)?)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f,avx512vl")]
        unsafe fn $avx512($($recv)+ $(, $arg: $ty)?) -> $ret {
            $s.$lanes($($arg)?)
        }
    };
}

/// Edges per lane group.
pub const LANES: usize = 4;
/// Feature points per edge the batch takes (the thesis' targets carry 4;
/// other counts go through the scalar path).
pub const POINTS: usize = 4;

/// One `f64` per edge of a lane group; element-wise IEEE operations (the
/// compiler maps them to SIMD registers).
#[derive(Clone, Copy, Debug, Default)]
struct L([f64; LANES]);

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for L {
            type Output = L;
            #[inline(always)]
            fn $f(self, o: L) -> L {
                let (a, b) = (self.0, o.0);
                L([a[0] $op b[0], a[1] $op b[1], a[2] $op b[2], a[3] $op b[3]])
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for L {
    type Output = L;
    #[inline(always)]
    fn neg(self) -> L {
        L(self.0.map(|x| -x))
    }
}

impl L {
    #[inline(always)]
    fn splat(x: f64) -> L {
        L([x; LANES])
    }
    #[inline(always)]
    fn sqrt(self) -> L {
        let a = self.0;
        L([a[0].sqrt(), a[1].sqrt(), a[2].sqrt(), a[3].sqrt()])
    }
    /// The smaller of each pair (either one when they are equal; meant
    /// for finite values).
    #[inline(always)]
    fn min(self, o: L) -> L {
        let (a, b) = (self.0, o.0);
        L([
            if a[0] < b[0] { a[0] } else { b[0] },
            if a[1] < b[1] { a[1] } else { b[1] },
            if a[2] < b[2] { a[2] } else { b[2] },
            if a[3] < b[3] { a[3] } else { b[3] },
        ])
    }
    #[inline(always)]
    fn abs(self) -> L {
        let a = self.0;
        L([a[0].abs(), a[1].abs(), a[2].abs(), a[3].abs()])
    }
    #[inline(always)]
    fn gt(self, o: L) -> [bool; LANES] {
        let (a, b) = (self.0, o.0);
        [a[0] > b[0], a[1] > b[1], a[2] > b[2], a[3] > b[3]]
    }
    /// `self >= o` per lane (`false` with a NaN, as `>=` on `f64`).
    #[inline(always)]
    fn ge(self, o: L) -> [bool; LANES] {
        let (a, b) = (self.0, o.0);
        [a[0] >= b[0], a[1] >= b[1], a[2] >= b[2], a[3] >= b[3]]
    }
    /// `x − x`: `±0` for a finite `x`, NaN for `±∞` and NaN. A sum of
    /// these is finite iff every term's `x` is: the lane kernels' finite
    /// test, one lane operation a value and one test a group.
    #[inline(always)]
    #[allow(clippy::eq_op)]
    fn zero_or_nan(self) -> L {
        self - self
    }
    #[inline(always)]
    fn finite(self) -> [bool; LANES] {
        let a = self.0;
        [
            a[0].is_finite(),
            a[1].is_finite(),
            a[2].is_finite(),
            a[3].is_finite(),
        ]
    }
}

#[inline(always)]
fn and(a: [bool; LANES], b: [bool; LANES]) -> [bool; LANES] {
    [a[0] & b[0], a[1] & b[1], a[2] & b[2], a[3] & b[3]]
}

/// `M v` in nalgebra's order for a 3×3 matrix (its `gemv`: column by
/// column, `y ← x_j v_j + y`), as [`Pose::act`] computes it.
#[inline(always)]
fn mat3_vec(m: &[[L; 3]; 3], v: &[L; 3]) -> [L; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// The camera of a lane group: one kind for all four edges, parameters per lane.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    Pinhole,
    Panoramic,
}

fn kind(m: &CameraModel) -> Kind {
    match m {
        CameraModel::Pinhole { .. } => Kind::Pinhole,
        CameraModel::Panoramic { .. } => Kind::Panoramic,
    }
}

/// Up to four edges gathered into lanes (structure of arrays), each with a
/// caller's tag; [`Batch::flush`] reconstructs them.
#[derive(Default)]
pub struct Batch<T: Copy> {
    kind: Option<Kind>,
    n: usize,
    tags: [Option<T>; LANES],
    /// The estimate `ḡ`, the points in the target frame, the image, `λ, a, b`.
    est: LPose,
    pts: [[L; 3]; POINTS],
    img: [L; 2 * POINTS],
    cam: [L; 3],
}

impl<T: Copy> Batch<T> {
    /// Whether an edge can join a lane group at all (4 points, a 4-point
    /// image); the others take the scalar [`reconstruct`].
    pub fn takes(points: &FeaturePoints, image: &Image) -> bool {
        points.len() == POINTS && image.points() == POINTS
    }

    /// Whether an edge of this camera can join the pending group (it is
    /// not full and of the same kind); else [`Self::flush`] first.
    pub fn fits(&self, model: &CameraModel) -> bool {
        self.n < LANES && self.kind.is_none_or(|c| c == kind(model))
    }

    /// Adds an edge; `false` (nothing added) unless it satisfies
    /// [`Self::takes`] and the group [`Self::fits`] it.
    #[must_use]
    pub fn push(
        &mut self,
        tag: T,
        model: &CameraModel,
        estimate: &Pose,
        points: &FeaturePoints,
        image: &Image,
    ) -> bool {
        if !(Self::takes(points, image) && self.fits(model)) {
            return false;
        }
        self.kind = Some(kind(model));
        let l = self.n;
        let lanes = (&mut self.est, &mut self.pts, &mut self.img, &mut self.cam);
        set_image_lane(lanes, l, model, estimate, points, image);
        self.tags[l] = Some(tag);
        self.n += 1;
        true
    }

    /// Reconstructs the pending edges (unused lanes repeat lane 0 and are
    /// discarded) and hands each result to `out` with its tag.
    pub fn flush(&mut self, mut out: impl FnMut(T, Option<Vec6>)) {
        let Some(kind) = self.kind else { return };
        let n = std::mem::take(&mut self.n);
        self.kind = None;
        for l in n..LANES {
            self.copy_lane(0, l);
        }
        let (x, ok) = self.solve(kind);
        let tags = std::mem::replace(&mut self.tags, [None; LANES]);
        for (l, (tag, ok)) in tags.into_iter().zip(ok).enumerate().take(n) {
            let Some(tag) = tag else { continue };
            let e_e = if ok {
                Some(lane6(&x, l))
            } else {
                self.scalar(kind, l)
            };
            out(tag, e_e);
        }
    }

    fn copy_lane(&mut self, from: usize, to: usize) {
        let mut each = |x: &mut L| x.0[to] = x.0[from];
        self.est.r.iter_mut().flatten().for_each(&mut each);
        self.est.p.iter_mut().for_each(&mut each);
        self.pts.iter_mut().flatten().for_each(&mut each);
        self.img.iter_mut().for_each(&mut each);
        self.cam.iter_mut().for_each(&mut each);
    }

    /// The scalar [`reconstruct`] of lane `l` (the inputs are exact copies).
    fn scalar(&self, kind: Kind, l: usize) -> Option<Vec6> {
        scalar_lane(kind, &self.est, &self.pts, &self.img, &self.cam, l)
    }

    avx_twin! {
        /// [`Self::solve_lanes`], for AVX-512 or AVX when the CPU has it (`avx_twin`).
        fn solve / solve_avx / solve_avx512 => solve_lanes(&self, kind: Kind) -> ([L; 6], [bool; LANES])
    }

    /// The common path of [`reconstruct`] in lanes: the normal equations,
    /// Cholesky and solve. `ok[l]` = lane `l` stayed on it (every point
    /// imageable, every pivot positive, a finite result).
    #[inline(always)]
    fn solve_lanes(&self, kind: Kind) -> ([L; 6], [bool; LANES]) {
        solve_group(kind, &self.est, &self.pts, &self.img, &self.cam)
    }
}

/// The scalar [`reconstruct`] of lane `l` of a group's inputs (exact
/// copies of the edge's): a lane off the common path of [`solve_group`].
fn scalar_lane(
    kind: Kind,
    est: &LPose,
    pts: &[[L; 3]; POINTS],
    img: &[L; 2 * POINTS],
    cam: &[L; 3],
    l: usize,
) -> Option<Vec6> {
    let model = match kind {
        Kind::Pinhole => CameraModel::Pinhole {
            lambda: cam[0].0[l],
        },
        Kind::Panoramic => CameraModel::Panoramic {
            lambda: cam[0].0[l],
            a: cam[1].0[l],
            b: cam[2].0[l],
        },
    };
    let est = lane_pose(est, l);
    let pts: [Vec3; POINTS] = std::array::from_fn(|k| Vec3::from_fn(|i, _| pts[k][i].0[l]));
    let img: [f64; 2 * POINTS] = std::array::from_fn(|k| img[k].0[l]);
    let (Some(pts), Some(img)) = (FeaturePoints::new(&pts), Image::from_slice(&img)) else {
        return None; // unreachable: POINTS fits both
    };
    reconstruct(&model, &est, &pts, &img)
}

/// The common path of [`reconstruct`] for a lane group (estimate `est`,
/// points, image, `λ, a, b`): what [`Batch`] and [`ReconLawBatch`] solve.
#[inline(always)]
fn solve_group(
    kind: Kind,
    est: &LPose,
    pts: &[[L; 3]; POINTS],
    img: &[L; 2 * POINTS],
    cam: &[L; 3],
) -> ([L; 6], [bool; LANES]) {
    let zero = L::splat(0.0);
    let mut ok = [true; LANES];
    let mut jtj = [[zero; 6]; 6];
    let mut jtr = [zero; 6];
    let [lambda, a, b] = *cam;
    // Finite points (`x − x` is `±0` for a finite `x`, NaN otherwise:
    // the sum is NaN iff a coordinate is not finite), tested once after
    // the points, with the pinhole's smallest depth (see `RenderBatch`).
    let mut nonfinite = zero;
    let mut zmin = L::splat(f64::INFINITY);
    for (k, p) in pts.iter().enumerate() {
        let q = mat3_vec(&est.r, p);
        let q = [q[0] + est.p[0], q[1] + est.p[1], q[2] + est.p[2]];
        nonfinite = nonfinite + q[0].zero_or_nan() + q[1].zero_or_nan() + q[2].zero_or_nan();
        let (uv, jac) = match kind {
            Kind::Pinhole => {
                zmin = zmin.min(q[2]);
                pinhole(lambda, &q)
            }
            Kind::Panoramic => {
                let (valid, uv, jac) = panoramic(lambda, a, b, &q);
                ok = and(ok, valid);
                (uv, jac)
            }
        };
        // a = ∂f/∂q R̄ (nalgebra's gemm: per column, gemv).
        let r3 = &est.r;
        let (px, py, pz) = (p[0], p[1], p[2]);
        macro_rules! row {
            ($jr:expr) => {{
                let jr = $jr;
                let a0 = jr[0] * r3[0][0] + jr[1] * r3[1][0] + jr[2] * r3[2][0];
                let a1 = jr[0] * r3[0][1] + jr[1] * r3[1][1] + jr[2] * r3[2][1];
                let a2 = jr[0] * r3[0][2] + jr[1] * r3[1][2] + jr[2] * r3[2][2];
                [
                    a0,
                    a1,
                    a2,
                    -(a1 * pz + a2 * -py),
                    -(a0 * -pz + a2 * px),
                    -(a0 * py + a1 * -px),
                ]
            }};
        }
        let (b0, b1) = (row!(jac[0]), row!(jac[1]));
        let r = [img[2 * k] - uv[0], img[2 * k + 1] - uv[1]];
        // The scalar path's unrolled accumulation, entry for entry.
        macro_rules! acc {
                ($($i:literal: $($j:literal)*;)*) => {$(
                    $(jtj[$i][$j] = jtj[$i][$j] + (b0[$i] * b0[$j] + b1[$i] * b1[$j]);)*
                    jtr[$i] = jtr[$i] + (b0[$i] * r[0] + b1[$i] * r[1]);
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
    ok = and(ok, nonfinite.finite());
    if kind == Kind::Pinhole {
        ok = and(ok, zmin.gt(L::splat(PINHOLE_MIN_DEPTH)));
    }
    cholesky_solve6(&mut jtj, &mut jtr, &mut ok);
    let x = jtr;
    let d = L::zero_or_nan;
    let result = d(x[0]) + d(x[1]) + d(x[2]) + d(x[3]) + d(x[4]) + d(x[5]);
    (jtr, and(ok, result.finite()))
}

/// [`CameraModel::project_with_jacobian`] for the pinhole (2.5), in lanes.
#[inline(always)]
fn pinhole(lambda: L, q: &[L; 3]) -> ([L; 2], [[L; 3]; 2]) {
    let zero = L::splat(0.0);
    let iz = L::splat(1.0) / q[2];
    let s = lambda * iz;
    let sp = lambda / q[2];
    let f = [sp * q[0], sp * q[1]];
    (f, [[s, zero, -s * q[0] * iz], [zero, s, -s * q[1] * iz]])
}

/// The panoramic (2.8) validity test, projection and Jacobian in lanes,
/// each term as camera.rs' `Panoramic::at` and `project_with_jacobian`.
#[inline(always)]
fn panoramic(lambda: L, a: L, b: L, q: &[L; 3]) -> ([bool; LANES], [L; 2], [[L; 3]; 2]) {
    let [x, y, z] = *q;
    let two = L::splat(2.0);
    // Terms.
    let d = (a * a + b * b).sqrt();
    let ns = x * x + y * y + z * z;
    let n = ns.sqrt();
    let num = b * b * (d * z + a * n);
    let den = a * a * (x * x + y * y) - b * b * z * z;
    let c = num / den;
    let w = two * d + c * z;
    // Validity (`Panoramic::at`).
    let r2 = x * x + y * y;
    let valid = and(
        r2.gt(L::splat(1e-18) * ns),
        and(
            den.abs().gt(L::splat(1e-9) * (a * a + b * b) * ns),
            w.abs().gt(L::splat(1e-12)),
        ),
    );
    // ∇c = (∇N·D − N·∇D)/D².
    let bb = b * b;
    let dnum = [a * x / n * bb, a * y / n * bb, (d + a * z / n) * bb];
    let dden = [two * a * a * x, two * a * a * y, L::splat(-2.0) * b * b * z];
    let dd = den * den;
    let dc = [
        (dnum[0] * den - dden[0] * num) / dd,
        (dnum[1] * den - dden[1] * num) / dd,
        (dnum[2] * den - dden[2] * num) / dd,
    ];
    let s = c / w;
    let zero = L::splat(0.0);
    let dw = [dc[0] * z + zero, dc[1] * z + zero, dc[2] * z + c];
    let ww = w * w;
    let ds = [
        (dc[0] * w - dw[0] * c) / ww,
        (dc[1] * w - dw[1] * c) / ww,
        (dc[2] * w - dw[2] * c) / ww,
    ];
    let sf = lambda * c / w;
    let f = [sf * x, sf * y];
    let j = [
        [
            lambda * (x * ds[0] + s),
            lambda * x * ds[1],
            lambda * x * ds[2],
        ],
        [
            lambda * y * ds[0],
            lambda * (y * ds[1] + s),
            lambda * y * ds[2],
        ],
    ];
    (valid, f, j)
}

/// [`crate::reconstruction::cholesky_solve6`] in lanes; a lane whose pivot
/// is zero, negative or NaN is cleared in `ok` (its result is garbage).
/// Unrolled by macros (the loops' constant bounds did not unroll in the
/// lane build): the same operations in the same order as the loops.
#[inline(always)]
fn cholesky_solve6(m: &mut [[L; 6]; 6], b: &mut [L; 6], ok: &mut [bool; LANES]) {
    // Column j: m[r][j] -= m[j][k] m[r][k] for k < j, r ≥ j; the pivot; m[r][j] /= d for r > j.
    macro_rules! update {
        ($j:literal, $k:literal, [$($r:literal)*]) => {{
            let f = m[$j][$k];
            $(m[$r][$j] = m[$r][$j] - f * m[$r][$k];)*
        }};
    }
    macro_rules! column {
        ($j:literal, [$($k:literal)*], $rs:tt, [$($below:literal)*]) => {{
            $(update!($j, $k, $rs);)*
            let d = m[$j][$j];
            *ok = and(*ok, d.gt(L::splat(0.0)));
            let d = d.sqrt();
            m[$j][$j] = d;
            $(m[$below][$j] = m[$below][$j] / d;)*
        }};
    }
    column!(0, [], [0 1 2 3 4 5], [1 2 3 4 5]);
    column!(1, [0], [1 2 3 4 5], [2 3 4 5]);
    column!(2, [0 1], [2 3 4 5], [3 4 5]);
    column!(3, [0 1 2], [3 4 5], [4 5]);
    column!(4, [0 1 2 3], [4 5], [5]);
    column!(5, [0 1 2 3 4], [5], []);
    // L y = b, then Lᵀ x = y.
    macro_rules! forward {
        ($i:literal, [$($r:literal)*]) => {{
            let c = b[$i] / m[$i][$i];
            b[$i] = c;
            $(b[$r] = b[$r] - c * m[$r][$i];)*
        }};
    }
    forward!(0, [1 2 3 4 5]);
    forward!(1, [2 3 4 5]);
    forward!(2, [3 4 5]);
    forward!(3, [4 5]);
    forward!(4, [5]);
    forward!(5, []);
    macro_rules! backward {
        ($i:literal, [$($k:literal)*]) => {{
            #[allow(unused_mut)] // the last row has no term: `b − 0.0` as the loop did
            let mut dot = L::splat(0.0);
            $(dot = dot + m[$k][$i] * b[$k];)*
            b[$i] = (b[$i] - dot) / m[$i][$i];
        }};
    }
    backward!(5, []);
    backward!(4, [5]);
    backward!(3, [4 5]);
    backward!(2, [3 4 5]);
    backward!(1, [2 3 4 5]);
    backward!(0, [1 2 3 4 5]);
}

// ---------------------------------------------------------------------------
// SE(3) motion in lanes: the observers' update `ḡ ← exp(ξ_L)^ ḡ exp(ξ_R)^`
// (design.md §5 step 3, (3.1c)/(4.1b)) and the plants' `g ← g exp(h V)^`
// (2.2), four at a time, each lane with `exp_se3` and `Pose::compose`'s
// operations in nalgebra's order.

/// A pose in lanes: `R` row-major, `p`.
#[derive(Clone, Copy, Debug, Default)]
struct LPose {
    r: [[L; 3]; 3],
    p: [L; 3],
}

/// `A B` for 3×3 matrices in nalgebra's order (its `gemm`: column `j` of
/// the product is the `gemv` `A b_j`, `(a_i0 b_0j + a_i1 b_1j) + a_i2 b_2j`).
/// Written out (`array::from_fn` did not unroll in the AVX build).
#[inline(always)]
fn mat3_mul(a: &[[L; 3]; 3], b: &[[L; 3]; 3]) -> [[L; 3]; 3] {
    macro_rules! e {
        ($i:literal, $j:literal) => {
            a[$i][0] * b[0][$j] + a[$i][1] * b[1][$j] + a[$i][2] * b[2][$j]
        };
    }
    [
        [e!(0, 0), e!(0, 1), e!(0, 2)],
        [e!(1, 0), e!(1, 1), e!(1, 2)],
        [e!(2, 0), e!(2, 1), e!(2, 2)],
    ]
}

/// [`Pose::compose`]: `(R₁ R₂, R₁ p₂ + p₁)`.
#[inline(always)]
fn compose(a: &LPose, b: &LPose) -> LPose {
    let rp = mat3_vec(&a.r, &b.p);
    LPose {
        r: mat3_mul(&a.r, &b.r),
        p: [rp[0] + a.p[0], rp[1] + a.p[1], rp[2] + a.p[2]],
    }
}

/// [`exp_se3`] (Appendix B: Rodrigues' formula and the left Jacobian)
/// in lanes. The series coefficients are computed in lanes; a lane past
/// the series bound (or NaN) takes [`exp_se3_trig_coefficients`], the
/// very function the scalar path calls, so libm's `sin`/`cos` give the
/// same bits. The rest is the scalar matrix arithmetic, zeros included
/// (`0 · x` and `0 + x` keep the scalar path's signed zeros and NaNs).
#[inline(always)]
fn exp_se3_lanes(xi: &[L; 6]) -> LPose {
    let v = [xi[0], xi[1], xi[2]];
    let w = [xi[3], xi[4], xi[5]];
    let zero = L::splat(0.0);
    let one = L::splat(1.0);
    // nalgebra's `norm_squared`: `0 + (x² + y² + z²)`.
    let th2 = zero + (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    let mut a = one - th2 / L::splat(6.0) + th2 * th2 / L::splat(120.0);
    let mut b = L::splat(0.5) - th2 / L::splat(24.0) + th2 * th2 / L::splat(720.0);
    let mut c = L::splat(1.0 / 6.0) - th2 / L::splat(120.0) + th2 * th2 / L::splat(5040.0);
    for l in 0..LANES {
        // `exp_se3`'s `if th2 < bound {series} else {trig}`: NaN takes trig.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(th2.0[l] < EXP_SE3_SERIES_BELOW) {
            (a.0[l], b.0[l], c.0[l]) = exp_se3_trig_coefficients(th2.0[l]);
        }
    }
    // `hat(w)`, `k²`, then `I + k a + k² b` and `I + k b + k² c` elementwise.
    let k = [
        [zero, -w[2], w[1]],
        [w[2], zero, -w[0]],
        [-w[1], w[0], zero],
    ];
    let k2 = mat3_mul(&k, &k);
    let id = [[one, zero, zero], [zero, one, zero], [zero, zero, one]];
    macro_rules! series {
        ($a:ident, $b:ident) => {{
            macro_rules! e {
                ($i:literal, $j:literal) => {
                    id[$i][$j] + k[$i][$j] * $a + k2[$i][$j] * $b
                };
            }
            [
                [e!(0, 0), e!(0, 1), e!(0, 2)],
                [e!(1, 0), e!(1, 1), e!(1, 2)],
                [e!(2, 0), e!(2, 1), e!(2, 2)],
            ]
        }};
    }
    let r = series!(a, b);
    let jl = series!(b, c);
    LPose {
        r,
        p: mat3_vec(&jl, &v),
    }
}

/// Up to four pose updates gathered into lanes, each with a caller's tag:
/// `g ← exp(ξ_L)^ g exp(ξ_R)^` (an observer, [`Self::push_observer`]) or
/// `g ← g exp(ξ_R)^` (a plant, [`Self::push_plant`]); one kind per group.
/// [`Self::flush`] hands each new pose to the caller: the scalar
/// `exp_se3(ξ_L).compose(g).compose(&exp_se3(ξ_R))` resp.
/// `g.compose(&exp_se3(ξ_R))` bit for bit on every lane (a lane with a
/// non-finite result is recomputed by that scalar path). An observer's
/// `ξ_L = −h Ad(g_is⁻¹) V_wi` may be computed in the lanes too
/// ([`Self::push_observer_of`]).
pub struct MotionBatch<T: Copy> {
    /// The kind of update of the group (`None`: empty).
    left: Option<Update>,
    n: usize,
    tags: [Option<T>; LANES],
    xl: [L; 6],
    g: LPose,
    xr: [L; 6],
    /// `g_is`, `V_wi` and `h` of [`Update::ObserverOf`].
    sensor: LPose,
    v: [L; 6],
    h: L,
    /// The new poses (written by the kernel: a returned pose in lanes was
    /// copied by `memcpy`).
    out: LPose,
}

/// By hand and inline, as [`ReconLawBatch`]'s.
impl<T: Copy> Default for MotionBatch<T> {
    #[inline(always)]
    fn default() -> Self {
        let (z, g) = (L::default(), LPose::default());
        MotionBatch {
            left: None,
            n: 0,
            tags: [None; LANES],
            xl: [z; 6],
            g,
            xr: [z; 6],
            sensor: g,
            v: [z; 6],
            h: z,
            out: g,
        }
    }
}

/// What a [`MotionBatch`] group updates.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Update {
    /// `g exp(ξ_R)^`.
    Plant,
    /// `exp(ξ_L)^ g exp(ξ_R)^`, `ξ_L` given.
    Observer,
    /// The same, `ξ_L = −h Ad(g_is⁻¹) V_wi` computed in the lanes.
    ObserverOf,
}

/// `ad_apply(&g_is.inverse(), V) * −h` ([`crate::law::Controller::
/// begin_observer_advance`]'s `ξ_L`) in lanes, in nalgebra's order:
/// `g⁻¹ = (Rᵀ, −(Rᵀ p))`, `[Rᵀ v + p' × (Rᵀ ω); Rᵀ ω]` with `p' = −(Rᵀ p)`
/// (nalgebra's `cross`), each entry times `−h`.
#[inline(always)]
fn left_twist_lanes(sensor: &LPose, v: &[L; 6], h: L) -> [L; 6] {
    let rt = transpose(&sensor.r);
    let q = mat3_vec(&rt, &sensor.p);
    let p = [-q[0], -q[1], -q[2]];
    let rw = mat3_vec(&rt, &[v[3], v[4], v[5]]);
    let rv = mat3_vec(&rt, &[v[0], v[1], v[2]]);
    let c = [
        p[1] * rw[2] - p[2] * rw[1],
        p[2] * rw[0] - p[0] * rw[2],
        p[0] * rw[1] - p[1] * rw[0],
    ];
    let mh = -h;
    [
        (rv[0] + c[0]) * mh,
        (rv[1] + c[1]) * mh,
        (rv[2] + c[2]) * mh,
        rw[0] * mh,
        rw[1] * mh,
        rw[2] * mh,
    ]
}

/// Lane `l` of a reconstruction group's inputs (what [`solve_group`]
/// reads): the estimate, the points, the image and the camera constants.
#[inline(always)]
fn set_image_lane(
    (est, pts, img, cam): (
        &mut LPose,
        &mut [[L; 3]; POINTS],
        &mut [L; 2 * POINTS],
        &mut [L; 3],
    ),
    l: usize,
    model: &CameraModel,
    estimate: &Pose,
    points: &FeaturePoints,
    image: &Image,
) {
    set_edge_lane((est, pts, cam), l, model, estimate, points);
    for (x, v) in img.iter_mut().zip(image.as_slice()) {
        x.0[l] = *v;
    }
}

/// Lane `l` of a reconstruction group's inputs but the image (which
/// [`RenderLawBatch`] renders into its lane): the estimate, the points and
/// the camera constants.
#[inline(always)]
fn set_edge_lane(
    (est, pts, cam): (&mut LPose, &mut [[L; 3]; POINTS], &mut [L; 3]),
    l: usize,
    model: &CameraModel,
    estimate: &Pose,
    points: &FeaturePoints,
) {
    set_lane(est, l, estimate);
    set_points(pts, l, points);
    set_camera_lane(cam, l, model);
}

/// Lane `l` of the points in lanes set to `points`.
fn set_points(dst: &mut [[L; 3]; POINTS], l: usize, points: &FeaturePoints) {
    // `POINTS` points (every rendered edge's) in one test, not one a point.
    if let Ok(src) = <&[Vec3; POINTS]>::try_from(points.as_slice()) {
        for (dst, src) in dst.iter_mut().zip(src) {
            set_lane3(dst, l, src.as_slice());
        }
        return;
    }
    for (dst, src) in dst.iter_mut().zip(points.as_slice()) {
        set_lane3(dst, l, src.as_slice());
    }
}

/// Lane `l` of the camera constants in lanes set to `model`'s.
#[inline(always)]
fn set_camera_lane(cam: &mut [L; 3], l: usize, model: &CameraModel) {
    for (x, v) in cam.iter_mut().zip(camera_constants(model)) {
        x.0[l] = v;
    }
}

/// Whether a camera's mirror is the physical one, and its rim radius (0
/// for the unbounded mirror), as the render's lanes hold them.
#[inline(always)]
fn mirror(camera: &crate::camera::Lens) -> (bool, f64) {
    match camera.mirror {
        crate::camera::Mirror::Physical { rim_radius } => (true, rim_radius),
        crate::camera::Mirror::Unbounded => (false, 0.0),
    }
}

/// A camera's `λ, a, b` (the pinhole's `a = b = 0`), as the lanes hold them.
fn camera_constants(m: &CameraModel) -> [f64; 3] {
    match *m {
        CameraModel::Pinhole { lambda } => [lambda, 0.0, 0.0],
        CameraModel::Panoramic { lambda, a, b } => [lambda, a, b],
    }
}

/// Lane `l` of six lanes, two numbers at a time ([`get_pair`]).
#[inline(always)]
fn lane6(x: &[L; 6], l: usize) -> Vec6 {
    let mut v = Vec6::zeros();
    let d = v.as_mut_slice();
    let [a, b, c, e, f, g] = x;
    get_pair(two_mut(d, 0), &a.0[l], &b.0[l]);
    get_pair(two_mut(d, 2), &c.0[l], &e.0[l]);
    get_pair(two_mut(d, 4), &f.0[l], &g.0[l]);
    v
}

/// Lane `l` of a pose in lanes, two numbers at a time ([`get_pair`]).
#[inline(always)]
fn lane_pose(g: &LPose, l: usize) -> Pose {
    let mut pose = Pose::identity();
    let [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]] = &g.r;
    let r = pose.r.as_mut_slice();
    get_pair(two_mut(r, 0), &r00.0[l], &r10.0[l]);
    get_pair(two_mut(r, 2), &r20.0[l], &r01.0[l]);
    get_pair(two_mut(r, 4), &r11.0[l], &r21.0[l]);
    get_pair(two_mut(r, 6), &r02.0[l], &r12.0[l]);
    r[8] = r22.0[l];
    let p = pose.p.as_mut_slice();
    get_pair(two_mut(p, 0), &g.p[0].0[l], &g.p[1].0[l]);
    p[2] = g.p[2].0[l];
    pose
}

impl<T: Copy> MotionBatch<T> {
    /// Whether the group is full (then [`Self::flush`] before pushing).
    pub fn is_full(&self) -> bool {
        self.n == LANES
    }

    /// Adds an observer update `exp(ξ_L)^ g exp(ξ_R)^`; `false` (nothing
    /// added) when the group is full or holds plants.
    #[must_use]
    pub fn push_observer(&mut self, tag: T, xi_left: &Vec6, g: &Pose, xi_right: &Vec6) -> bool {
        if !self.takes(Update::Observer) {
            return false;
        }
        set_lane6(&mut self.xl, self.n, xi_left);
        self.push(tag, g, xi_right)
    }

    /// Adds an observer update `exp(ξ_L)^ g exp(ξ_R)^` with
    /// `ξ_L = ad_apply(&sensor.inverse(), v) * −h` computed in the lanes
    /// (`Controller::begin_observer_advance`'s, bit for bit); `false`
    /// (nothing added) when the group is full or holds other updates.
    #[must_use]
    #[inline]
    pub fn push_observer_of(
        &mut self,
        tag: T,
        left: (&Pose, &Vec6, f64),
        g: &Pose,
        xi_right: &Vec6,
    ) -> bool {
        self.push_observer_of_lanes(tag, left, g, |x, l| set_lane6(x, l, xi_right))
    }

    /// [`Self::push_observer_of`] with `ξ_R = u * h` (nalgebra's) given
    /// as `(u, h)`: multiplied in the lanes' packing.
    #[must_use]
    #[inline]
    pub fn push_observer_of_scaled(
        &mut self,
        tag: T,
        left: (&Pose, &Vec6, f64),
        g: &Pose,
        (u, h): (&Vec6, f64),
    ) -> bool {
        self.push_observer_of_lanes(tag, left, g, |x, l| set_lane6_scaled(x, l, u, h))
    }

    #[inline(always)]
    fn push_observer_of_lanes(
        &mut self,
        tag: T,
        (sensor, v, h): (&Pose, &Vec6, f64),
        g: &Pose,
        xi_right: impl FnOnce(&mut [L; 6], usize),
    ) -> bool {
        if !self.takes(Update::ObserverOf) {
            return false;
        }
        let l = self.n;
        set_lane(&mut self.sensor, l, sensor);
        set_lane6(&mut self.v, l, v);
        self.h.0[l] = h;
        self.push_lanes(tag, g, xi_right)
    }

    /// Adds a plant update `g exp(ξ_R)^`; `false` (nothing added) when the
    /// group is full or holds observers.
    #[must_use]
    #[inline(always)]
    pub fn push_plant(&mut self, tag: T, g: &Pose, xi_right: &Vec6) -> bool {
        self.takes(Update::Plant) && self.push(tag, g, xi_right)
    }

    /// [`Self::push_plant`] with `ξ_R = v * h` (nalgebra's) given as
    /// `(v, h)`: multiplied in the lanes' packing.
    #[must_use]
    #[inline(always)]
    pub fn push_plant_scaled(&mut self, tag: T, g: &Pose, (v, h): (&Vec6, f64)) -> bool {
        self.takes(Update::Plant) && self.push_lanes(tag, g, |x, l| set_lane6_scaled(x, l, v, h))
    }

    /// Whether the group takes an update of this kind (then of this kind).
    #[inline(always)]
    fn takes(&mut self, kind: Update) -> bool {
        if self.is_full() || self.left.is_some_and(|k| k != kind) {
            return false;
        }
        self.left = Some(kind);
        true
    }

    #[inline(always)]
    fn push(&mut self, tag: T, g: &Pose, xi_right: &Vec6) -> bool {
        self.push_lanes(tag, g, |x, l| set_lane6(x, l, xi_right))
    }

    /// `g` and (by `xi_right`) `ξ_R` into the next lane.
    #[inline(always)]
    fn push_lanes(&mut self, tag: T, g: &Pose, xi_right: impl FnOnce(&mut [L; 6], usize)) -> bool {
        let l = self.n;
        set_lane(&mut self.g, l, g);
        xi_right(&mut self.xr, l);
        self.tags[l] = Some(tag);
        self.n += 1;
        true
    }

    /// Computes the pending updates (unused lanes compute garbage from
    /// stale data and are discarded) and hands each new pose to `out`.
    pub fn flush(&mut self, mut out: impl FnMut(T, Pose)) {
        let Some(left) = self.left.take() else { return };
        let n = std::mem::take(&mut self.n);
        let finite = self.motion(left);
        // By reference: the array moved into an `IntoIter` kept the
        // iterator's state in memory.
        for (l, &finite) in finite.iter().enumerate().take(n) {
            let Some(tag) = self.tags[l].take() else {
                continue;
            };
            if finite {
                out(tag, lane_pose(&self.out, l));
            } else {
                // Which NaN (sign, payload) an operation on two NaNs gives
                // follows the operand order the compiler picks, which Rust
                // leaves open: a non-finite lane takes the scalar path.
                out(tag, self.scalar(left, l));
            }
        }
    }

    /// The scalar update of lane `l` (the inputs are exact copies).
    fn scalar(&self, left: Update, l: usize) -> Pose {
        let g = lane_pose(&self.g, l);
        let right = exp_se3(&lane6(&self.xr, l));
        let xl = match left {
            Update::Plant => return g.compose(&right),
            Update::Observer => lane6(&self.xl, l),
            Update::ObserverOf => {
                let sensor = lane_pose(&self.sensor, l);
                ad_apply(&sensor.inverse(), &lane6(&self.v, l)) * -self.h.0[l]
            }
        };
        exp_se3(&xl).compose(&g).compose(&right)
    }

    avx_twin! {
        /// [`Self::motion_lanes`], for AVX-512 or AVX when the CPU has it (`avx_twin`).
        fn motion / motion_avx / motion_avx512 => motion_lanes(&mut self, left: Update) -> [bool; LANES]
    }

    /// The new poses and, per lane, whether all twelve numbers are finite:
    /// `x − x` is `±0` for a finite `x` and NaN for `±∞` and NaN, so the
    /// sum of the twelve differences is finite iff the pose is (23 lane
    /// operations a group, instead of 48 scalar tests after unpacking).
    #[inline(always)]
    fn motion_lanes(&mut self, left: Update) -> [bool; LANES] {
        let right = exp_se3_lanes(&self.xr);
        let xl = match left {
            Update::Plant => None,
            Update::Observer => Some(self.xl),
            Update::ObserverOf => Some(left_twist_lanes(&self.sensor, &self.v, self.h)),
        };
        let g = match xl {
            // `exp(ξ_L).compose(g).compose(&exp(ξ_R))`, left to right.
            Some(xl) => compose(&compose(&exp_se3_lanes(&xl), &self.g), &right),
            None => compose(&self.g, &right),
        };
        let d = L::zero_or_nan;
        let mut sum = d(g.p[0]) + d(g.p[1]) + d(g.p[2]);
        for row in &g.r {
            sum = sum + d(row[0]) + d(row[1]) + d(row[2]);
        }
        self.out = g;
        sum.finite()
    }
}

// ---------------------------------------------------------------------------
// The pose law in lanes (design.md §5 step 2, (4.1)/(4.6b) without
// potentials): per edge `g_c = g_dij⁻¹ g_is ḡ`, `e_c = e(g_c)`, the term
// `Ad(g_dij) e_c k_c` of `V_wi` and `u = (e_e − Ad_{R_cᵀ} e_c) k_e`, four
// edges at a time, as `law::pose_law_edge` computes them; the caller sums
// the terms into each controller's `V_wi` in edge order.

/// Up to four edges of the pose law, each with its image reconstructed in
/// the same lane group: [`Batch`] and the pose law fused, the solve's
/// `e_e` handed to the law in lanes and the estimate packed once.
/// An edge pushed by [`Self::push_image`] is reconstructed
/// (`reconstruct` bit for bit, a lane off the common path by the scalar
/// call) and its `e_e` (`None`: not measured, the law then takes zeros, as
/// [`crate::law::Controller::set_image_reconstruction`] stores it) feeds
/// its law lane; one pushed by [`Self::push_law`] brings its `e_e`.
/// [`Self::flush`] hands each edge's reconstruction (image edges) and
/// [`PoseLawEdge`] to the caller in push order.
pub struct ReconLawBatch<T: Copy> {
    /// The camera kind of the image lanes (`None`: no image lane yet).
    kind: Option<Kind>,
    n: usize,
    tags: [Option<T>; LANES],
    /// Lane `l` reconstructs its image.
    image: [bool; LANES],
    est: LPose,
    pts: [[L; 3]; POINTS],
    img: [L; 2 * POINTS],
    cam: [L; 3],
    sensor: LPose,
    d: [L; 3],
    e_e: [L; 6],
    /// `k_c, k_e`.
    k: [L; 2],
    /// The law's `e_c`, `u` and term of the group being flushed, every
    /// lane written by [`law_group`] (a field, not a local: a local was
    /// cleared with `memset` at every flush).
    r: [[L; 6]; 3],
}

/// By hand and inline (a derived `default` built the batch aside and
/// copied it with `memcpy`).
impl<T: Copy> Default for ReconLawBatch<T> {
    #[inline(always)]
    fn default() -> Self {
        let (z, g) = (L::default(), LPose::default());
        ReconLawBatch {
            kind: None,
            n: 0,
            tags: [None; LANES],
            image: [false; LANES],
            est: g,
            pts: [[z; 3]; POINTS],
            img: [z; 2 * POINTS],
            cam: [z; 3],
            sensor: g,
            d: [z; 3],
            e_e: [z; 6],
            k: [z; 2],
            r: [[z; 6]; 3],
        }
    }
}

impl<T: Copy> ReconLawBatch<T> {
    /// Whether the group is full (then [`Self::flush`] before pushing).
    pub fn is_full(&self) -> bool {
        self.n == LANES
    }

    /// Whether an image edge of this camera can join the pending group
    /// (not full, no image lane of another kind); else [`Self::flush`].
    pub fn fits(&self, model: &CameraModel) -> bool {
        self.n < LANES && self.kind.is_none_or(|c| c == kind(model))
    }

    /// The law's inputs of lane `l`.
    #[inline(always)]
    fn set_law(&mut self, l: usize, tag: T, sensor: &Pose, d: &Vec3, gains: &Gains) {
        set_lane(&mut self.sensor, l, sensor);
        set_lane3(&mut self.d, l, d.as_slice());
        self.k[0].0[l] = gains.k_c;
        self.k[1].0[l] = gains.k_e;
        self.tags[l] = Some(tag);
        self.n += 1;
    }

    /// Adds an image edge: `reconstruct(model, estimate, points, image)`,
    /// then [`pose_law_edge`]`(sensor, estimate, d, e_e, gains)`; `false`
    /// (nothing added) unless [`Batch::takes`] it and the group
    /// [`Self::fits`] it.
    #[must_use]
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn push_image(
        &mut self,
        tag: T,
        model: &CameraModel,
        (sensor, estimate, d): (&Pose, &Pose, &Vec3),
        points: &FeaturePoints,
        image: &Image,
        gains: &Gains,
    ) -> bool {
        if !(Batch::<T>::takes(points, image) && self.fits(model)) {
            return false;
        }
        self.kind = Some(kind(model));
        let l = self.n;
        self.image[l] = true;
        let lanes = (&mut self.est, &mut self.pts, &mut self.img, &mut self.cam);
        set_image_lane(lanes, l, model, estimate, points, image);
        self.set_law(l, tag, sensor, d, gains);
        true
    }

    /// Adds an edge whose `e_e` is known (the inputs of [`pose_law_edge`]);
    /// `false` (nothing added) when the group is full.
    #[must_use]
    #[inline]
    pub fn push_law(
        &mut self,
        tag: T,
        (sensor, estimate, d, e_e): (&Pose, &Pose, &Vec3, &Vec6),
        gains: &Gains,
    ) -> bool {
        if self.is_full() {
            return false;
        }
        let l = self.n;
        self.image[l] = false;
        set_lane(&mut self.est, l, estimate);
        set_lane6(&mut self.e_e, l, e_e);
        self.set_law(l, tag, sensor, d, gains);
        true
    }

    /// Reconstructs the image lanes, computes the law of every pending
    /// edge (unused lanes compute garbage from stale data and are
    /// discarded) and hands each to `out` in push order: its tag, its
    /// reconstruction (`Some(e_e)` for an image edge, `None` for one
    /// pushed with its `e_e`) and its [`PoseLawEdge`].
    pub fn flush(&mut self, mut out: impl FnMut(T, Option<Option<&Vec6>>, &PoseLawEdge)) {
        self.flush_x2(|tag, e_e, r, _, _| out(tag, e_e, r));
    }

    /// [`Self::flush`], with each edge's `‖e_c‖² + ‖e_e‖²` as
    /// [`crate::metrics::EdgeTerm::of`] sums it from the signals the edge
    /// leaves (`e_e`: zeros when not measured), computed in the lanes (a
    /// non-finite lane: by the scalar sums), and whether its estimate is
    /// finite ([`Pose::is_finite`], the lanes' `x − x` sum).
    fn flush_x2(&mut self, mut out: impl FnMut(T, Option<Option<&Vec6>>, &PoseLawEdge, f64, bool)) {
        let n = std::mem::take(&mut self.n);
        if n == 0 {
            return;
        }
        // Lane `l`'s reconstruction was measured (image lanes; its `e_e`
        // lanes hold the result, zeros when not measured).
        let mut measured = [false; LANES];
        if let Some(kind) = self.kind.take() {
            let (x, ok) = self.solve(kind);
            if n == LANES && self.image == [true; LANES] && ok == [true; LANES] {
                self.e_e = x;
                measured = ok;
            } else {
                for l in 0..n {
                    if !self.image[l] {
                        continue;
                    }
                    let e_e = if ok[l] {
                        Some(lane6(&x, l))
                    } else {
                        self.scalar_reconstruct(kind, l)
                    };
                    measured[l] = e_e.is_some();
                    let v = e_e.unwrap_or_else(Vec6::zeros);
                    for (i, dst) in self.e_e.iter_mut().enumerate() {
                        dst.0[l] = v[i];
                    }
                }
            }
        }
        let (finite, x2, estimates) = self.law();
        let estimates = estimates.finite();
        let r = &self.r;
        // By reference: the array moved into an `IntoIter` kept the
        // iterator's state in memory.
        for (l, &finite) in finite.iter().enumerate().take(n) {
            // Taken in place (a replaced array of tags was copied by `memcpy`).
            let Some(tag) = self.tags[l].take() else {
                continue;
            };
            let e_e = lane6(&self.e_e, l);
            let (edge, x2) = if finite {
                // Every input of the lane's sums finite (they are in
                // `e_c` and `u`): the scalar sums' bits.
                let edge = PoseLawEdge {
                    e_c: lane6(&r[0], l),
                    u: lane6(&r[1], l),
                    term: lane6(&r[2], l),
                };
                (edge, x2.0[l])
            } else {
                // NaNs: the scalar path's (see `MotionBatch::flush`).
                let gains = Gains {
                    k_c: self.k[0].0[l],
                    k_e: self.k[1].0[l],
                };
                let d = Vec3::from_fn(|i, _| self.d[i].0[l]);
                let (s, g) = (lane_pose(&self.sensor, l), lane_pose(&self.est, l));
                let edge = pose_law_edge(&s, &g, &d, &e_e, &gains);
                (edge, edge.e_c.norm_squared() + e_e.norm_squared())
            };
            let recon = self.image[l].then_some(measured[l].then_some(&e_e));
            out(tag, recon, &edge, x2, estimates[l]);
        }
    }

    /// The scalar [`reconstruct`] of lane `l` (the inputs are exact copies).
    fn scalar_reconstruct(&self, kind: Kind, l: usize) -> Option<Vec6> {
        scalar_lane(kind, &self.est, &self.pts, &self.img, &self.cam, l)
    }

    avx_twin! {
        /// [`solve_group`] of the image lanes, for AVX-512 or AVX when the CPU has it.
        fn solve / solve_avx / solve_avx512 => solve_lanes(&self, kind: Kind) -> ([L; 6], [bool; LANES])
    }

    #[inline(always)]
    fn solve_lanes(&self, kind: Kind) -> ([L; 6], [bool; LANES]) {
        solve_group(kind, &self.est, &self.pts, &self.img, &self.cam)
    }

    avx_twin! {
        /// [`law_group`] of every lane into `self.r`, for AVX-512 or AVX when the CPU has
        /// it (`avx_twin`).
        fn law / law_avx / law_avx512 => law_lanes(&mut self) -> ([bool; LANES], L, L)
    }

    /// (Not a field for `x2`: the batch's `Default` then cleared more
    /// than 2 kB, which `memset` does with `rep stosb`.)
    #[inline(always)]
    fn law_lanes(&mut self) -> ([bool; LANES], L, L) {
        law_group(
            &self.sensor,
            &self.est,
            &self.d,
            &self.e_e,
            &self.k,
            &mut self.r,
        )
    }
}

/// The pose law of a lane group (sensor `g_is`, estimate `ḡ`, bias `d`,
/// `e_e`, `k_c, k_e`): what [`ReconLawBatch`] computes. `e_c`, `u` and
/// the term of every lane go into `out` (not returned: a returned array
/// was copied by `memcpy`), `‖e_c‖² + ‖e_e‖²` (`EdgeTerm::of`'s sums:
/// nalgebra's `norm_squared` adds the squares in order onto zero)
/// whether all eighteen numbers are finite (the `x − x` sum of
/// `MotionBatch::motion_lanes`) and the estimates' `x − x` sum are
/// returned.
#[inline(always)]
fn law_group(
    sensor: &LPose,
    est: &LPose,
    d: &[L; 3],
    e_e: &[L; 6],
    k: &[L; 2],
    out: &mut [[L; 6]; 3],
) -> ([bool; LANES], L, L) {
    let (zero, one, half) = (L::splat(0.0), L::splat(1.0), L::splat(0.5));
    // `Pose::translation(d).inv_compose(&sensor.compose(ḡ))`: `Iᵀ R`,
    // `Iᵀ (p − d)` with the identity's ones and zeros multiplied.
    let gs = compose(sensor, est);
    let id = [[one, zero, zero], [zero, one, zero], [zero, zero, one]];
    let r = mat3_mul(&id, &gs.r);
    let p = mat3_vec(&id, &[gs.p[0] - d[0], gs.p[1] - d[1], gs.p[2] - d[2]]);
    // `error_vector`: `[p; sk(R)∨]`.
    let w = [
        half * (r[2][1] - r[1][2]),
        half * (r[0][2] - r[2][0]),
        half * (r[1][0] - r[0][1]),
    ];
    let e_c = [p[0], p[1], p[2], w[0], w[1], w[2]];
    // `ad_translation_apply(d, e_c) * k_c`: `[v + d × ω; ω] k_c`
    // (nalgebra's `cross`).
    let kc = k[0];
    let term = [
        (p[0] + (d[1] * w[2] - d[2] * w[1])) * kc,
        (p[1] + (d[2] * w[0] - d[0] * w[2])) * kc,
        (p[2] + (d[0] * w[1] - d[1] * w[0])) * kc,
        w[0] * kc,
        w[1] * kc,
        w[2] * kc,
    ];
    // `(e_e − ad_rotation_apply(Rᵀ, e_c)) * k_e`.
    let rt = transpose(&r);
    let (v1, w1) = (mat3_vec(&rt, &p), mat3_vec(&rt, &w));
    let ke = k[1];
    let u = [
        (e_e[0] - v1[0]) * ke,
        (e_e[1] - v1[1]) * ke,
        (e_e[2] - v1[2]) * ke,
        (e_e[3] - w1[0]) * ke,
        (e_e[4] - w1[1]) * ke,
        (e_e[5] - w1[2]) * ke,
    ];
    // Written out (a loop over the three was not unrolled).
    let f6 = L::zero_or_nan;
    let f = |x: &[L; 6]| f6(x[0]) + f6(x[1]) + f6(x[2]) + f6(x[3]) + f6(x[4]) + f6(x[5]);
    let sum = f(&e_c) + f(&u) + f(&term);
    let sq = |x: &[L; 6]| {
        x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
    };
    let x2 = sq(&e_c) + sq(e_e);
    // The estimates' `x − x` sum (finite iff the pose is, as
    // `Pose::is_finite`): the health test's, from the lanes.
    let mut est_sum = f6(est.p[0]) + f6(est.p[1]) + f6(est.p[2]);
    for row in &est.r {
        est_sum = est_sum + f6(row[0]) + f6(row[1]) + f6(row[2]);
    }
    *out = [e_c, u, term];
    (sum.finite(), x2, est_sum)
}

// ---------------------------------------------------------------------------
// The render in lanes (design.md §5 step 1): `g_sj = g_is⁻¹ g_ij`
// (`Pose::inv_compose`), then per point `q = R_sj p + p_sj` (`Pose::act`),
// the test of `Camera::sees` and the projection (`Camera::image_of`): for
// the pinhole (2.5) finite, `z > 1 mm`, `f = (λ/z) [x, y]`; for the
// panoramic camera (2.8) the terms and validity of `Panoramic::at`, the
// physical mirror's test and `f = (λ c / w) [x, y]`; four edges at a time.

/// Whether an edge of this camera with these points can be rendered in
/// lanes ([`RenderBatch`]): no field-of-view limit and [`POINTS`] points;
/// the others take the scalar `features::render_into`.
pub fn renders_in_lanes(camera: &crate::camera::Lens, points: &FeaturePoints) -> bool {
    camera.fov_half_angle.is_none() && points.len() == POINTS
}

/// Up to four renders of one camera kind gathered into lanes, each with a
/// caller's tag; [`Self::flush`] hands each edge's image values to the
/// caller, or `None` for a lane that left the common path (a point not
/// imaged, a non-finite value): the caller renders that edge with the
/// scalar path (which makes the frame `Invalid`, or computes the same
/// non-finite values with the scalar path's NaNs).
#[derive(Default)]
pub struct RenderBatch<T: Copy> {
    kind: Option<Kind>,
    n: usize,
    tags: [Option<T>; LANES],
    /// `λ, a, b` and the rim radius (panoramic; `physical[l]`: lane `l`'s
    /// mirror is the physical one).
    cam: [L; 3],
    rim: L,
    physical: [bool; LANES],
    /// `g_is`, `g_ij` (body j in i's body frame), the points.
    s: LPose,
    g: LPose,
    pts: [[L; 3]; POINTS],
}

/// `*lo, *hi = src[0], src[1]`: on x86_64 one SSE2 load of both numbers
/// and a store of each half (three instructions instead of four; moves,
/// every bit kept). The packing of lanes is mostly such moves (≈ 7 poses
/// an edge-step, BENCHMARKS.md session 13).
#[inline(always)]
fn set_pair(lo: &mut f64, hi: &mut f64, src: &[f64; 2]) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE2 is part of every x86_64 target; the pointers come from
    // references to two `f64`s (`src` to an array of two).
    unsafe {
        use std::arch::x86_64::{_mm_loadu_pd, _mm_storeh_pd, _mm_storel_pd};
        let v = _mm_loadu_pd(src.as_ptr());
        _mm_storel_pd(lo, v);
        _mm_storeh_pd(hi, v);
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        (*lo, *hi) = (src[0], src[1]);
    }
}

/// `dst = [*lo, *hi]`, the inverse of [`set_pair`]: two half loads and one
/// store (on x86_64).
#[inline(always)]
fn get_pair(dst: &mut [f64; 2], lo: &f64, hi: &f64) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE2 is part of every x86_64 target; the pointers come from
    // references to two `f64`s (`dst` to an array of two).
    unsafe {
        use std::arch::x86_64::{_mm_load_sd, _mm_loadh_pd, _mm_storeu_pd};
        _mm_storeu_pd(dst.as_mut_ptr(), _mm_loadh_pd(_mm_load_sd(lo), hi));
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        *dst = [*lo, *hi];
    }
}

/// `dst[k..k + 2]` as an array (see [`two`]).
#[inline(always)]
fn two_mut(dst: &mut [f64], k: usize) -> &mut [f64; 2] {
    (&mut dst[k..k + 2]).try_into().expect("two numbers")
}

/// `src[k..k + 2]` as an array (`k` is a constant where it is called: no
/// test is left).
#[inline(always)]
fn two(src: &[f64], k: usize) -> &[f64; 2] {
    src[k..k + 2].try_into().expect("two numbers")
}

/// Lane `l` of six lanes set to `v` by `pair`, two numbers at a time.
#[inline(always)]
fn set_lane6_by(
    dst: &mut [L; 6],
    l: usize,
    v: &Vec6,
    pair: impl Fn(&mut f64, &mut f64, &[f64; 2]),
) {
    let [a, b, c, d, e, f] = dst;
    let v = v.as_slice();
    pair(&mut a.0[l], &mut b.0[l], two(v, 0));
    pair(&mut c.0[l], &mut d.0[l], two(v, 2));
    pair(&mut e.0[l], &mut f.0[l], two(v, 4));
}

/// Lane `l` of six lanes set to `v`, two numbers at a time ([`set_pair`]).
#[inline(always)]
fn set_lane6(dst: &mut [L; 6], l: usize, v: &Vec6) {
    set_lane6_by(dst, l, v, set_pair);
}

/// Lane `l` of six lanes set to `v * h` (nalgebra's `x * h` of each
/// number, two at a time: one SSE2 multiply of a pair is two of `x * h`),
/// not computed into a `Vec6` on the stack first.
#[inline(always)]
fn set_lane6_scaled(dst: &mut [L; 6], l: usize, v: &Vec6, h: f64) {
    #[cfg(target_arch = "x86_64")]
    set_lane6_by(dst, l, v, |lo, hi, src| {
        // SAFETY: SSE2 is part of every x86_64 target; the pointers come
        // from references to two `f64`s (`src` to an array of two).
        unsafe {
            use std::arch::x86_64::{
                _mm_loadu_pd, _mm_mul_pd, _mm_set1_pd, _mm_storeh_pd, _mm_storel_pd,
            };
            let x = _mm_mul_pd(_mm_loadu_pd(src.as_ptr()), _mm_set1_pd(h));
            _mm_storel_pd(lo, x);
            _mm_storeh_pd(hi, x);
        }
    });
    #[cfg(not(target_arch = "x86_64"))]
    set_lane6(dst, l, &(v * h));
}

/// Lane `l` of three lanes set to `v` ([`set_pair`] for the first two).
#[inline(always)]
fn set_lane3(dst: &mut [L; 3], l: usize, v: &[f64]) {
    let [a, b, c] = dst;
    set_pair(&mut a.0[l], &mut b.0[l], two(v, 0));
    c.0[l] = v[2];
}

/// Lane `l` of a pose in lanes set to `g` (the inverse of [`lane_pose`]),
/// two numbers at a time ([`set_pair`]; `g.r` is stored column by column).
#[inline(always)]
fn set_lane(dst: &mut LPose, l: usize, g: &Pose) {
    let [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]] = &mut dst.r;
    let r = g.r.as_slice();
    set_pair(&mut r00.0[l], &mut r10.0[l], two(r, 0));
    set_pair(&mut r20.0[l], &mut r01.0[l], two(r, 2));
    set_pair(&mut r11.0[l], &mut r21.0[l], two(r, 4));
    set_pair(&mut r02.0[l], &mut r12.0[l], two(r, 6));
    r22.0[l] = r[8];
    set_lane3(&mut dst.p, l, g.p.as_slice());
}

impl<T: Copy> RenderBatch<T> {
    /// Whether an edge of this camera can join the pending group (it is
    /// not full and of the same kind); else [`Self::flush`] first.
    pub fn fits(&self, camera: &crate::camera::Lens) -> bool {
        self.n < LANES && self.kind.is_none_or(|c| c == kind(&camera.model))
    }

    /// Adds an edge; `false` (nothing added) unless `camera` and `points`
    /// satisfy [`renders_in_lanes`] and the group [`Self::fits`] it.
    #[must_use]
    pub fn push(
        &mut self,
        tag: T,
        camera: &crate::camera::Lens,
        g_is: &Pose,
        g_ij: &Pose,
        points: &FeaturePoints,
    ) -> bool {
        if !(self.fits(camera) && renders_in_lanes(camera, points)) {
            return false;
        }
        self.kind = Some(kind(&camera.model));
        let l = self.n;
        set_camera_lane(&mut self.cam, l, &camera.model);
        (self.physical[l], self.rim.0[l]) = mirror(camera);
        set_lane(&mut self.s, l, g_is);
        set_lane(&mut self.g, l, g_ij);
        set_points(&mut self.pts, l, points);
        self.tags[l] = Some(tag);
        self.n += 1;
        true
    }

    /// Renders the pending edges (unused lanes compute garbage from stale
    /// data and are discarded) and hands each result to `out`.
    pub fn flush(&mut self, mut out: impl FnMut(T, Option<&[f64; 2 * POINTS]>)) {
        let Some(kind) = self.kind.take() else { return };
        let n = std::mem::take(&mut self.n);
        let (uv, ok) = self.render(kind);
        let tags = std::mem::replace(&mut self.tags, [None; LANES]);
        for (l, (tag, ok)) in tags.into_iter().zip(ok).enumerate().take(n) {
            let Some(tag) = tag else { continue };
            if ok {
                let f: [f64; 2 * POINTS] = std::array::from_fn(|k| uv[k].0[l]);
                out(tag, Some(&f));
            } else {
                out(tag, None);
            }
        }
    }

    avx_twin! {
        /// [`Self::render_lanes`], for AVX-512 or AVX when the CPU has it (`avx_twin`).
        fn render / render_avx / render_avx512 => render_lanes(&self, kind: Kind) -> ([L; 2 * POINTS], [bool; LANES])
    }

    #[inline(always)]
    fn render_lanes(&self, kind: Kind) -> ([L; 2 * POINTS], [bool; LANES]) {
        let (s, g, cam) = (&self.s, &self.g, &self.cam);
        let mut uv = [L::splat(0.0); 2 * POINTS];
        let ok = render_group(
            kind,
            s,
            g,
            &self.pts,
            cam,
            self.rim,
            &self.physical,
            &mut uv,
        );
        (uv, ok)
    }
}

/// The image values of a lane group (sensor `g_is`, `g_ij`, the points,
/// `λ, a, b`, the rim radius and which lanes' mirror is the physical one)
/// and, per lane, whether every point was imaged with finite values (a
/// lane with a non-finite value is handed back: which NaN comes out of two
/// NaNs is the compiler's choice of operand order): what [`RenderBatch`]
/// and [`RenderLawBatch`] compute. The values go into `uv` (a returned
/// array is copied by `memcpy`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn render_group(
    kind: Kind,
    s: &LPose,
    g: &LPose,
    pts: &[[L; 3]; POINTS],
    cam: &[L; 3],
    rim: L,
    physical: &[bool; LANES],
    uv: &mut [L; 2 * POINTS],
) -> [bool; LANES] {
    // The points in the sensor's frame: `g_is⁻¹ g_ij` (`Pose::inv_compose`).
    let LPose { r, p } = inv_compose_lanes(s, g);
    let [lambda, a, b] = *cam;
    // `x − x` is `±0` for a finite `x`, NaN otherwise: `nonfinite` stays
    // finite iff every coordinate and image value is; `zmin` is the
    // pinhole's smallest depth (of finite lanes: NaN lanes fail above).
    let mut nonfinite = L::splat(0.0);
    let mut zmin = L::splat(f64::INFINITY);
    let mut ok = [true; LANES];
    for (k, x) in pts.iter().enumerate() {
        // `Pose::act`, then `Camera::image_of`.
        let q = mat3_vec(&r, x);
        let q = [q[0] + p[0], q[1] + p[1], q[2] + p[2]];
        nonfinite = nonfinite + q[0].zero_or_nan() + q[1].zero_or_nan() + q[2].zero_or_nan();
        let f = match kind {
            Kind::Pinhole => {
                zmin = zmin.min(q[2]);
                lambda / q[2]
            }
            Kind::Panoramic => {
                let [x, y, z] = q;
                // `Panoramic::terms` and `at`.
                let d = (a * a + b * b).sqrt();
                let ns = x * x + y * y + z * z;
                let n = ns.sqrt();
                let num = b * b * (d * z + a * n);
                let den = a * a * (x * x + y * y) - b * b * z * z;
                let c = num / den;
                let w = L::splat(2.0) * d + c * z;
                let r2 = x * x + y * y;
                ok = and(
                    ok,
                    and(
                        r2.gt(L::splat(1e-18) * ns),
                        and(
                            den.abs().gt(L::splat(1e-9) * (a * a + b * b) * ns),
                            w.abs().gt(L::splat(1e-12)),
                        ),
                    ),
                );
                // The physical mirror (`Camera::image_of`): `k > b²`
                // and `b² ρ ≤ rim k`.
                let kk = a * n - d * z;
                let rho = (x * x + y * y).sqrt();
                let reflects = and(kk.gt(b * b), (rim * kk).ge(b * b * rho));
                for l in 0..LANES {
                    ok[l] &= !physical[l] || reflects[l];
                }
                lambda * c / w
            }
        };
        uv[2 * k] = f * q[0];
        uv[2 * k + 1] = f * q[1];
        nonfinite = nonfinite + uv[2 * k].zero_or_nan() + uv[2 * k + 1].zero_or_nan();
    }
    ok = and(ok, nonfinite.finite());
    if kind == Kind::Pinhole {
        ok = and(ok, zmin.gt(L::splat(PINHOLE_MIN_DEPTH)));
    }
    ok
}

/// `Rᵀ` in lanes.
#[inline(always)]
fn transpose(r: &[[L; 3]; 3]) -> [[L; 3]; 3] {
    [
        [r[0][0], r[1][0], r[2][0]],
        [r[0][1], r[1][1], r[2][1]],
        [r[0][2], r[1][2], r[2][2]],
    ]
}

/// `a⁻¹ b` ([`Pose::inv_compose`]: `(Rᵀ R_b, Rᵀ (p_b − p))`) in lanes.
#[inline(always)]
fn inv_compose_lanes(a: &LPose, b: &LPose) -> LPose {
    let rt = transpose(&a.r);
    let d = [b.p[0] - a.p[0], b.p[1] - a.p[1], b.p[2] - a.p[2]];
    LPose {
        r: mat3_mul(&rt, &b.r),
        p: mat3_vec(&rt, &d),
    }
}

/// [`EdgeErrorTerms::of_relative`] in lanes, in nalgebra's order:
/// `sin θ = ‖sk(R)∨‖`, `cos θ = ((0 + r₀₀ + r₁₁ + r₂₂) − 1) · 0.5` clamped
/// to `[−1, 1]` (`f64::clamp`: NaN stays), `‖p − d‖`, `‖p‖`, each norm
/// `√(0 + (x² + y² + z²))`.
#[inline(always)]
fn error_lanes(g: &LPose, d: &[L; 3]) -> [L; 4] {
    let (zero, half) = (L::splat(0.0), L::splat(0.5));
    let norm = |v: [L; 3]| (zero + (v[0] * v[0] + v[1] * v[1] + v[2] * v[2])).sqrt();
    let r = &g.r;
    let sk = [
        half * (r[2][1] - r[1][2]),
        half * (r[0][2] - r[2][0]),
        half * (r[1][0] - r[0][1]),
    ];
    let tr = ((zero + r[0][0]) + r[1][1]) + r[2][2];
    let mut c = (tr - L::splat(1.0)) * half;
    for x in &mut c.0 {
        *x = x.clamp(-1.0, 1.0);
    }
    let p = g.p;
    let pd = [p[0] - d[0], p[1] - d[1], p[2] - d[2]];
    [norm(sk), c, norm(pd), norm(p)]
}

/// Up to four pose-law edges rendered, reconstructed and through the law
/// in one lane group ([`RenderBatch`] and [`ReconLawBatch`] fused): the
/// render's image values are the reconstruction's image lanes, with no
/// [`crate::features::Frame`] written and read back, and the sensor pose
/// is packed once for the render and the law. Each edge is what
/// `capture_points_into`, then `reconstruct` and [`pose_law_edge`] give
/// it, bit for bit on every lane: [`Self::render`] (which hands a lane
/// off the render's common path, or every lane when there is pixel
/// noise, to the caller for its frame's image), then [`Self::flush`].
pub struct RenderLawBatch<T: Copy> {
    /// The reconstruction and the law; a tag's flags: its frame is invalid
    /// (not measured, `e_e = 0`), its lane.
    law: ReconLawBatch<(T, bool, usize)>,
    /// `g_wi`, `g_wj` and `g_ij = g_wi⁻¹ g_wj` (body j in i's body frame;
    /// `g_is` is the law's sensor).
    gi: LPose,
    gj: LPose,
    g: LPose,
    rim: L,
    physical: [bool; LANES],
    /// The true edge errors' `sin θ, cos θ`, position and distance.
    errors: [L; 4],
}

/// By hand and inline, as [`ReconLawBatch`]'s.
impl<T: Copy> Default for RenderLawBatch<T> {
    #[inline(always)]
    fn default() -> Self {
        let g = LPose::default();
        RenderLawBatch {
            law: ReconLawBatch::default(),
            gi: g,
            gj: g,
            g,
            rim: L::default(),
            physical: [false; LANES],
            errors: [L::default(); 4],
        }
    }
}

impl<T: Copy> RenderLawBatch<T> {
    /// Whether an edge of this camera can join the pending group (it is
    /// not full and of the same kind); else [`Self::render`] and
    /// [`Self::flush`] first.
    pub fn fits(&self, camera: &crate::camera::Lens) -> bool {
        self.law.fits(&camera.model)
    }

    /// Adds an edge: its true relative pose `g_ij = g_wi⁻¹ g_wj` and
    /// error ([`EdgeErrorTerms::of_relative`] with the bias `d`), its
    /// render from `g_is` (the sensor) and `g_ij`, the reconstruction from
    /// that image with `estimate`, then the law of `(sensor, estimate, d,
    /// e_e, gains)`; `false` (nothing added) unless [`renders_in_lanes`]
    /// and the group [`Self::fits`] it.
    #[must_use]
    #[inline]
    pub fn push(
        &mut self,
        tag: T,
        camera: &crate::camera::Lens,
        (g_wi, g_wj): (&Pose, &Pose),
        (sensor, estimate, d): (&Pose, &Pose, &Vec3),
        points: &FeaturePoints,
        gains: &Gains,
    ) -> bool {
        if !(self.fits(camera) && renders_in_lanes(camera, points)) {
            return false;
        }
        let law = &mut self.law;
        law.kind = Some(kind(&camera.model));
        let l = law.n;
        law.image[l] = true;
        let lanes = (&mut law.est, &mut law.pts, &mut law.cam);
        set_edge_lane(lanes, l, &camera.model, estimate, points);
        (self.physical[l], self.rim.0[l]) = mirror(camera);
        set_lane(&mut self.gi, l, g_wi);
        set_lane(&mut self.gj, l, g_wj);
        law.set_law(l, (tag, false, l), sensor, d, gains);
        true
    }

    /// Renders the pending edges into their image lanes. A lane the
    /// render hands back (see [`RenderBatch`]) goes to `image(tag, None)`,
    /// which returns its frame's image as the scalar path captures it
    /// (`None`: the frame is invalid); with `noise`, every other lane goes
    /// to `image(tag, Some(values))`, which returns its values with the
    /// pixel noise added. Then [`Self::flush`].
    pub fn render(
        &mut self,
        noise: bool,
        mut image: impl FnMut(T, Option<&[f64; 2 * POINTS]>) -> Option<Image>,
    ) {
        let n = self.law.n;
        let Some(kind) = self.law.kind.filter(|_| n > 0) else {
            return;
        };
        let ok = self.render_kernel(kind);
        if !noise && ok[..n].iter().all(|&ok| ok) {
            return;
        }
        for (l, &ok) in ok.iter().enumerate().take(n) {
            let Some((tag, _, _)) = self.law.tags[l] else {
                continue;
            };
            let values: [f64; 2 * POINTS] = std::array::from_fn(|k| self.law.img[k].0[l]);
            let frame = match (ok, noise) {
                (true, false) => continue,
                (true, true) => image(tag, Some(&values)),
                (false, _) => image(tag, None),
            };
            match frame.filter(|img| img.points() == POINTS) {
                Some(img) => {
                    for (x, v) in self.law.img.iter_mut().zip(img.as_slice()) {
                        x.0[l] = *v;
                    }
                }
                None => {
                    // Not measured: the law takes `e_e = 0`, the
                    // controller stores it so (`set_image_reconstruction`).
                    debug_assert!(frame.is_none(), "a render of 4 points images 4");
                    let law = &mut self.law;
                    law.image[l] = false;
                    law.e_e.iter_mut().for_each(|x| x.0[l] = 0.0);
                    law.tags[l] = Some((tag, true, l));
                }
            }
        }
    }

    avx_twin! {
        /// [`render_group`] of every lane into the image lanes, for AVX-512 or AVX when
        /// the CPU has it (`avx_twin`).
        fn render_kernel / render_avx / render_avx512 => render_lanes(&mut self, kind: Kind) -> [bool; LANES]
    }

    #[inline(always)]
    fn render_lanes(&mut self, kind: Kind) -> [bool; LANES] {
        self.g = inv_compose_lanes(&self.gi, &self.gj);
        self.errors = error_lanes(&self.g, &self.law.d);
        let law = &mut self.law;
        let (s, g, cam) = (&law.sensor, &self.g, &law.cam);
        render_group(
            kind,
            s,
            g,
            &law.pts,
            cam,
            self.rim,
            &self.physical,
            &mut law.img,
        )
    }

    /// Reconstructs and computes the law of the rendered edges (after
    /// [`Self::render`]) and hands each to `out` in push order as
    /// [`ReconLawBatch::flush`] does: its tag, `Some(e_e)` (`Some(None)`:
    /// not measured, its frame invalid or its reconstruction off), its
    /// [`PoseLawEdge`], its true error (a lane with a non-finite term
    /// takes the scalar `of_relative`, whose NaNs are the scalar path's)
    /// its `‖e_c‖² + ‖e_e‖²` (`EdgeTerm::of` of the signals it leaves)
    /// and whether its estimate is finite (`Pose::is_finite`, from the
    /// lanes).
    pub fn flush(
        &mut self,
        mut out: impl FnMut(T, Option<Option<&Vec6>>, &PoseLawEdge, &EdgeErrorTerms, f64, bool),
    ) {
        let d = L::zero_or_nan;
        let [s, c, p, q] = self.errors;
        let finite = (d(s) + d(c) + d(p) + d(q)).finite();
        let (errors, gi, gj) = (&self.errors, &self.gi, &self.gj);
        // A copy: the law's lanes are flushed below.
        let bias = self.law.d;
        let error = |l: usize| {
            if finite[l] {
                EdgeErrorTerms {
                    sin: errors[0].0[l],
                    cos: errors[1].0[l],
                    position: errors[2].0[l],
                    distance: errors[3].0[l],
                }
            } else {
                let g_ij = lane_pose(gi, l).inv_compose(&lane_pose(gj, l));
                EdgeErrorTerms::of_relative(&g_ij, &Vec3::from_fn(|i, _| bias[i].0[l]))
            }
        };
        self.law.flush_x2(|(tag, invalid, l), e_e, r, x2, est| {
            // An invalid frame's `e_e` lanes are zeros (`Self::render`).
            let e_e = if invalid { Some(None) } else { e_e };
            out(tag, e_e, r, &error(l), x2, est)
        });
    }
}

/// Each lane kernel's three compilations (`avx_twin`: baseline, AVX,
/// AVX-512 VL) give the same bits on the same inputs, on whichever of them
/// this CPU runs (the `core/tests/lanes.rs` tests compare the dispatched
/// one with the scalar path; these compare the ones it does not pick).
/// The inputs are arbitrary numbers, NaN and ±∞ included: the kernels
/// compute every operation on every lane whatever its value. Results are
/// compared through `{:?}`, which tells every finite bit pattern and the
/// zeros' signs apart and prints every NaN as `NaN` (a NaN's payload may
/// follow the operand order the compiler picked).
#[cfg(all(test, target_arch = "x86_64"))]
mod twins {
    use super::*;

    /// xorshift64*: deterministic, no dependency.
    struct Numbers(u64);

    impl Numbers {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let u = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
            match u % 64 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => -f64::INFINITY,
                3 => 0.0,
                4 => -0.0,
                // Small values (the exponentials' series branch) and ordinary ones.
                5..=12 => ((u >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 1e-7,
                _ => ((u >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 4.0,
            }
        }
        fn l(&mut self) -> L {
            L(std::array::from_fn(|_| self.next()))
        }
        fn ls<const N: usize>(&mut self) -> [L; N] {
            std::array::from_fn(|_| self.l())
        }
        fn pose(&mut self) -> LPose {
            LPose {
                r: std::array::from_fn(|_| self.ls()),
                p: self.ls(),
            }
        }
        fn flags(&mut self) -> [bool; LANES] {
            std::array::from_fn(|_| self.next() > 0.0)
        }
    }

    /// `$b`'s kernel in compilation `$isa` (0 baseline, 1 AVX, 2 AVX-512
    /// VL), named by its three methods.
    macro_rules! twin {
        ($isa:expr, $b:ident . $lanes:ident / $avx:ident / $avx512:ident ($($a:expr),*)) => {
            // SAFETY: `same_on_every_twin` asks for a twin only where the
            // CPU has its features.
            unsafe {
                match $isa {
                    0 => $b.$lanes($($a),*),
                    1 => $b.$avx($($a),*),
                    _ => $b.$avx512($($a),*),
                }
            }
        };
    }

    const CASES: u64 = 300;
    const KINDS: [Kind; 2] = [Kind::Pinhole, Kind::Panoramic];

    /// `run(seed, isa)` with `isa` 0 (baseline), 1 (AVX), 2 (AVX-512 VL)
    /// equal on every seed, for each compilation the CPU can run.
    fn same_on_every_twin(run: impl Fn(u64, u8) -> String) {
        let avx = std::is_x86_feature_detected!("avx");
        let avx512 = std::is_x86_feature_detected!("avx512vl");
        for seed in 1..=CASES {
            let base = run(seed, 0);
            if avx {
                assert_eq!(run(seed, 1), base, "AVX twin, case {seed}");
            }
            if avx512 {
                assert_eq!(run(seed, 2), base, "AVX-512 twin, case {seed}");
            }
        }
    }

    #[test]
    fn the_reconstruction_is_the_same_in_every_compilation() {
        same_on_every_twin(|seed, isa| {
            let mut n = Numbers(seed);
            let mut b = Batch::<()>::default();
            (b.est, b.pts, b.img, b.cam) =
                (n.pose(), [n.ls(), n.ls(), n.ls(), n.ls()], n.ls(), n.ls());
            let kind = KINDS[seed as usize % 2];
            let out = twin!(isa, b.solve_lanes / solve_avx / solve_avx512(kind));
            format!("{out:?}")
        });
    }

    #[test]
    fn the_motion_is_the_same_in_every_compilation() {
        same_on_every_twin(|seed, isa| {
            let mut n = Numbers(seed);
            let mut b = MotionBatch::<()>::default();
            (b.xl, b.g, b.xr) = (n.ls(), n.pose(), n.ls());
            (b.sensor, b.v, b.h) = (n.pose(), n.ls(), n.l());
            let left = [Update::Plant, Update::Observer, Update::ObserverOf][seed as usize % 3];
            let ok = twin!(isa, b.motion_lanes / motion_avx / motion_avx512(left));
            format!("{ok:?} {:?}", b.out)
        });
    }

    #[test]
    fn the_pose_law_and_its_reconstruction_are_the_same_in_every_compilation() {
        same_on_every_twin(|seed, isa| {
            let mut n = Numbers(seed);
            let mut b = ReconLawBatch::<()>::default();
            (b.est, b.pts, b.img, b.cam) =
                (n.pose(), [n.ls(), n.ls(), n.ls(), n.ls()], n.ls(), n.ls());
            (b.sensor, b.d, b.e_e, b.k) = (n.pose(), n.ls(), n.ls(), n.ls());
            let kind = KINDS[seed as usize % 2];
            let (solved, ok) = (
                twin!(isa, b.solve_lanes / solve_avx / solve_avx512(kind)),
                twin!(isa, b.law_lanes / law_avx / law_avx512()),
            );
            format!("{solved:?} {ok:?} {:?}", b.r)
        });
    }

    #[test]
    fn the_render_is_the_same_in_every_compilation() {
        same_on_every_twin(|seed, isa| {
            let mut n = Numbers(seed);
            let mut b = RenderBatch::<()>::default();
            (b.cam, b.rim, b.physical) = (n.ls(), n.l(), n.flags());
            (b.s, b.g, b.pts) = (n.pose(), n.pose(), [n.ls(), n.ls(), n.ls(), n.ls()]);
            let kind = KINDS[seed as usize % 2];
            let out = twin!(isa, b.render_lanes / render_avx / render_avx512(kind));
            format!("{out:?}")
        });
    }

    #[test]
    fn the_render_into_the_law_is_the_same_in_every_compilation() {
        same_on_every_twin(|seed, isa| {
            let mut n = Numbers(seed);
            let mut b = RenderLawBatch::<()>::default();
            (b.gi, b.gj, b.rim, b.physical) = (n.pose(), n.pose(), n.l(), n.flags());
            let law = &mut b.law;
            (law.sensor, law.pts, law.cam, law.d) =
                (n.pose(), [n.ls(), n.ls(), n.ls(), n.ls()], n.ls(), n.ls());
            let kind = KINDS[seed as usize % 2];
            let ok = twin!(isa, b.render_lanes / render_avx / render_avx512(kind));
            format!("{ok:?} {:?} {:?} {:?}", b.g, b.errors, b.law.img)
        });
    }
}
