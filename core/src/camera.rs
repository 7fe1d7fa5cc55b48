//! Camera models: pinhole (2.5) and panoramic (2.8), their analytic
//! Jacobians `∂f/∂p`, and the validity test: what the (finite, physical)
//! mirror reflects and the field of view. The mirror test is derived in
//! docs/camera.md.

use crate::se3::{Pose, Vec3};
use nalgebra::Matrix2x3;

/// Image-plane Jacobian of one feature point.
pub type PointJacobian = Matrix2x3<f64>;

#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraModel {
    /// `f = (λ/z) [x, y]` (2.5).
    Pinhole { lambda: f64 },
    /// Hyperbolic-mirror panoramic camera (2.8), mirror parameters `a, b`.
    Panoramic { lambda: f64, a: f64, b: f64 },
}

/// A mounted camera: model, sensor-frame pose in the body (`g_is`) and an
/// optional field-of-view half angle around the optical / mirror axis.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub model: CameraModel,
    /// Mounting pose of the camera frame in the body, `g_ic`.
    pub mount: Pose,
    /// Half angle (rad) of the cone around the sensor z axis that is seen;
    /// `None` = the model's physical limit only.
    pub fov_half_angle: Option<f64>,
    /// Panoramic only: which points the mirror images (ignored for pinhole).
    pub mirror: Mirror,
}

/// What a panoramic camera's mirror images (docs/camera.md).
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mirror {
    /// The real mirror: a point is imaged iff its reflection point `h = c q`
    /// exists, `c ∈ (0, 1)` (2.8), and lies within the rim, `c ρ ≤ rim_radius`
    /// (`ρ` the point's distance from the mirror axis).
    Physical { rim_radius: f64 },
    /// (2.8) evaluated wherever it is defined, also through the
    /// hyperboloid's second sheet and beyond the rim: an idealisation
    /// (the thesis' ch. 4 simulation needs it).
    Unbounded,
}

/// Rim radius (m) of the default mirror: a 60 mm mirror for the thesis'
/// `a = 0.0281, b = 0.0234` (docs/camera.md): it sees up to 16.9° above the
/// horizon, and its rim fills a 40° lens at the second focus.
pub const DEFAULT_RIM_RADIUS: f64 = 0.03;

impl Default for Mirror {
    fn default() -> Self {
        Mirror::Physical {
            rim_radius: DEFAULT_RIM_RADIUS,
        }
    }
}

/// Points closer than this to the pinhole's image plane are not imaged.
pub const PINHOLE_MIN_DEPTH: f64 = 1e-3;

impl CameraModel {
    /// Focal distance of the mirror, `d = √(a² + b²)` (0 for pinhole).
    pub fn mirror_d(&self) -> f64 {
        match *self {
            CameraModel::Pinhole { .. } => 0.0,
            CameraModel::Panoramic { a, b, .. } => (a * a + b * b).sqrt(),
        }
    }

    /// Pose of the sensor frame in the camera frame: identity for pinhole,
    /// the mirror frame `g_cm = (I, [0,0,2d])` for panoramic (design.md §2).
    pub fn sensor_in_camera(&self) -> Pose {
        match self {
            CameraModel::Pinhole { .. } => Pose::identity(),
            CameraModel::Panoramic { .. } => {
                Pose::translation(Vec3::new(0.0, 0.0, 2.0 * self.mirror_d()))
            }
        }
    }

    /// The mirror coefficient `c` of `h = c q` (2.8) in the factored form
    /// `c = b² / (a‖q‖ − d z)` (the denominator of (2.8) is
    /// `(a‖q‖ − d z)(a‖q‖ + d z)`), which is also defined on the lower cone
    /// where (2.8)'s fraction is 0/0. `None` for pinhole and on the upper
    /// cone `a‖q‖ = d z`, where (2.8) is singular.
    pub fn mirror_c(&self, q: &Vec3) -> Option<f64> {
        match *self {
            CameraModel::Pinhole { .. } => None,
            CameraModel::Panoramic { a, b, .. } => {
                let k = a * q.norm() - self.mirror_d() * q.z;
                (k != 0.0).then(|| b * b / k)
            }
        }
    }

