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
use crate::reconstruction::reconstruct;
use crate::se3::{Pose, Vec3, Vec6};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Edges per lane group.
pub const LANES: usize = 4;
/// Feature points per edge the batch takes (the thesis' targets carry 4;
/// other counts go through the scalar path).
pub const POINTS: usize = 4;

/// One `f64` per edge of a lane group; element-wise IEEE operations (the
/// compiler maps them to SIMD registers).
#[derive(Clone, Copy, Debug)]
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
pub struct Batch<T: Copy> {
    kind: Option<Kind>,
    n: usize,
    tags: [Option<T>; LANES],
    /// `R̄` row-major, `p̄`, the points in the target frame, the image, `λ, a, b`.
    r: [[L; 3]; 3],
    p: [L; 3],
    pts: [[L; 3]; POINTS],
    img: [L; 2 * POINTS],
    cam: [L; 3],
}

impl<T: Copy> Default for Batch<T> {
    fn default() -> Self {
        let z = L::splat(0.0);
        Batch {
            kind: None,
            n: 0,
            tags: [None; LANES],
            r: [[z; 3]; 3],
            p: [z; 3],
            pts: [[z; 3]; POINTS],
            img: [z; 2 * POINTS],
            cam: [z; 3],
        }
    }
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
        for (i, row) in self.r.iter_mut().enumerate() {
            for (j, x) in row.iter_mut().enumerate() {
                x.0[l] = estimate.r[(i, j)];
            }
        }
        for (i, x) in self.p.iter_mut().enumerate() {
            x.0[l] = estimate.p[i];
        }
        for (dst, src) in self.pts.iter_mut().zip(points.as_slice()) {
            for (i, x) in dst.iter_mut().enumerate() {
                x.0[l] = src[i];
            }
        }
        for (x, v) in self.img.iter_mut().zip(image.as_slice()) {
            x.0[l] = *v;
        }
        let (lambda, a, b) = match *model {
            CameraModel::Pinhole { lambda } => (lambda, 0.0, 0.0),
            CameraModel::Panoramic { lambda, a, b } => (lambda, a, b),
        };
        self.cam[0].0[l] = lambda;
        self.cam[1].0[l] = a;
        self.cam[2].0[l] = b;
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
                Some(Vec6::from_fn(|i, _| x[i].0[l]))
            } else {
                self.scalar(kind, l)
            };
            out(tag, e_e);
        }
    }

    fn copy_lane(&mut self, from: usize, to: usize) {
        let mut each = |x: &mut L| x.0[to] = x.0[from];
        self.r.iter_mut().flatten().for_each(&mut each);
        self.p.iter_mut().for_each(&mut each);
        self.pts.iter_mut().flatten().for_each(&mut each);
        self.img.iter_mut().for_each(&mut each);
        self.cam.iter_mut().for_each(&mut each);
    }

    /// The scalar [`reconstruct`] of lane `l` (the inputs are exact copies).
    fn scalar(&self, kind: Kind, l: usize) -> Option<Vec6> {
        let model = match kind {
            Kind::Pinhole => CameraModel::Pinhole {
                lambda: self.cam[0].0[l],
            },
            Kind::Panoramic => CameraModel::Panoramic {
                lambda: self.cam[0].0[l],
                a: self.cam[1].0[l],
                b: self.cam[2].0[l],
            },
        };
        let mut est = Pose::identity();
        for i in 0..3 {
            for j in 0..3 {
                est.r[(i, j)] = self.r[i][j].0[l];
            }
            est.p[i] = self.p[i].0[l];
        }
        let pts: [Vec3; POINTS] =
            std::array::from_fn(|k| Vec3::from_fn(|i, _| self.pts[k][i].0[l]));
        let img: [f64; 2 * POINTS] = std::array::from_fn(|k| self.img[k].0[l]);
        let (Some(pts), Some(img)) = (FeaturePoints::new(&pts), Image::from_slice(&img)) else {
            return None; // unreachable: POINTS fits both
        };
        reconstruct(&model, &est, &pts, &img)
    }

    /// [`Self::solve_lanes`] compiled for AVX when the CPU has it (a lane
    /// group in one 256-bit register instead of two SSE2 ones, half the
    /// register spills), else for the baseline. Only the instruction
    /// encoding differs: IEEE `+ − × ÷ √` round the same in both, and
    /// neither enables fused multiply-add, so the bits are the same.
    fn solve(&self, kind: Kind) -> ([L; 6], [bool; LANES]) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX (checked just above).
            return unsafe { self.solve_avx(kind) };
        }
        self.solve_lanes(kind)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx")]
    unsafe fn solve_avx(&self, kind: Kind) -> ([L; 6], [bool; LANES]) {
        self.solve_lanes(kind)
    }

    /// The common path of [`reconstruct`] in lanes: the normal equations,
    /// Cholesky and solve. `ok[l]` = lane `l` stayed on it (every point
    /// imageable, every pivot positive, a finite result).
    #[inline(always)]
    fn solve_lanes(&self, kind: Kind) -> ([L; 6], [bool; LANES]) {
        let zero = L::splat(0.0);
        let mut ok = [true; LANES];
        let mut jtj = [[zero; 6]; 6];
        let mut jtr = [zero; 6];
        let [lambda, a, b] = self.cam;
        for (k, p) in self.pts.iter().enumerate() {
            let q = mat3_vec(&self.r, p);
            let q = [q[0] + self.p[0], q[1] + self.p[1], q[2] + self.p[2]];
            ok = and(ok, and(q[0].finite(), and(q[1].finite(), q[2].finite())));
            let (uv, jac) = match kind {
                Kind::Pinhole => {
                    ok = and(ok, q[2].gt(L::splat(PINHOLE_MIN_DEPTH)));
                    pinhole(lambda, &q)
                }
                Kind::Panoramic => {
                    let (valid, uv, jac) = panoramic(lambda, a, b, &q);
                    ok = and(ok, valid);
                    (uv, jac)
                }
            };
            // a = ∂f/∂q R̄ (nalgebra's gemm: per column, gemv).
            let r3 = &self.r;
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
            let r = [self.img[2 * k] - uv[0], self.img[2 * k + 1] - uv[1]];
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
        cholesky_solve6(&mut jtj, &mut jtr, &mut ok);
        for v in &jtr {
            ok = and(ok, v.finite());
        }
        (jtr, ok)
    }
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
