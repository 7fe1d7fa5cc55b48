//! `run.mcap` of `visync spawn`: one JSON telemetry channel per body and a
//! `foxglove.FrameTransforms` channel (world → body i), log time = simulated
//! time. Minimal on purpose; the lead may merge it with `record.rs`.

use anyhow::Context;
use serde_json::json;
use std::collections::{BTreeMap, HashMap};
use std::io::BufWriter;
use std::path::Path;
use visync_agents::aggregate::StepRecord;
use visync_agents::protocol::Telemetry;
use visync_core::se3::Pose;
use visync_core::Model;

type Writer = mcap::Writer<BufWriter<std::fs::File>>;

pub struct SpawnRecorder {
    w: Writer,
    telemetry: HashMap<u32, u16>,
    transforms: u16,
    seq: u32,
    ids: Vec<u32>,
}

const TELEMETRY_SCHEMA: &str = r#"{"type":"object","title":"visync.Telemetry","properties":{"step":{"type":"integer"},"time":{"type":"number"},"body":{"type":"integer"},"position":{"type":"array","items":{"type":"number"}},"rotation_vector":{"type":"array","items":{"type":"number"}},"command":{"type":"array","items":{"type":"number"}},"edges":{"type":"array","items":{"type":"object","properties":{"target":{"type":"integer"},"e_e":{"type":"array","items":{"type":"number"}},"e_c":{"type":"array","items":{"type":"number"}},"u":{"type":"array","items":{"type":"number"}},"measured":{"type":"boolean"},"fit_fallback":{"type":"boolean"}}}}}}"#;

const FRAME_TRANSFORMS_SCHEMA: &str = r#"{"title":"foxglove.FrameTransforms","type":"object","properties":{"transforms":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"parent_frame_id":{"type":"string"},"child_frame_id":{"type":"string"},"translation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"rotation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}}"#;

fn nanos(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

/// Unit quaternion `(x, y, z, w)` of a rotation matrix.
fn quaternion(g: &Pose) -> [f64; 4] {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(g.r);
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
    [q.i, q.j, q.k, q.w]
}

impl SpawnRecorder {
    pub fn create(path: &Path, model: &Model) -> anyhow::Result<Self> {
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut w = mcap::Writer::new(BufWriter::new(file))?;
        let ts = w.add_schema(
            "visync.Telemetry",
            "jsonschema",
            TELEMETRY_SCHEMA.as_bytes(),
        )?;
        let fs = w.add_schema(
            "foxglove.FrameTransforms",
            "jsonschema",
            FRAME_TRANSFORMS_SCHEMA.as_bytes(),
        )?;
        let mut telemetry = HashMap::new();
        for b in &model.bodies {
            let ch = w.add_channel(
                ts,
                &format!("/body{}/telemetry", b.id),
                "json",
                &BTreeMap::new(),
            )?;
            telemetry.insert(b.id, ch);
        }
        let transforms = w.add_channel(fs, "/tf", "json", &BTreeMap::new())?;
        Ok(SpawnRecorder {
            w,
            telemetry,
            transforms,
            seq: 0,
            ids: model.bodies.iter().map(|b| b.id).collect(),
        })
    }

    fn write(&mut self, channel: u16, time: f64, data: &[u8]) -> anyhow::Result<()> {
        self.seq += 1;
        let t = nanos(time);
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: self.seq,
                log_time: t,
                publish_time: t,
            },
            data,
        )?;
        Ok(())
    }

    pub fn telemetry(&mut self, step: u64, t: &Telemetry) -> anyhow::Result<()> {
        let Some(&ch) = self.telemetry.get(&t.body) else {
            return Ok(());
        };
        let g = visync_agents::protocol::pose_from_wire(&t.pose);
        let r = g.rotvec();
        let edges: Vec<_> = t
            .edges
            .iter()
            .map(|e| {
                json!({"target": e.target, "e_e": e.e_e, "e_c": e.e_c, "u": e.u, "measured": e.measured, "fit_fallback": e.fit_fallback})
            })
            .collect();
        let msg = json!({
            "step": step,
            "time": t.time,
            "body": t.body,
            "position": [g.p.x, g.p.y, g.p.z],
            "rotation_vector": [r.x, r.y, r.z],
            "command": t.command,
            "edges": edges,
        });
        self.write(ch, t.time, &serde_json::to_vec(&msg)?)
    }

    pub fn transforms(&mut self, rec: &StepRecord) -> anyhow::Result<()> {
        let t = nanos(rec.time);
        let transforms: Vec<_> = rec
            .poses
            .iter()
            .zip(&self.ids)
            .map(|(g, id)| {
                let q = quaternion(g);
                json!({
                    "timestamp": {"sec": t / 1_000_000_000, "nsec": t % 1_000_000_000},
                    "parent_frame_id": "world",
                    "child_frame_id": format!("body{id}"),
                    "translation": {"x": g.p.x, "y": g.p.y, "z": g.p.z},
                    "rotation": {"x": q[0], "y": q[1], "z": q[2], "w": q[3]},
                })
            })
            .collect();
        let msg = json!({ "transforms": transforms });
        let ch = self.transforms;
        self.write(ch, rec.time, &serde_json::to_vec(&msg)?)
    }

    /// Write the summary section: the file is complete and indexed.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.w.finish()?;
        Ok(())
    }
}