    /// Panoramic: elevation (rad, from the horizon of the mirror frame) of
    /// the rim point `(R, 0, z_R)`, `z_R = −d + a √(1 + R²/b²)` (2.7): the
    /// highest direction a mirror of rim radius `R` images (docs/camera.md).
    pub fn rim_elevation(&self, rim_radius: f64) -> Option<f64> {
        match *self {
            CameraModel::Pinhole { .. } => None,
            CameraModel::Panoramic { a, b, .. } => {
                let z = -self.mirror_d() + a * (1.0 + (rim_radius / b).powi(2)).sqrt();
                Some(z.atan2(rim_radius))
            }
        }
    }

    /// Whether the real mirror of rim radius `rim_radius` reflects `q` into
    /// the camera: `c ∈ (0, 1)` and `c ρ ≤ rim_radius` (docs/camera.md),
    /// written without division, `k = a‖q‖ − d z`: `k > b²` and
    /// `b² ρ ≤ rim_radius · k`. Always true for pinhole.
    pub fn mirror_reflects(&self, q: &Vec3, rim_radius: f64) -> bool {
        match *self {
            CameraModel::Pinhole { .. } => true,
            CameraModel::Panoramic { a, b, .. } => {
                let k = a * q.norm() - self.mirror_d() * q.z;
                let rho = (q.x * q.x + q.y * q.y).sqrt();
                k > b * b && b * b * rho <= rim_radius * k
            }
        }
    }

    /// Whether the model's formula is defined (and well conditioned) at a
    /// point of the sensor frame.
    pub fn is_valid(&self, q: &Vec3) -> bool {
        if !(q.x.is_finite() && q.y.is_finite() && q.z.is_finite()) {
            return false;
        }
        match *self {
            CameraModel::Pinhole { .. } => q.z > PINHOLE_MIN_DEPTH,
            CameraModel::Panoramic { a, b, .. } => {
                let den = a * a * (q.x * q.x + q.y * q.y) - b * b * q.z * q.z;
                // Keep a margin off the cone itself: (2.8) is singular there,
                // and off the mirror axis, where the image is a point.
                q.x * q.x + q.y * q.y > 1e-18 * q.norm_squared()
                    && den.abs() > 1e-9 * (a * a + b * b) * q.norm_squared()
                    && {
                        let c = self.panoramic_c(q);
                        (2.0 * self.mirror_d() + c * q.z).abs() > 1e-12
                    }
            }
        }
    }

    fn panoramic_c(&self, q: &Vec3) -> f64 {
        match *self {
            CameraModel::Panoramic { a, b, .. } => {
                let d = (a * a + b * b).sqrt();
                let n = q.norm();
                b * b * (d * q.z + a * n) / (a * a * (q.x * q.x + q.y * q.y) - b * b * q.z * q.z)
            }
            CameraModel::Pinhole { .. } => 0.0,
        }
    }

    /// Image coordinates of a point in the sensor frame. Call only on valid points.
    pub fn project(&self, q: &Vec3) -> [f64; 2] {
        match *self {
            CameraModel::Pinhole { lambda } => {
                let s = lambda / q.z;
                [s * q.x, s * q.y]
            }
            CameraModel::Panoramic { lambda, .. } => {
                let c = self.panoramic_c(q);
                let s = lambda * c / (2.0 * self.mirror_d() + c * q.z);
                [s * q.x, s * q.y]
            }
        }
    }

