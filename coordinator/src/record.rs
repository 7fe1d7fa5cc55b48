//! MCAP recording of runs with Foxglove well-known schemas (JSON encoding),
//! so a run opens as a 3-D scene in Foxglove:
//! - `/tf` `foxglove.FrameTransforms`: world→`body<i>` (truth) and
//!   `body<i>`→`body<i>/estimate/<j>` (the observer's estimate of j);
//! - `/scene` `foxglove.SceneUpdate`: bodies, feature points, visibility edges;
//! - `/edges/<i>_<j>` per-edge errors and `/metrics` ‖x‖ (flat, so they plot).
//!
//! The writer is finished on every path (success, divergence, error,
//! Ctrl-C): explicitly by [`Recorder::finish`], and by `mcap::Writer`'s drop
//! when an error unwinds past it.

use anyhow::Context;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use visync_core::se3::Pose;
use visync_core::{Model, Simulation};

/// One edge's data at one instant.
#[derive(Debug, Clone, Copy)]
pub struct EdgeSample {
    pub rotation_error: f64,
    pub position_error: f64,
    pub e_e_norm: f64,
    pub e_c_norm: f64,
    pub measured: bool,
    /// The observer's estimate of the target in the observer's body frame (`g_is ḡ`).
    pub estimate_in_body: Pose,
}

/// What the recorder needs of one instant, whatever front produced it.
pub struct Snapshot<'a> {
    pub time: f64,
    pub poses: &'a [Pose],
    /// In `model.edges` order.
    pub edges: &'a [EdgeSample],
    pub x_norm: f64,
}

impl Snapshot<'_> {
    /// Samples of a simulation's current state.
    pub fn edge_samples(sim: &Simulation) -> Vec<EdgeSample> {
        let errs = sim.edge_errors();
        // The metrics' view of the signals (a down body's edges: zero, unmeasured).
        let signals = sim.edge_signals();
        let mut out = Vec::with_capacity(errs.len());
        for c in sim.controllers() {
            for est in c.estimates() {
                let sig = signals[out.len()];
                let e = errs[out.len()];
                out.push(EdgeSample {
                    rotation_error: e.rotation,
                    position_error: e.position,
                    e_e_norm: sig.e_e.norm(),
                    e_c_norm: sig.e_c.norm(),
                    measured: sig.measured,
                    estimate_in_body: c.sensor_pose().compose(est),
                });
            }
        }
        out
    }
}

pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    tf: u16,
    scene: u16,
    metrics: u16,
    edges: Vec<u16>,
    edge_names: Vec<(u32, u32)>,
    attitude: bool,
    seq: u32,
    feature_points: Vec<Vec<[f64; 3]>>,
    /// Scene updates are heavy; they are written every `scene_every` records.
    records: u64,
}

/// Scene updates per recorded sample (the transforms move the bodies
/// between them, so the 3-D view stays smooth).
const SCENE_EVERY: u64 = 10;

fn stamp(t: f64) -> Value {
    let ns = (t * 1e9).round().max(0.0) as u64;
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

fn vec3(x: f64, y: f64, z: f64) -> Value {
    json!({ "x": x, "y": y, "z": z })
}

fn quaternion(g: &Pose) -> Value {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(g.r);
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
    json!({ "x": q.i, "y": q.j, "z": q.k, "w": q.w })
}

fn transform(t: &Value, parent: &str, child: &str, g: &Pose) -> Value {
    json!({
        "timestamp": t,
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": vec3(g.p.x, g.p.y, g.p.z),
        "rotation": quaternion(g),
    })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({ "r": r, "g": g, "b": b, "a": a })
}

// JSON Schemas of the well-known messages, limited to the fields we write.
fn schema_vector3() -> Value {
    json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}})
}
fn schema_time() -> Value {
    json!({"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}}})
}
fn schema_quaternion() -> Value {
    json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}})
}
fn schema_color() -> Value {
    json!({"type": "object", "properties": {"r": {"type": "number"}, "g": {"type": "number"}, "b": {"type": "number"}, "a": {"type": "number"}}})
}
fn schema_pose() -> Value {
    json!({"type": "object", "properties": {"position": schema_vector3(), "orientation": schema_quaternion()}})
}

fn frame_transforms_schema() -> Value {
    json!({
        "title": "foxglove.FrameTransforms",
        "description": "An array of FrameTransform messages",
        "type": "object",
        "properties": {"transforms": {"type": "array", "items": {
            "type": "object",
            "properties": {
                "timestamp": schema_time(),
                "parent_frame_id": {"type": "string"},
                "child_frame_id": {"type": "string"},
                "translation": schema_vector3(),
                "rotation": schema_quaternion(),
            }
        }}}
    })
}

