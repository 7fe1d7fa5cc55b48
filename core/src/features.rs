//! Feature points of a body and the images (feature vectors) a camera takes of them.

use crate::camera::Camera;
use crate::se3::{Pose, Vec3};

/// Upper bound on the feature points of one body (fixed-size storage keeps
/// the per-step path free of allocation). Every thesis model has 4 and the
/// body FMU takes 4..8 (docs/fmu.md); each point of capacity costs 24
/// bytes in every observer edge and 16 in every frame, which a large
/// network streams through each step (BENCHMARKS.md, session 8), so the
/// bound is what is used, not more. A scenario with more is refused at
/// load, naming the field.
pub const MAX_FEATURES: usize = 8;

/// The `s ≥ 4` feature points `p_jk` of a body, in its own frame.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)] // `len` next to the first points: one cache line less to read them
pub struct FeaturePoints {
    len: usize,
    pts: [Vec3; MAX_FEATURES],
}

impl FeaturePoints {
    /// `None` when there are more than [`MAX_FEATURES`] points.
    pub fn new(points: &[Vec3]) -> Option<Self> {
        if points.len() > MAX_FEATURES {
            return None;
        }
        let mut pts = [Vec3::zeros(); MAX_FEATURES];
        pts[..points.len()].copy_from_slice(points);
        Some(FeaturePoints {
            pts,
            len: points.len(),
        })
    }

    pub fn as_slice(&self) -> &[Vec3] {
        &self.pts[..self.len]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// A feature vector `f ∈ R^{2s}` (image coordinates stacked point by point).
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)] // `len` next to the first values (see `FeaturePoints`)
pub struct Image {
    len: usize,
    f: [f64; 2 * MAX_FEATURES],
}

impl Image {
    pub fn from_slice(values: &[f64]) -> Option<Self> {
        if values.len() > 2 * MAX_FEATURES || !values.len().is_multiple_of(2) {
            return None;
        }
        let mut f = [0.0; 2 * MAX_FEATURES];
        f[..values.len()].copy_from_slice(values);
        Some(Image {
            f,
            len: values.len(),
        })
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.f[..self.len]
    }

    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.f[..self.len]
    }

    /// Number of feature points imaged.
    pub fn points(&self) -> usize {
        self.len / 2
    }
}

/// What body i's camera delivers about one visible body j at one step.
#[derive(serde::Serialize, serde::Deserialize)] // FMU state serialisation (visync-fmu)
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Frame {
    /// Feature points in the image (the thesis' measurement `f_ij`).
    Image(Image),
    /// An ideal relative-pose sensor `g_sj` (the `oracle` reconstruction mode;
    /// for analysis only).
    RelativePose(Pose),
    /// Target outside the field of view, or a dropped frame: the observer coasts.
    Invalid,
}

impl Frame {
    pub fn is_valid(&self) -> bool {
        !matches!(self, Frame::Invalid)
    }
}

/// The simulated light path: image of body j's feature points in body i's
/// camera, from the true poses (design.md §5 step 1). `Invalid` if any point is
/// outside what the camera sees.
pub fn render(camera: &Camera, g_wi: &Pose, g_wj: &Pose, points: &FeaturePoints) -> Frame {
    render_from(camera, &camera.sensor_pose(), g_wi, g_wj, points)
}

/// [`render`] with the sensor pose `g_is` of `camera` given (computed once
/// per body rather than once per frame: the same value, the same bits).
pub fn render_from(
    camera: &Camera,
    g_is: &Pose,
    g_wi: &Pose,
    g_wj: &Pose,
    points: &FeaturePoints,
) -> Frame {
    let mut out = Frame::Invalid;
    render_into(
        camera,
        &g_is.inv_compose(&g_wi.inv_compose(g_wj)),
        points,
        &mut out,
    );
    out
}

/// [`render`] from `g_sj` (body j in i's sensor frame), written in place:
/// the simulator's frames are overwritten each step, not copied.
pub fn render_into(camera: &Camera, g_sj: &Pose, points: &FeaturePoints, out: &mut Frame) {
    if !matches!(out, Frame::Image(_)) {
        *out = Frame::Image(Image {
            f: [0.0; 2 * MAX_FEATURES],
            len: 0,
        });
    }
    let Frame::Image(img) = out else {
        return;
    };
    img.len = 2 * points.len();
    for (k, p) in points.as_slice().iter().enumerate() {
        let q = g_sj.act(p);
        let Some(uv) = camera.image_of(&q) else {
            *out = Frame::Invalid;
            return;
        };
        img.f[2 * k] = uv[0];
        img.f[2 * k + 1] = uv[1];
    }
}

/// An image frame with these values, written in place as [`render_into`]
/// writes a frame whose points are all imaged (the render in lanes,
/// `crate::lanes::RenderBatch`, hands its values over this way).
pub fn set_image(out: &mut Frame, values: &[f64]) {
    if !matches!(out, Frame::Image(_)) {
        *out = Frame::Image(Image {
            f: [0.0; 2 * MAX_FEATURES],
            len: 0,
        });
    }
    let Frame::Image(img) = out else {
        return;
    };
    let n = values.len().min(2 * MAX_FEATURES);
    img.len = n;
    img.f[..n].copy_from_slice(&values[..n]);
}

/// `g_sj = g_is⁻¹ g_wi⁻¹ g_wj`: body j seen from i's sensor frame.
pub fn relative_sensor_pose(camera: &Camera, g_wi: &Pose, g_wj: &Pose) -> Pose {
    camera.sensor_pose().inv_compose(&g_wi.inv_compose(g_wj))
}