    /// `f(q)` and `∂f/∂q` of a point, `None` where [`Self::is_valid`] is
    /// false: validity, projection and Jacobian fused for the
    /// reconstruction's hot path (one `‖q‖`, one `c` and one `2d + c z` per
    /// point instead of two). The same operations in the same order as
    /// `is_valid` then [`Self::project_with_jacobian`]: bit-identical.
    #[inline]
    pub fn valid_projection_jacobian(&self, q: &Vec3) -> Option<([f64; 2], PointJacobian)> {
        if !(q.x.is_finite() && q.y.is_finite() && q.z.is_finite()) {
            return None;
        }
        match *self {
            CameraModel::Pinhole { .. } => {
                if q.z > PINHOLE_MIN_DEPTH {
                    Some(self.project_with_jacobian(q))
                } else {
                    None
                }
            }
            CameraModel::Panoramic { lambda, a, b } => {
                let m = Panoramic::at(a, b, q)?;
                Some(m.project_with_jacobian(lambda, a, b, q))
            }
        }
    }

    /// Analytic `∂f/∂q` at a point of the sensor frame.
    pub fn jacobian(&self, q: &Vec3) -> PointJacobian {
        self.project_with_jacobian(q).1
    }

    /// `f(q)` and `∂f/∂q` together, sharing the intermediate terms (the hot
    /// path of the reconstruction). `f` is bit-identical to [`Self::project`].
    pub fn project_with_jacobian(&self, q: &Vec3) -> ([f64; 2], PointJacobian) {
        match *self {
            CameraModel::Pinhole { lambda } => {
                let iz = 1.0 / q.z;
                let s = lambda * iz;
                let sp = lambda / q.z;
                let f = [sp * q.x, sp * q.y];
                (
                    f,
                    PointJacobian::new(s, 0.0, -s * q.x * iz, 0.0, s, -s * q.y * iz),
                )
            }
            CameraModel::Panoramic { lambda, a, b } => {
                Panoramic::terms(a, b, q).project_with_jacobian(lambda, a, b, q)
            }
        }
    }
}

/// The shared terms of (2.8) at one point: `d = √(a² + b²)`, `‖q‖`, the
/// numerator and denominator of `c`, `c` and `w = 2d + c z`, each computed
/// once and exactly as [`CameraModel::is_valid`], [`CameraModel::project`]
/// and [`Camera::sees`] compute them (so fused callers are bit-identical).
#[derive(Clone, Copy)]
struct Panoramic {
    d: f64,
    n: f64,
    num: f64,
    den: f64,
    c: f64,
    w: f64,
}

impl Panoramic {
    #[inline]
    fn terms(a: f64, b: f64, q: &Vec3) -> Self {
        let d = (a * a + b * b).sqrt();
        let n = q.norm();
        let num = b * b * (d * q.z + a * n);
        let den = a * a * (q.x * q.x + q.y * q.y) - b * b * q.z * q.z;
        let c = num / den;
        let w = 2.0 * d + c * q.z;
        Panoramic {
            d,
            n,
            num,
            den,
            c,
            w,
        }
    }

    /// The terms at a finite `q`, `None` where `is_valid` is false.
    #[inline]
    fn at(a: f64, b: f64, q: &Vec3) -> Option<Self> {
        let ns = q.norm_squared();
        let r2 = q.x * q.x + q.y * q.y;
        let t = Panoramic::terms(a, b, q);
        (r2 > 1e-18 * ns && t.den.abs() > 1e-9 * (a * a + b * b) * ns && t.w.abs() > 1e-12)
            .then_some(t)
    }

    #[inline]
    fn project(&self, lambda: f64, q: &Vec3) -> [f64; 2] {
        let sf = lambda * self.c / self.w;
        [sf * q.x, sf * q.y]
    }

