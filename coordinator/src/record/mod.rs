//! The one recorder of every front (`visync run`, `visync spawn`, the
//! campaign backends): `run.mcap` through the Foxglove SDK, protobuf-encoded
//! with the SDK's well-known schemas, so a run opens as a 3-D scene with
//! camera views and plots in Foxglove (layout: docs/foxglove-layout.json).
//!
//! Channels (the same set from every front for the same scenario):
//! - `/tf` `foxglove.FrameTransforms`: world→`body<i>` (truth) and
//!   `body<i>`→`body<i>/estimate/<j>` (the observer's estimate of j);
//! - `/edges/<i>_<j>` `visync.EdgeError` and `/metrics` `visync.Metrics`
//!   (flat numbers, so they plot);
//! - every [`HEAVY_EVERY`] records: `/visibility` (the visibility graph,
//!   grey while an edge is unmeasured) and the camera views
//!   `/camera/<i>_<j>` (`foxglove.ImageAnnotations`: the image `f` and the
//!   image `f̄` the estimate predicts, design.md §3);
//! - every [`HEAVY_EVERY`]·[`FIXED_EVERY`] records, and first: `/scene`
//!   `foxglove.SceneUpdate` (bodies, feature points, estimated feature
//!   points, frame-locked) and the blank `/camera/<i>_<j>/image` the views
//!   are drawn on.
//!
//! A message stamped `t_k` carries the poses and estimates at `t_k` and the
//! signals held over the step before (README, "Recording convention").
//! With `--live` the same channels also go to the SDK's WebSocket server.
//! Encoding and writing run on the recorder's own thread (the front only
//! copies each snapshot). The file is finished on every path: by
//! [`Recorder::finish`], and by the recorder's drop when an error unwinds
//! past it.

mod live;
mod scene;
mod schema;
mod telemetry;

pub use schema::{EdgeError, Metrics};
pub use telemetry::TelemetryFeed;

use anyhow::Context as _;
use foxglove::messages::{
    CompressedImage, FrameTransform, FrameTransforms, ImageAnnotations, Quaternion, SceneUpdate,
    Timestamp, Vector3,
};
use foxglove::{
    ChannelBuilder, Context, Encode, McapWriteOptions, McapWriterHandle, PartialMetadata,
    RawChannel,
};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::marker::PhantomData;
use std::path::Path;
use std::sync::Arc;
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
    /// The observer's estimate `ḡ_sj` of the target in its sensor frame.
    pub estimate: Pose,
}

/// What the recorder needs of one instant, whatever front produced it.
pub struct Snapshot<'a> {
    pub step: u64,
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
                    estimate: *est,
                });
            }
        }
        out
    }
}

/// Scene, visibility and camera views per recorded sample: they are heavy
/// and change slowly (bodies are frame-locked, `/tf` moves them between).
pub const HEAVY_EVERY: u64 = 10;

/// The fixed messages (bodies, camera backgrounds) every this many heavy
/// records.
pub const FIXED_EVERY: u64 = 10;

/// The MCAP chunk size: after each chunk the writer puts one message
/// index record for every channel the chunk holds, and each edge is a
/// channel. With the SDK's 1 MiB, a network of 10⁴ edges (≈ 4.7 MB a
/// record) wrote ≈ 5 chunks a record, each with the index records of
/// ≈ 2 000 channels; 32 MiB chunks hold several records, and a 200-step
/// run of 10⁴ bodies records in ≈ 0.6 of the time (BENCHMARKS.md,
/// session 15). A small network's recording is one chunk either way.
const CHUNK_BYTES: u64 = 32 << 20;

/// How a recording is served besides the file.
#[derive(Debug, Clone, Default)]
pub struct RecordOptions {
    /// Serve the channels live over the Foxglove WebSocket protocol.
    pub live: Option<LiveOptions>,
}

/// `--live [--live-host H] [--live-port P]`.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    pub host: String,
    pub port: u16,
}

