//! Reading `run.mcap` in the tests: every message decoded with the type its
//! schema names (protobuf), and a JSON view of the channels the tests
//! compare (the field names of the schemas).
// Each test binary uses a subset of these helpers.
#![allow(dead_code)]

use foxglove::messages::{CompressedImage, FrameTransforms, ImageAnnotations, SceneUpdate};
use prost::Message;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;

/// `visync.EdgeError` as the recorder writes it (its descriptor's numbers).
#[derive(Clone, PartialEq, Message)]
pub struct EdgeError {
    #[prost(uint32, tag = "1")]
    pub observer: u32,
    #[prost(uint32, tag = "2")]
    pub target: u32,
    #[prost(uint64, tag = "3")]
    pub step: u64,
    #[prost(double, tag = "4")]
    pub rotation_error_deg: f64,
    #[prost(double, optional, tag = "5")]
    pub position_error_m: Option<f64>,
    #[prost(double, tag = "6")]
    pub e_e_norm: f64,
    #[prost(double, tag = "7")]
    pub e_c_norm: f64,
    #[prost(bool, tag = "8")]
    pub measured: bool,
}

/// `visync.Metrics`.
#[derive(Clone, PartialEq, Message)]
pub struct Metrics {
    #[prost(uint64, tag = "1")]
    pub step: u64,
    #[prost(double, tag = "2")]
    pub x_norm: f64,
}

pub struct Recorded {
    pub topic: String,
    pub schema: String,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// Every message of a recording, which must be finished (summary section)
/// and protobuf-encoded throughout.
pub fn read(path: &Path) -> Vec<Recorded> {
    let bytes = std::fs::read(path).unwrap();
    assert!(
        mcap::Summary::read(&bytes).unwrap().is_some(),
        "{} has no summary section: not finished",
        path.display()
    );
    let mut out = vec![];
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        assert_eq!(
            m.channel.message_encoding, "protobuf",
            "{}",
            m.channel.topic
        );
        let schema = m
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(schema.encoding, "protobuf");
        out.push(Recorded {
            topic: m.channel.topic.clone(),
            schema: schema.name.clone(),
            log_time: m.log_time,
            data: m.data.into_owned(),
        });
    }
    out
}

/// The message decoded with the type its schema names, as JSON.
pub fn decode(m: &Recorded) -> Value {
    let d = &m.data[..];
    match m.schema.as_str() {
        "foxglove.FrameTransforms" => {
            let tf = FrameTransforms::decode(d).unwrap();
            let transforms: Vec<Value> = tf
                .transforms
                .iter()
                .map(|t| {
                    let p = t.translation.unwrap();
                    let q = t.rotation.unwrap();
                    json!({
                        "parent_frame_id": t.parent_frame_id,
                        "child_frame_id": t.child_frame_id,
                        "translation": {"x": p.x, "y": p.y, "z": p.z},
                        "rotation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w},
                    })
                })
                .collect();
            json!({ "transforms": transforms })
        }
        "visync.EdgeError" => {
            let e = EdgeError::decode(d).unwrap();
            json!({
                "observer": e.observer, "target": e.target, "step": e.step,
                "rotation_error_deg": e.rotation_error_deg,
                "position_error_m": e.position_error_m,
                "e_e_norm": e.e_e_norm, "e_c_norm": e.e_c_norm, "measured": e.measured,
            })
        }
        "visync.Metrics" => {
            let x = Metrics::decode(d).unwrap();
            json!({ "step": x.step, "x_norm": x.x_norm })
        }
        "foxglove.SceneUpdate" => {
            let s = SceneUpdate::decode(d).unwrap();
            json!({ "entities": s.entities.iter().map(|e| e.id.clone()).collect::<Vec<_>>() })
        }
        "foxglove.ImageAnnotations" => {
            let a = ImageAnnotations::decode(d).unwrap();
            let pts: Vec<usize> = a.points.iter().map(|p| p.points.len()).collect();
            json!({ "points": pts })
        }
        "foxglove.CompressedImage" => {
            let i = CompressedImage::decode(d).unwrap();
            json!({ "format": i.format, "bytes": i.data.len() })
        }
        other => panic!("{}: unexpected schema {other}", m.topic),
    }
}

/// Topics and message counts; every message decodes with its schema's type.
pub fn topics(path: &Path) -> BTreeMap<String, usize> {
    let mut out = BTreeMap::new();
    for m in read(path) {
        decode(&m);
        *out.entry(m.topic).or_insert(0) += 1;
    }
    out
}

/// The messages of one topic: log time (ns) → JSON view.
pub fn topic(path: &Path, name: &str) -> BTreeMap<u64, Value> {
    read(path)
        .iter()
        .filter(|m| m.topic == name)
        .map(|m| (m.log_time, decode(m)))
        .collect()
}