    #[inline]
    fn project_with_jacobian(
        &self,
        lambda: f64,
        a: f64,
        b: f64,
        q: &Vec3,
    ) -> ([f64; 2], PointJacobian) {
        let Panoramic {
            d,
            n,
            num,
            den,
            c,
            w,
        } = *self;
        // ∇c = (∇N·D − N·∇D)/D².
        let dnum = Vec3::new(a * q.x / n, a * q.y / n, d + a * q.z / n) * (b * b);
        let dden = Vec3::new(2.0 * a * a * q.x, 2.0 * a * a * q.y, -2.0 * b * b * q.z);
        let dc = (dnum * den - dden * num) / (den * den);
        // f = λ s [x, y] with s = c / (2d + c z).
        let s = c / w;
        let dw = dc * q.z + Vec3::new(0.0, 0.0, c);
        let ds = (dc * w - dw * c) / (w * w);
        let f = self.project(lambda, q);
        let j = PointJacobian::new(
            lambda * (q.x * ds.x + s),
            lambda * q.x * ds.y,
            lambda * q.x * ds.z,
            lambda * q.y * ds.x,
            lambda * (q.y * ds.y + s),
            lambda * q.y * ds.z,
        );
        (f, j)
    }
}

/// What the render in lanes reads of a [`Camera`] (`crate::lanes::RenderBatch`):
/// its model, field of view and mirror, 64 bytes without the mount pose.
/// The simulator keeps one per body, contiguous, instead of reading three
/// cache lines of each 576-byte body model a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lens {
    pub model: CameraModel,
    pub fov_half_angle: Option<f64>,
    pub mirror: Mirror,
}

impl Camera {
    /// The parts of this camera the render in lanes reads.
    pub fn lens(&self) -> Lens {
        Lens {
            model: self.model,
            fov_half_angle: self.fov_half_angle,
            mirror: self.mirror,
        }
    }

    pub fn new(model: CameraModel, mount: Pose) -> Self {
        Camera {
            model,
            mount,
            fov_half_angle: None,
            mirror: Mirror::default(),
        }
    }

    /// `g_is = g_ic g_cs`: the sensor frame in the body frame.
    pub fn sensor_pose(&self) -> Pose {
        self.mount.compose(&self.model.sensor_in_camera())
    }

    /// The image `f(q)` of a sensor-frame point, `None` unless the camera
    /// [`sees`](Self::sees) it: the render's test and projection fused, the
    /// terms of (2.8) computed once. Bit-identical to `sees` then `project`.
    #[inline]
    pub fn image_of(&self, q: &Vec3) -> Option<[f64; 2]> {
        let CameraModel::Panoramic { lambda, a, b } = self.model else {
            return self.sees(q).then(|| self.model.project(q));
        };
        if !(q.x.is_finite() && q.y.is_finite() && q.z.is_finite()) {
            return None;
        }
        let t = Panoramic::at(a, b, q)?;
        if let Mirror::Physical { rim_radius } = self.mirror {
            // `mirror_reflects` with the shared ‖q‖ and d.
            let k = a * t.n - t.d * q.z;
            let rho = (q.x * q.x + q.y * q.y).sqrt();
            if !(k > b * b && b * b * rho <= rim_radius * k) {
                return None;
            }
        }
        if let Some(half) = self.fov_half_angle {
            let n = t.n;
            if !(n > 0.0 && (q.z / n).clamp(-1.0, 1.0).acos() <= half) {
                return None;
            }
        }
        Some(t.project(lambda, q))
    }