/// The `--live` options of `visync run` and `visync spawn`.
#[derive(clap::Args, Debug, Clone)]
pub struct LiveArgs {
    /// Also serve the recording's channels live to the Foxglove app
    /// (WebSocket, Foxglove protocol) while the run goes.
    #[arg(long)]
    pub live: bool,
    /// Address the live server binds (loopback by default: anyone who can
    /// reach it sees the run).
    #[arg(long, default_value = "127.0.0.1", requires = "live")]
    pub live_host: String,
    /// Port of the live server (0: a free one, printed at the start).
    #[arg(long, default_value_t = 8765, requires = "live")]
    pub live_port: u16,
}

impl LiveArgs {
    pub fn options(&self) -> RecordOptions {
        RecordOptions {
            live: self.live.then(|| LiveOptions {
                host: self.live_host.clone(),
                port: self.live_port,
            }),
        }
    }
}

/// Stamp of a simulated time (the log time of every message).
pub fn nanos(t: f64) -> u64 {
    (t.max(0.0) * 1e9).round() as u64
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// Unit quaternion of a pose's rotation (the one conversion of the recorder).
pub fn quaternion(g: &Pose) -> Quaternion {
    let rot = nalgebra::Rotation3::from_matrix_unchecked(g.r);
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&rot);
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn vector3(g: &Pose) -> Vector3 {
    Vector3 {
        x: g.p.x,
        y: g.p.y,
        z: g.p.z,
    }
}

/// A channel of `T` messages, encoded into the recorder's one buffer. The
/// SDK's typed `Channel::log` encodes every message into a fresh small
/// vector whose growth checks per field cost more than the encoding itself
/// (callgrind: 17% of the recorder in `SmallVec::try_reserve`, BENCHMARKS.md);
/// a reused `Vec` costs one capacity check per write.
struct Out<T> {
    raw: Arc<RawChannel>,
    _msg: PhantomData<fn(&T)>,
}

impl<T: Encode> Out<T> {
    fn new(b: ChannelBuilder) -> Out<T> {
        Out {
            raw: b.build::<T>().into_inner(),
            _msg: PhantomData,
        }
    }

    /// Whether a sink takes this channel (the file takes every channel; the
    /// live server only those a client subscribed to).
    fn wanted(&self) -> bool {
        self.raw.has_sinks()
    }

    fn log(&self, buf: &mut Vec<u8>, msg: &T, ns: u64) {
        if !self.wanted() {
            return;
        }
        buf.clear();
        // Encoding into a growing `Vec` cannot run out of room.
        if msg.encode(buf).is_ok() {
            self.raw
                .log_with_meta(buf, PartialMetadata::with_log_time(ns));
        }
    }
}

/// The recording itself, on the recorder's thread.
struct Writer {
    // Channels first: they are closed before the context and the sinks.
    tf: Out<FrameTransforms>,
    metrics: Out<Metrics>,
    edges: Vec<Out<EdgeError>>,
    scene: Out<SceneUpdate>,
    visibility: Out<SceneUpdate>,
    cameras: Vec<Out<ImageAnnotations>>,
    images: Vec<Out<CompressedImage>>,
    /// The one encoding buffer of every message.
    buf: Vec<u8>,
    mcap: Option<McapWriterHandle<BufWriter<File>>>,
    live: Option<live::Live>,
    _ctx: Arc<Context>,
    /// Message reused every record: frame ids are written once.
    tf_msg: FrameTransforms,
    views: scene::Views,
    /// (observer, target) body indices of every edge, ids for the messages.
    edge_ids: Vec<(u32, u32)>,
    edge_bodies: Vec<(usize, usize)>,
    attitude: bool,
    records: u64,
    model: Model,
}

impl Writer {
    fn create(path: &Path, model: &Model, opts: &RecordOptions) -> anyhow::Result<Writer> {
        let ctx = Context::new();
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        // No compression: the recorder must keep up with 1 000 bodies a step.
        // No chunk or data-section CRCs either (readers skip a zero CRC): they
        // hash every byte twice more.
        let options = McapWriteOptions::default()
            .compression(None)
            .calculate_chunk_crcs(false)
            .calculate_data_section_crc(false)
            .chunk_size(Some(CHUNK_BYTES));
        let mcap = ctx
            .mcap_writer_with_options(options)
            .create(BufWriter::with_capacity(1 << 20, file))
            .with_context(|| format!("cannot write {}", path.display()))?;
        let mut meta = BTreeMap::new();
        meta.insert("scenario".to_string(), model.name.clone());
        meta.insert("law".to_string(), model.law.name().to_string());
        meta.insert("h".to_string(), model.h.to_string());
        meta.insert("steps".to_string(), model.steps.to_string());
        mcap.write_metadata("visync.run", meta)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let live = match &opts.live {
            Some(l) => Some(live::Live::start(&ctx, l, &model.name)?),
            None => None,
        };
        let mut edges = vec![];
        let mut cameras = vec![];
        let mut images = vec![];
        let mut edge_ids = vec![];
        for e in &model.edges {
            let (i, j) = (model.bodies[e.observer].id, model.bodies[e.target].id);
            let pair = |b: foxglove::ChannelBuilder| {
                b.add_metadata("observer", &i.to_string())
                    .add_metadata("target", &j.to_string())
            };
            edges.push(Out::new(pair(
                ctx.channel_builder(format!("/edges/{i}_{j}")),
            )));
            cameras.push(Out::new(pair(
                ctx.channel_builder(format!("/camera/{i}_{j}")),
            )));
            images.push(Out::new(pair(
                ctx.channel_builder(format!("/camera/{i}_{j}/image")),
            )));
            edge_ids.push((i, j));
        }
        let edge_bodies: Vec<(usize, usize)> =
            model.edges.iter().map(|e| (e.observer, e.target)).collect();
        let mut transforms = vec![];
        let frame = |b: usize| format!("body{}", b + 1);
        for b in 0..model.bodies.len() {
            transforms.push(FrameTransform {
                parent_frame_id: "world".into(),
                child_frame_id: frame(b),
                ..Default::default()
            });
        }
        for &(i, j) in &edge_bodies {
            transforms.push(FrameTransform {
                parent_frame_id: frame(i),
                child_frame_id: format!("body{}/estimate/{}", i + 1, j + 1),
                ..Default::default()
            });
        }
        Ok(Writer {
            tf: Out::new(ctx.channel_builder("/tf")),
            metrics: Out::new(ctx.channel_builder("/metrics")),
            scene: Out::new(ctx.channel_builder("/scene")),
            visibility: Out::new(ctx.channel_builder("/visibility")),
            edges,
            cameras,
            images,
            buf: Vec::with_capacity(1 << 18),
            mcap: Some(mcap),
            live,
            _ctx: ctx,
            tf_msg: FrameTransforms { transforms },
            views: scene::Views::new(model),
            edge_ids,
            edge_bodies,
            attitude: model.law.is_attitude(),
            records: 0,
            model: model.clone(),
        })
    }

    fn record(&mut self, s: &Snapshot) {
        let ns = nanos(s.time);
        let ts = timestamp(ns);
        let n = s.poses.len();
        for (t, g) in self.tf_msg.transforms.iter_mut().zip(s.poses) {
            t.timestamp = Some(ts);
            t.translation = Some(vector3(g));
            t.rotation = Some(quaternion(g));
        }
        for ((t, e), &(i, _)) in self.tf_msg.transforms[n..]
            .iter_mut()
            .zip(s.edges)
            .zip(&self.edge_bodies)
        {
            // The estimate in the observer's body frame, `g_is ḡ_sj`.
            let g = self.model.bodies[i]
                .camera
                .sensor_pose()
                .compose(&e.estimate);
            t.timestamp = Some(ts);
            t.translation = Some(vector3(&g));
            t.rotation = Some(quaternion(&g));
        }
        let buf = &mut self.buf;
        self.tf.log(buf, &self.tf_msg, ns);
        self.metrics.log(
            buf,
            &Metrics {
                step: s.step,
                x_norm: s.x_norm,
            },
            ns,
        );
        for ((ch, e), &(observer, target)) in self.edges.iter().zip(s.edges).zip(&self.edge_ids) {
            let msg = EdgeError {
                observer,
                target,
                step: s.step,
                rotation_error_deg: e.rotation_error.to_degrees(),
                position_error_m: (!self.attitude).then_some(e.position_error),
                e_e_norm: e.e_e_norm,
                e_c_norm: e.e_c_norm,
                measured: e.measured,
            };
            ch.log(buf, &msg, ns);
        }
        if self.records.is_multiple_of(HEAVY_EVERY) {
            // The scene and the blank backgrounds never change: Foxglove
            // keeps the latest, so they are repeated only for a viewer
            // that joins a live run late.
            let fixed = self.records.is_multiple_of(HEAVY_EVERY * FIXED_EVERY);
            self.views.stamp(ts);
            if fixed {
                self.scene.log(buf, self.views.scene(), ns);
            }
            if self.visibility.wanted() {
                let graph = self.views.visibility(s, &self.edge_bodies);
                self.visibility.log(buf, &graph, ns);
            }
            for (e, (cam, img)) in self.cameras.iter().zip(&self.images).enumerate() {
                // A view is computed only for a sink that takes it.
                if cam.wanted() {
                    let view = self.views.camera(&self.model, e, s, ts);
                    cam.log(buf, &view, ns);
                }
                if fixed {
                    img.log(buf, self.views.blank(ts), ns);
                }
            }
        }
        self.records += 1;
    }

    /// Write the summary section (the file is complete and indexed) and
    /// stop the live server.
    fn finish(mut self) -> anyhow::Result<()> {
        if let Some(l) = self.live.take() {
            l.stop();
        }
        match self.mcap.take() {
            Some(m) => m.close().map(|_| ()).context("finishing run.mcap"),
            None => Ok(()),
        }
    }
}

/// A snapshot the recorder's thread owns.
struct Owned {
    step: u64,
    time: f64,
    poses: Vec<Pose>,
    edges: Vec<EdgeSample>,
    x_norm: f64,
}

/// Snapshots queued for the recorder's thread at most: the front blocks
/// beyond (a bound on memory, ≈ 0.2 MB a snapshot of 1 000 bodies).
const QUEUE: usize = 16;

/// The recorder: encoding and writing run on a thread of their own, so a
/// front (`visync spawn`'s event loop above all) only copies the snapshot.
/// Messages are written in the order recorded, so the file is the same as
/// written inline.
pub struct Recorder {
    tx: Option<std::sync::mpsc::SyncSender<Owned>>,
    worker: Option<std::thread::JoinHandle<anyhow::Result<()>>>,
}

impl Recorder {
    pub fn create(path: &Path, model: &Model, opts: &RecordOptions) -> anyhow::Result<Recorder> {
        let mut writer = Writer::create(path, model, opts)?;
        let (tx, rx) = std::sync::mpsc::sync_channel::<Owned>(QUEUE);
        let worker = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || {
                for o in rx {
                    writer.record(&Snapshot {
                        step: o.step,
                        time: o.time,
                        poses: &o.poses,
                        edges: &o.edges,
                        x_norm: o.x_norm,
                    });
                }
                writer.finish()
            })
            .context("cannot start the recorder thread")?;
        Ok(Recorder {
            tx: Some(tx),
            worker: Some(worker),
        })
    }

    pub fn record(&mut self, s: &Snapshot) -> anyhow::Result<()> {
        let o = Owned {
            step: s.step,
            time: s.time,
            poses: s.poses.to_vec(),
            edges: s.edges.to_vec(),
            x_norm: s.x_norm,
        };
        match &self.tx {
            Some(tx) if tx.send(o).is_ok() => Ok(()),
            // The thread ended early: `finish` says why.
            _ => anyhow::bail!("the recorder thread stopped"),
        }
    }

    /// Write what is queued and the summary section (the file is complete
    /// and indexed), and stop the live server.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.close()
    }

    fn close(&mut self) -> anyhow::Result<()> {
        drop(self.tx.take());
        match self.worker.take() {
            Some(w) => w
                .join()
                .map_err(|_| anyhow::anyhow!("the recorder thread panicked"))?,
            None => Ok(()),
        }
    }
}

impl Drop for Recorder {
    /// An error unwinding past the recorder still finishes the file before
    /// the process exits.
    fn drop(&mut self) {
        let _ = self.close();
    }
}
