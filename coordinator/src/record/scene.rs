//! What a person looks at: the 3-D scene, the visibility graph and each
//! edge's camera view. The bodies' entities are frame-locked, so the scene
//! message is built once and only re-stamped.

use super::Snapshot;
use foxglove::messages::{
    ArrowPrimitive, Color, CompressedImage, CubePrimitive, Duration, ImageAnnotations,
    LinePrimitive, Point2, Point3, PointsAnnotation, Pose as FoxPose, Quaternion, SceneEntity,
    SceneUpdate, SpherePrimitive, TextAnnotation, TextPrimitive, Timestamp, Vector3,
};
use visync_core::features::Frame;
use visync_core::se3::Vec3;
use visync_core::Model;

/// Side (px) of the square camera view.
pub const VIEW_PX: u32 = 480;

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn ident() -> Option<FoxPose> {
    Some(FoxPose {
        position: Some(Vector3::default()),
        orientation: Some(Quaternion {
            w: 1.0,
            ..Default::default()
        }),
    })
}

fn at(p: &Vec3) -> Option<FoxPose> {
    Some(FoxPose {
        position: Some(Vector3 {
            x: p.x,
            y: p.y,
            z: p.z,
        }),
        ..ident().expect("some")
    })
}

fn cube(s: f64) -> Option<Vector3> {
    Some(Vector3 { x: s, y: s, z: s })
}

/// The body's feature points as spheres (in the frame the entity locks to).
fn spheres(points: &[Vec3], size: f64, c: Option<Color>) -> Vec<SpherePrimitive> {
    points
        .iter()
        .map(|p| SpherePrimitive {
            pose: at(p),
            size: cube(size),
            color: c,
        })
        .collect()
}

pub struct Views {
    scene: SceneUpdate,
    blank: CompressedImage,
    /// Pixels per unit of normalised image coordinate (`f/λ`), per edge;
    /// fixed at the first record so the view does not rescale.
    scale: Vec<Option<f64>>,
}

/// A blank grey PNG the camera views are drawn over (the Image panel
/// needs an image to draw annotations on).
fn blank_png() -> Vec<u8> {
    let mut out = vec![];
    {
        let mut enc = png::Encoder::new(&mut out, VIEW_PX, VIEW_PX);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let pixels = vec![40u8; (VIEW_PX * VIEW_PX) as usize];
        // Writing to memory cannot fail for a well-formed header.
        if let Ok(mut w) = enc.write_header() {
            let _ = w.write_image_data(&pixels);
        }
    }
    out
}

impl Views {
    pub fn new(model: &Model) -> Views {
        let mut entities = vec![];
        for (i, b) in model.bodies.iter().enumerate() {
            let pts = b.points.as_slice();
            let hue = if i == 0 {
                color(0.9, 0.2, 0.2, 1.0)
            } else {
                color(0.2, 0.5, 0.9, 1.0)
            };
            let scale = pts.iter().map(|p| p.norm()).fold(0.0, f64::max).max(0.05);
            entities.push(SceneEntity {
                frame_id: format!("body{}", i + 1),
                id: format!("body{}", i + 1),
                lifetime: Some(Duration::default()),
                frame_locked: true,
                cubes: vec![CubePrimitive {
                    pose: ident(),
                    size: cube(0.4 * scale),
                    color: hue,
                }],
                spheres: spheres(pts, 0.15 * scale, hue),
                arrows: vec![ArrowPrimitive {
                    pose: ident(),
                    shaft_length: scale,
                    shaft_diameter: 0.05 * scale,
                    head_length: 0.3 * scale,
                    head_diameter: 0.15 * scale,
                    color: color(0.1, 0.8, 0.1, 1.0),
                }],
                texts: vec![TextPrimitive {
                    pose: ident(),
                    billboard: true,
                    font_size: 14.0,
                    scale_invariant: true,
                    color: color(1.0, 1.0, 1.0, 1.0),
                    text: format!("{}", b.id),
                }],
                ..Default::default()
            });
        }
        // Where each observer believes its target is: the target's feature
        // points at the estimate frame (translucent, observer-coloured).
        for e in &model.edges {
            let (i, j) = (e.observer, e.target);
            let pts = model.bodies[j].points.as_slice();
            let scale = pts.iter().map(|p| p.norm()).fold(0.0, f64::max).max(0.05);
            entities.push(SceneEntity {
                frame_id: format!("body{}/estimate/{}", i + 1, j + 1),
                id: format!("estimate/{}_{}", model.bodies[i].id, model.bodies[j].id),
                lifetime: Some(Duration::default()),
                frame_locked: true,
                spheres: spheres(pts, 0.1 * scale, color(1.0, 0.6, 0.1, 0.5)),
                ..Default::default()
            });
        }
        Views {
            scene: SceneUpdate {
                deletions: vec![],
                entities,
            },
            blank: CompressedImage {
                timestamp: None,
                frame_id: String::new(),
                data: blank_png().into(),
                format: "png".into(),
            },
            scale: vec![None; model.edges.len()],
        }
    }

    pub fn stamp(&mut self, ts: Timestamp) {
        for e in &mut self.scene.entities {
            e.timestamp = Some(ts);
        }
        self.blank.timestamp = Some(ts);
    }

    pub fn scene(&self) -> &SceneUpdate {
        &self.scene
    }