    /// Whether the camera images a sensor-frame point: the model is defined
    /// there, the mirror reflects it (unless unbounded) and it is in the
    /// field of view.
    pub fn sees(&self, q: &Vec3) -> bool {
        if !self.model.is_valid(q) {
            return false;
        }
        if let Mirror::Physical { rim_radius } = self.mirror {
            if !self.model.mirror_reflects(q, rim_radius) {
                return false;
            }
        }
        match self.fov_half_angle {
            None => true,
            Some(half) => {
                let n = q.norm();
                n > 0.0 && (q.z / n).clamp(-1.0, 1.0).acos() <= half
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd_jacobian(m: &CameraModel, q: &Vec3) -> PointJacobian {
        let mut j = PointJacobian::zeros();
        for k in 0..3 {
            let eps = 1e-6 * (1.0 + q[k].abs());
            let mut qp = *q;
            let mut qm = *q;
            qp[k] += eps;
            qm[k] -= eps;
            let fp = m.project(&qp);
            let fm = m.project(&qm);
            j[(0, k)] = (fp[0] - fm[0]) / (2.0 * eps);
            j[(1, k)] = (fp[1] - fm[1]) / (2.0 * eps);
        }
        j
    }

    #[test]
    fn pinhole_jacobian_matches_finite_differences() {
        let m = CameraModel::Pinhole { lambda: 1.0 };
        for q in [
            Vec3::new(0.3, -0.2, 4.0),
            Vec3::new(-2.0, 1.5, 6.5),
            Vec3::new(0.01, 0.02, 0.5),
        ] {
            let a = m.jacobian(&q);
            let n = fd_jacobian(&m, &q);
            assert!((a - n).norm() < 1e-7 * (1.0 + a.norm()), "{a} vs {n}");
        }
    }

    #[test]
    fn panoramic_jacobian_matches_finite_differences() {
        let m = CameraModel::Panoramic {
            lambda: 400.0,
            a: 0.0281,
            b: 0.0234,
        };
        for q in [
            Vec3::new(5.0, 0.3, -1.0),
            Vec3::new(-3.0, 4.0, 2.0),
            Vec3::new(0.4, 0.1, -0.07),
            Vec3::new(10.0, -10.0, 5.0),
        ] {
            assert!(m.is_valid(&q));
            let a = m.jacobian(&q);
            let n = fd_jacobian(&m, &q);
            assert!((a - n).norm() < 1e-6 * (1.0 + a.norm()), "{a} vs {n}");
        }
    }

    #[test]
    fn fused_projection_equals_project_bit_for_bit() {
        for m in [
            CameraModel::Pinhole { lambda: 1.3 },
            CameraModel::Panoramic {
                lambda: 400.0,
                a: 0.0281,
                b: 0.0234,
            },
        ] {
            let q = Vec3::new(1.7, -0.4, 3.1);
            assert_eq!(m.project_with_jacobian(&q).0, m.project(&q));
        }
    }

    #[test]
    fn pinhole_projects_on_the_image_plane() {
        let m = CameraModel::Pinhole { lambda: 2.0 };
        assert_eq!(m.project(&Vec3::new(1.0, -2.0, 4.0)), [0.5, -1.0]);
        assert!(!m.is_valid(&Vec3::new(1.0, 0.0, -1.0)));
    }

    const THESIS: CameraModel = CameraModel::Panoramic {
        lambda: 400.0,
        a: 0.0281,
        b: 0.0234,
    };

    fn physical() -> Camera {
        Camera::new(THESIS, Pose::identity())
    }

    fn unbounded() -> Camera {
        Camera {
            mirror: Mirror::Unbounded,
            ..physical()
        }
    }

    /// A point at `range` m from the focus, `elev` rad above the horizon.
    fn at(range: f64, elev: f64) -> Vec3 {
        Vec3::new(range * elev.cos(), 0.0, range * elev.sin())
    }

    /// The rim point `(R, 0, z)` of the upper sheet of (2.7):
    /// `z = −d + a √(1 + R²/b²)`.
    fn rim_point(r: f64) -> Vec3 {
        let (a, b, d) = (0.0281f64, 0.0234f64, THESIS.mirror_d());
        Vec3::new(r, 0.0, -d + a * (1.0 + r * r / (b * b)).sqrt())
    }

    /// (2.8)'s own fraction for c, to check the factored form against.
    fn c_thesis(q: &Vec3) -> f64 {
        let (a, b, d) = (0.0281f64, 0.0234f64, THESIS.mirror_d());
        b * b * (d * q.z + a * q.norm()) / (a * a * (q.x * q.x + q.y * q.y) - b * b * q.z * q.z)
    }

    #[test]
    fn factored_mirror_coefficient_is_the_thesis_c_and_puts_h_on_the_mirror() {
        let (a, b, d) = (0.0281f64, 0.0234f64, THESIS.mirror_d());
        for q in [
            Vec3::new(5.0, 0.3, -1.0),
            Vec3::new(-3.0, 4.0, 0.5),
            Vec3::new(0.1, 0.0, -5.0),
            Vec3::new(0.1, 0.2, 5.0),
        ] {
            let c = THESIS.mirror_c(&q).unwrap();
            assert!((c - c_thesis(&q)).abs() < 1e-12 * c.abs().max(1.0), "{q}");
            // h = c q satisfies (2.7).
            let h = q * c;
            let lhs = (h.z + d).powi(2) / (a * a) - (h.x * h.x + h.y * h.y) / (b * b);
            assert!((lhs - 1.0).abs() < 1e-9, "{q}: {lhs}");
        }
    }

    #[test]
    fn upward_blind_cone_is_never_imaged_by_the_physical_mirror() {
        let (phys, unb) = (physical(), unbounded());
        // Above the mirror, inside the cone a‖q‖ < d z (within atan(b/a) =
        // 39.8° of the axis): c < 0, h = c q lies on the second sheet.
        for q in [
            Vec3::new(0.1, 0.0, 5.0),
            at(5.0, 65f64.to_radians()), // the target, 25° off the axis
            Vec3::new(0.0, 0.0, 5.0),    // on the axis
        ] {
            assert!(THESIS.mirror_c(&q).unwrap() < 0.0, "{q}");
            assert!(!phys.sees(&q), "{q}");
        }
        // The unbounded mirror images the off-axis ones (the idealisation).
        assert!(unb.sees(&Vec3::new(0.1, 0.0, 5.0)));
        assert!(unb.sees(&at(5.0, 65f64.to_radians())));
    }

    #[test]
    fn both_sides_of_the_singular_cone_are_blind() {
        // The cone a‖q‖ = d z: c → −∞ inside, +∞ outside (c > 1, beyond the
        // rim): the sign of c changes through its pole, never through 0.
        let chi = (0.0234f64 / 0.0281).atan(); // half angle around the axis
        let elev = std::f64::consts::FRAC_PI_2 - chi;
        let (inside, outside) = (at(5.0, elev + 1e-4), at(5.0, elev - 1e-4));
        assert!(THESIS.mirror_c(&inside).unwrap() < -1.0);
        assert!(THESIS.mirror_c(&outside).unwrap() > 1.0);
        assert!(!physical().sees(&inside) && !physical().sees(&outside));
    }

    #[test]
    fn points_below_the_mirror_and_near_the_horizon_are_imaged() {
        let cam = physical();
        // Below the mirror, even inside the lower cone a²ρ² < b²z² that
        // the old `mirror_cone` option wrongly blanked: 0 < c < 1.
        let steep = Vec3::new(0.1, 0.0, -5.0);
        let c = THESIS.mirror_c(&steep).unwrap();
        assert!(0.0 < c && c < 1.0);
        assert!(cam.sees(&steep));
        for deg in [-60.0, -20.0, -1.0, 0.0, 1.0, 10.0, 16.0] {
            for range in [0.5, 5.0, 50.0] {
                assert!(
                    cam.sees(&at(range, f64::to_radians(deg))),
                    "{deg}° {range} m"
                );
            }
        }
        // On the axis below the mirror h is the vertex, but the image is the
        // centre, where the camera sees itself: not imaged.
        let below = Vec3::new(0.0, 0.0, -5.0);
        assert!(THESIS.mirror_reflects(&below, DEFAULT_RIM_RADIUS));
        assert!(!cam.sees(&below));
        // Radial symmetry: the image direction is the point's azimuth.
        let f = THESIS.project(&Vec3::new(3.0, 4.0, 1.0));
        assert!((f[1] / f[0] - 4.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn the_rim_bounds_the_elevation_and_the_image_is_continuous_up_to_it() {
        let cam = physical();
        let rim = rim_point(DEFAULT_RIM_RADIUS);
        let e_rim = rim.z.atan2(rim.x);
        assert!(
            (e_rim.to_degrees() - 16.9).abs() < 0.05,
            "{}",
            e_rim.to_degrees()
        );
        // The rim's own image radius λ R / (2d + z_h) (2.8 with c q = h).
        let rho_rim = 400.0 * rim.x / (2.0 * THESIS.mirror_d() + rim.z);
        for range in [1.0, 5.0, 20.0] {
            // A point of the ray through a rim point at distance `range`.
            let on = rim * (range / rim.norm());
            let c = THESIS.mirror_c(&on).unwrap();
            assert!((c * on.x - DEFAULT_RIM_RADIUS).abs() < 1e-12);
            for delta in [1e-4, 1e-6] {
                let inside = at(range, e_rim - delta);
                let outside = at(range, e_rim + delta);
                assert!(
                    cam.sees(&inside) && !cam.sees(&outside),
                    "{range} m, {delta}"
                );
                assert!(unbounded().sees(&outside));
                // Finite differences across the rim: the image radius of the
                // last imaged points tends to the rim's image radius, at the
                // rate of its elevation derivative (continuity up to the rim).
                let r = |e: f64| THESIS.project(&at(range, e))[0];
                let slope = (r(e_rim - delta) - r(e_rim - 2.0 * delta)) / delta;
                assert!(slope > 0.0);
                let gap = rho_rim - r(e_rim - delta);
                assert!((gap - slope * delta).abs() < 1e-2 * slope * delta, "{gap}");
            }
        }
        // A larger rim sees higher: the boundary moves with rim_radius.
        let wide = Camera {
            mirror: Mirror::Physical { rim_radius: 0.06 },
            ..cam
        };
        assert!(wide.sees(&at(5.0, e_rim + 0.05)));
    }

    #[test]
    fn the_mirror_surface_is_the_c_equals_1_boundary() {
        let cam = physical();
        // A point of the mirror inside the rim, and points on its ray just
        // outside the mirror (c = 1/t < 1, imaged) and just inside the
        // mirror body (c > 1, not imaged).
        let h = rim_point(0.02);
        for (t, seen) in [
            (1.0 + 1e-6, true),
            (1.5, true),
            (1.0 - 1e-6, false),
            (0.5, false),
        ] {
            let q = h * t;
            let c = THESIS.mirror_c(&q).unwrap();
            assert!((c - 1.0 / t).abs() < 1e-9, "{t}: {c}");
            assert_eq!(cam.sees(&q), seen, "t = {t}");
        }
    }

    #[test]
    fn the_mirror_test_does_not_apply_to_pinholes() {
        let cam = Camera::new(CameraModel::Pinhole { lambda: 1.0 }, Pose::identity());
        assert!(cam.sees(&Vec3::new(0.0, 3.0, 1.0)));
        assert_eq!(cam.model.mirror_c(&Vec3::new(0.0, 3.0, 1.0)), None);
    }

    #[test]
    fn the_singular_cone_itself_is_not_valid() {
        assert!(!THESIS.is_valid(&Vec3::new(2.34, 0.0, 2.81)));
        assert!(THESIS.is_valid(&Vec3::new(5.0, 0.0, 0.0)));
    }

    #[test]
    fn field_of_view_limits_what_the_camera_sees() {
        let mut cam = Camera::new(CameraModel::Pinhole { lambda: 1.0 }, Pose::identity());
        cam.fov_half_angle = Some(30f64.to_radians());
        assert!(cam.sees(&Vec3::new(0.0, 0.5, 1.0)));
        assert!(!cam.sees(&Vec3::new(0.0, 1.0, 1.0)));
    }
}