fn scene_update_schema() -> Value {
    let primitive = |extra: Value| {
        let mut props = serde_json::Map::new();
        props.insert("pose".into(), schema_pose());
        props.insert("color".into(), schema_color());
        if let Value::Object(m) = extra {
            props.extend(m);
        }
        json!({"type": "object", "properties": props})
    };
    json!({
        "title": "foxglove.SceneUpdate",
        "description": "An update to the entities displayed in a 3D scene",
        "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object", "properties": {
                "timestamp": schema_time(), "type": {"type": "integer"}, "id": {"type": "string"}}}},
            "entities": {"type": "array", "items": {"type": "object", "properties": {
                "timestamp": schema_time(),
                "frame_id": {"type": "string"},
                "id": {"type": "string"},
                "lifetime": schema_time(),
                "frame_locked": {"type": "boolean"},
                "cubes": {"type": "array", "items": primitive(json!({"size": schema_vector3()}))},
                "spheres": {"type": "array", "items": primitive(json!({"size": schema_vector3()}))},
                "arrows": {"type": "array", "items": primitive(json!({
                    "shaft_length": {"type": "number"}, "shaft_diameter": {"type": "number"},
                    "head_length": {"type": "number"}, "head_diameter": {"type": "number"}}))},
                "lines": {"type": "array", "items": primitive(json!({
                    "type": {"type": "integer"}, "thickness": {"type": "number"},
                    "scale_invariant": {"type": "boolean"},
                    "points": {"type": "array", "items": schema_vector3()}}))},
                "texts": {"type": "array", "items": primitive(json!({
                    "billboard": {"type": "boolean"}, "font_size": {"type": "number"},
                    "scale_invariant": {"type": "boolean"}, "text": {"type": "string"}}))}
            }}}
        }
    })
}

fn edge_schema() -> Value {
    json!({
        "title": "visync.EdgeError",
        "description": "True and observer-side errors of one visibility edge (i sees j)",
        "type": "object",
        "properties": {
            "timestamp": schema_time(),
            "rotation_error_deg": {"type": "number", "description": "angle of R_ij (deg)"},
            "position_error_m": {"type": ["number", "null"], "description": "|p_ij - d_ij| (m); null for attitude laws"},
            "e_e_norm": {"type": "number", "description": "|e_e|, reconstructed estimation error"},
            "e_c_norm": {"type": "number", "description": "|e_c|, control error"},
            "measured": {"type": "boolean", "description": "a valid frame entered this step"}
        }
    })
}

fn metrics_schema() -> Value {
    json!({
        "title": "visync.Metrics",
        "type": "object",
        "properties": {"timestamp": schema_time(), "x_norm": {"type": "number", "description": "|x(k)|"}}
    })
}

impl Recorder {
    pub fn create(path: &Path, model: &Model) -> anyhow::Result<Recorder> {
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut writer = mcap::Writer::new(BufWriter::new(file))?;
        let js = |v: Value| serde_json::to_vec(&v).expect("schema serialises");
        let none = BTreeMap::new();
        let s_tf = writer.add_schema(
            "foxglove.FrameTransforms",
            "jsonschema",
            &js(frame_transforms_schema()),
        )?;
        let s_scene = writer.add_schema(
            "foxglove.SceneUpdate",
            "jsonschema",
            &js(scene_update_schema()),
        )?;
        let s_edge = writer.add_schema("visync.EdgeError", "jsonschema", &js(edge_schema()))?;
        let s_metrics = writer.add_schema("visync.Metrics", "jsonschema", &js(metrics_schema()))?;
        let tf = writer.add_channel(s_tf, "/tf", "json", &none)?;
        let scene = writer.add_channel(s_scene, "/scene", "json", &none)?;
        let metrics = writer.add_channel(s_metrics, "/metrics", "json", &none)?;
        let mut edges = vec![];
        let mut edge_names = vec![];
        for e in &model.edges {
            let (i, j) = (model.bodies[e.observer].id, model.bodies[e.target].id);
            let mut meta = BTreeMap::new();
            meta.insert("observer".to_string(), i.to_string());
            meta.insert("target".to_string(), j.to_string());
            edges.push(writer.add_channel(s_edge, &format!("/edges/{i}_{j}"), "json", &meta)?);
            edge_names.push((e.observer as u32, e.target as u32));
        }
        let mut meta = BTreeMap::new();
        meta.insert("scenario".to_string(), model.name.clone());
        meta.insert("law".to_string(), model.law.name().to_string());
        meta.insert("h".to_string(), model.h.to_string());
        meta.insert("steps".to_string(), model.steps.to_string());
        writer.write_metadata(&mcap::records::Metadata {
            name: "visync.run".into(),
            metadata: meta,
        })?;
        let feature_points = model
            .bodies
            .iter()
            .map(|b| {
                b.points
                    .as_slice()
                    .iter()
                    .map(|p| [p.x, p.y, p.z])
                    .collect()
            })
            .collect();
        Ok(Recorder {
            writer,
            tf,
            scene,
            metrics,
            edges,
            edge_names,
            attitude: model.law.is_attitude(),
            seq: 0,
            feature_points,
            records: 0,
        })
    }

