//! Camera models: pinhole (2.5) and panoramic (2.8), their analytic
//! Jacobians `∂f/∂p`, and the validity (field-of-view) test.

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
    /// Panoramic only: treat points inside the mirror cone
    /// `a²(x²+y²) ≤ b²z²` as not imaged (design.md §2's physical limit). Off by
    /// default: the thesis' simulation uses (2.8) everywhere it is defined,
    /// and ch4's desired biases sit within a few degrees of the cone.
    pub mirror_cone: bool,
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

    /// Whether `q` lies outside the mirror cone `a²(x²+y²) > b²z²` (always
    /// true for pinhole).
    pub fn outside_mirror_cone(&self, q: &Vec3) -> bool {
        match *self {
            CameraModel::Pinhole { .. } => true,
            CameraModel::Panoramic { a, b, .. } => {
                a * a * (q.x * q.x + q.y * q.y) > b * b * q.z * q.z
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
                let d = (a * a + b * b).sqrt();
                let n = q.norm();
                let num = b * b * (d * q.z + a * n);
                let den = a * a * (q.x * q.x + q.y * q.y) - b * b * q.z * q.z;
                let c = num / den;
                // ∇c = (∇N·D − N·∇D)/D².
                let dnum = Vec3::new(a * q.x / n, a * q.y / n, d + a * q.z / n) * (b * b);
                let dden = Vec3::new(2.0 * a * a * q.x, 2.0 * a * a * q.y, -2.0 * b * b * q.z);
                let dc = (dnum * den - dden * num) / (den * den);
                // f = λ s [x, y] with s = c / (2d + c z).
                let w = 2.0 * d + c * q.z;
                let s = c / w;
                let dw = dc * q.z + Vec3::new(0.0, 0.0, c);
                let ds = (dc * w - dw * c) / (w * w);
                let sf = lambda * c / (2.0 * d + c * q.z);
                let f = [sf * q.x, sf * q.y];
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
    }
}

impl Camera {
    pub fn new(model: CameraModel, mount: Pose) -> Self {
        Camera {
            model,
            mount,
            fov_half_angle: None,
            mirror_cone: false,
        }
    }

    /// `g_is = g_ic g_cs`: the sensor frame in the body frame.
    pub fn sensor_pose(&self) -> Pose {
        self.mount.compose(&self.model.sensor_in_camera())
    }

    /// Physical validity and field-of-view test for a sensor-frame point.
    pub fn sees(&self, q: &Vec3) -> bool {
        if !self.model.is_valid(q) || (self.mirror_cone && !self.model.outside_mirror_cone(q)) {
            return false;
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

    #[test]
    fn panoramic_rejects_points_inside_the_mirror_cone_when_asked() {
        let m = CameraModel::Panoramic {
            lambda: 400.0,
            a: 0.0281,
            b: 0.0234,
        };
        let mut cam = Camera::new(m, Pose::identity());
        let steep = Vec3::new(0.1, 0.0, -5.0);
        assert!(
            !m.is_valid(&Vec3::new(2.34, 0.0, 2.81)),
            "singular on the cone itself"
        );
        assert!(cam.sees(&steep));
        cam.mirror_cone = true;
        assert!(!cam.sees(&steep));
        assert!(cam.sees(&Vec3::new(5.0, 0.0, 0.0)));
        assert!(m.is_valid(&Vec3::new(5.0, 0.0, 0.0)));
        // Radial symmetry: the image direction is the point's azimuth.
        let f = m.project(&Vec3::new(3.0, 4.0, 1.0));
        assert!((f[1] / f[0] - 4.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn field_of_view_limits_what_the_camera_sees() {
        let mut cam = Camera::new(CameraModel::Pinhole { lambda: 1.0 }, Pose::identity());
        cam.fov_half_angle = Some(30f64.to_radians());
        assert!(cam.sees(&Vec3::new(0.0, 0.5, 1.0)));
        assert!(!cam.sees(&Vec3::new(0.0, 1.0, 1.0)));
    }
}