    pub fn blank(&mut self, ts: Timestamp) -> &CompressedImage {
        self.blank.timestamp = Some(ts);
        &self.blank
    }

    /// The visibility graph: one line per edge between the true
    /// positions, amber while measured, grey while not.
    pub fn visibility(&self, s: &Snapshot, edges: &[(usize, usize)]) -> SceneUpdate {
        let mut points = Vec::with_capacity(2 * edges.len());
        let mut colors = Vec::with_capacity(2 * edges.len());
        for (&(i, j), e) in edges.iter().zip(s.edges) {
            for b in [i, j] {
                let p = s.poses[b].p;
                points.push(Point3 {
                    x: p.x,
                    y: p.y,
                    z: p.z,
                });
                let c = if e.measured {
                    Color {
                        r: 1.0,
                        g: 0.8,
                        b: 0.1,
                        a: 0.9,
                    }
                } else {
                    Color {
                        r: 0.5,
                        g: 0.5,
                        b: 0.5,
                        a: 0.5,
                    }
                };
                colors.push(c);
            }
        }
        SceneUpdate {
            deletions: vec![],
            entities: vec![SceneEntity {
                timestamp: self.blank.timestamp,
                frame_id: "world".into(),
                id: "visibility".into(),
                lifetime: Some(Duration::default()),
                lines: vec![LinePrimitive {
                    r#type: foxglove::messages::line_primitive::Type::LineList as i32,
                    pose: ident(),
                    thickness: 3.0,
                    scale_invariant: true,
                    points,
                    colors,
                    ..Default::default()
                }],
                ..Default::default()
            }],
        }
    }

    /// Edge `e`'s camera view: the image `f` the camera takes at the
    /// snapshot's poses (with the scenario's pixel noise, as the observer
    /// receives it) and `f̄`, the target's points projected at the
    /// observer's estimate `ḡ_sj` (design.md §3; `e_e` drives `f − f̄` to 0).
    pub fn camera(
        &mut self,
        model: &Model,
        e: usize,
        s: &Snapshot,
        ts: Timestamp,
    ) -> ImageAnnotations {
        let ed = &model.edges[e];
        let cam = &model.bodies[ed.observer].camera;
        let pts = model.bodies[ed.target].points.as_slice();
        let lambda = match cam.model {
            visync_core::camera::CameraModel::Pinhole { lambda }
            | visync_core::camera::CameraModel::Panoramic { lambda, .. } => lambda,
        };
        let g_i = &s.poses[ed.observer];
        let g_j = &s.poses[ed.target];
        let f: Vec<[f64; 2]> = match visync_core::sim::capture(model, e, g_i, g_j, s.step) {
            Frame::Image(img) => img
                .as_slice()
                .chunks_exact(2)
                .map(|c| [c[0] / lambda, c[1] / lambda])
                .collect(),
            Frame::RelativePose(g) => pts
                .iter()
                .map(|p| g.act(p))
                .filter(|q| cam.sees(q))
                .map(|q| {
                    let [x, y] = cam.model.project(&q);
                    [x / lambda, y / lambda]
                })
                .collect(),
            Frame::Invalid => vec![],
        };
        let est = &s.edges[e].estimate;
        let fbar: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| est.act(p))
            .filter(|q| cam.model.is_valid(q))
            .map(|q| {
                let [x, y] = cam.model.project(&q);
                [x / lambda, y / lambda]
            })
            .collect();
        let half = f64::from(VIEW_PX) / 2.0;
        let scale = *self.scale[e].get_or_insert_with(|| {
            // The first view fills 60% of the half-width.
            let r = f
                .iter()
                .chain(&fbar)
                .map(|[x, y]| x.hypot(*y))
                .filter(|r| r.is_finite())
                .fold(0.0, f64::max);
            if r > 0.0 {
                0.6 * half / r
            } else {
                half
            }
        });
        let px = |v: &[[f64; 2]]| -> Vec<Point2> {
            v.iter()
                .map(|[x, y]| Point2 {
                    x: half + scale * x,
                    y: half + scale * y,
                })
                .collect()
        };
        let points = |v: Vec<Point2>, c: Option<Color>| PointsAnnotation {
            timestamp: Some(ts),
            r#type: foxglove::messages::points_annotation::Type::Points as i32,
            points: v,
            outline_color: c,
            fill_color: c,
            thickness: 8.0,
            ..Default::default()
        };
        let label = |y: f64, text: String, c: Option<Color>| TextAnnotation {
            timestamp: Some(ts),
            position: Some(Point2 { x: 8.0, y }),
            text,
            font_size: 14.0,
            text_color: c,
            background_color: color(0.0, 0.0, 0.0, 0.6),
            ..Default::default()
        };
        let (white, amber) = (color(1.0, 1.0, 1.0, 1.0), color(1.0, 0.6, 0.1, 1.0));
        let (i, j) = (model.bodies[ed.observer].id, model.bodies[ed.target].id);
        let seen = if f.is_empty() {
            format!("body {i} sees {j}: no frame")
        } else {
            format!("body {i} sees {j}: f (white)")
        };
        ImageAnnotations {
            timestamp: Some(ts),
            circles: vec![],
            points: vec![points(px(&f), white), points(px(&fbar), amber)],
            texts: vec![
                label(20.0, seen, white),
                label(40.0, "f̄ at the estimate (amber)".into(), amber),
            ],
            metadata: vec![],
        }
    }
}