    fn write(&mut self, channel: u16, t: f64, v: &Value) -> anyhow::Result<()> {
        let ns = (t * 1e9).round().max(0.0) as u64;
        self.seq += 1;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: self.seq,
                log_time: ns,
                publish_time: ns,
            },
            &serde_json::to_vec(v)?,
        )?;
        Ok(())
    }

    pub fn record(&mut self, s: &Snapshot) -> anyhow::Result<()> {
        let ts = stamp(s.time);
        let mut tfs = vec![];
        for (i, g) in s.poses.iter().enumerate() {
            tfs.push(transform(&ts, "world", &format!("body{}", i + 1), g));
        }
        for ((i, j), e) in self.edge_names.iter().zip(s.edges) {
            tfs.push(transform(
                &ts,
                &format!("body{}", i + 1),
                &format!("body{}/estimate/{}", i + 1, j + 1),
                &e.estimate_in_body,
            ));
        }
        self.write(self.tf, s.time, &json!({ "transforms": tfs }))?;
        if self.records.is_multiple_of(SCENE_EVERY) {
            self.write(self.scene, s.time, &self.scene_update(s))?;
        }
        self.records += 1;
        self.write(
            self.metrics,
            s.time,
            &json!({"timestamp": ts, "x_norm": s.x_norm}),
        )?;
        for (n, e) in s.edges.iter().enumerate() {
            let pos = if self.attitude {
                Value::Null
            } else {
                json!(e.position_error)
            };
            let v = json!({
                "timestamp": ts,
                "rotation_error_deg": e.rotation_error.to_degrees(),
                "position_error_m": pos,
                "e_e_norm": e.e_e_norm,
                "e_c_norm": e.e_c_norm,
                "measured": e.measured,
            });
            self.write(self.edges[n], s.time, &v)?;
        }
        Ok(())
    }

    fn scene_update(&self, s: &Snapshot) -> Value {
        let ts = stamp(s.time);
        let ident = json!({"position": vec3(0.0, 0.0, 0.0), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}});
        let mut entities = vec![];
        for (i, pts) in self.feature_points.iter().enumerate() {
            let hue = if i == 0 {
                color(0.9, 0.2, 0.2, 1.0)
            } else {
                color(0.2, 0.5, 0.9, 1.0)
            };
            let spheres: Vec<Value> = pts
                .iter()
                .map(|p| json!({"pose": {"position": vec3(p[0], p[1], p[2]), "orientation": {"x":0.0,"y":0.0,"z":0.0,"w":1.0}}, "size": vec3(0.15, 0.15, 0.15), "color": hue}))
                .collect();
            let scale = pts
                .iter()
                .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
                .fold(0.0, f64::max)
                .max(0.05);
            entities.push(json!({
                "timestamp": ts, "frame_id": format!("body{}", i + 1), "id": format!("body{}", i + 1),
                "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": true,
                "cubes": [{"pose": ident, "size": vec3(0.4 * scale, 0.4 * scale, 0.4 * scale), "color": hue}],
                "spheres": spheres,
                "arrows": [{"pose": ident, "shaft_length": scale, "shaft_diameter": 0.05 * scale, "head_length": 0.3 * scale, "head_diameter": 0.15 * scale, "color": color(0.1, 0.8, 0.1, 1.0)}],
                "texts": [{"pose": ident, "billboard": true, "font_size": 14.0, "scale_invariant": true, "text": format!("{}", i + 1), "color": color(1.0, 1.0, 1.0, 1.0)}],
            }));
        }
        let lines: Vec<Value> = self
            .edge_names
            .iter()
            .zip(s.edges)
            .map(|((i, j), e)| {
                let (a, b) = (s.poses[*i as usize].p, s.poses[*j as usize].p);
                let c = if e.measured {
                    color(1.0, 0.8, 0.1, 0.9)
                } else {
                    color(0.5, 0.5, 0.5, 0.5)
                };
                json!({"type": 0, "pose": ident, "thickness": 3.0, "scale_invariant": true,
                       "points": [vec3(a.x, a.y, a.z), vec3(b.x, b.y, b.z)], "color": c})
            })
            .collect();
        entities.push(json!({
            "timestamp": ts, "frame_id": "world", "id": "visibility",
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "lines": lines,
        }));
        json!({"deletions": [], "entities": entities})
    }

    pub fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}
