//! The visync agent wire protocol (docs/protocol.md is its reference).
//!
//! Every message is a postcard-encoded [`Envelope`]: format version, run id,
//! step, then the payload. Floats travel as their exact IEEE-754 bits
//! (postcard writes an `f64` as 8 little-endian bytes), so a pose decoded on
//! the other side is the very value the sender computed: the distributed run
//! stays bit-identical to `visync run`.

use anyhow::Context;
use serde::{de::DeserializeOwned, Deserialize, Serialize};
use visync_core::features::{Frame, Image};
use visync_core::se3::{Pose, Vec6};

/// Bumped on every incompatible change of a message layout.
/// Version 2: process faults (`Action::Down`, `Halted`, `Resume`,
/// the `--resume` file). Version 3: `EdgeTelemetry::fit_fallback`.
/// Version 4: run events are the core's `events::Action` (`Action::Event`;
/// a dropped edge is named by its index into the scenario's edges); `Ctl`
/// split by direction (`CoordinatorToAgent`, `AgentToCoordinator`).
/// Version 5: `Counters.dropped`, the dropped messages per key and cause.
/// Version 6: telemetry of several steps per message ([`TelemetryBatch`]
/// on both telemetry keys), off the per-step message budget.
/// Version 7: `Resend` names, per body, the step ranges the coordinator
/// lacks ([`Lack`]) instead of the bodies alone.
/// Version 8: `Done` carries the finished bodies of one agent process
/// ([`BodyDone`], on `ctl/done/<p>`), not one body on `ctl/report/<i>`.
/// Version 9: telemetry carries `‖e_e‖²`, `‖e_c‖²` and which quantities
/// are finite instead of the signals and the command ([`EdgeTelemetry`]),
/// and no time (the step gives it).
pub const FORMAT_VERSION: u16 = 9;

/// The telemetry records and the drop causes are the core's
/// (`visync_core::aggregate`): the coordinator's fold of them is pure.
pub use visync_core::aggregate::{
    Cause, EdgeTelemetry, Lack, StepRange, Telemetry, WirePose, LACK_RANGES,
};

/// The common head of every message, then its payload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope<T> {
    pub version: u16,
    pub run: String,
    pub step: u64,
    pub payload: T,
}

pub fn pose_to_wire(g: &Pose) -> WirePose {
    g.to_array()
}

pub fn pose_from_wire(a: &WirePose) -> Pose {
    Pose::from_array(a)
}

fn vec6_to_wire(v: &Vec6) -> [f64; 6] {
    [v[0], v[1], v[2], v[3], v[4], v[5]]
}

fn vec6_from_wire(a: &[f64; 6]) -> Vec6 {
    Vec6::from_column_slice(a)
}

/// `visync/<run>/world/<i>`: true pose `g_wi(k)` of body i (simulated
/// physics), delivered only to the bodies i sees so they render themselves
/// into i's camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldPose {
    pub body: u32,
    pub pose: WirePose,
}

/// One camera measurement on the wire.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum WireFrame {
    /// Target outside the field of view, or the edge is dropped: coast.
    Invalid,
    /// Feature vector `f_ij ∈ R^{2s}`.
    Image(Vec<f64>),
    /// Ideal relative-pose sensor `g_sj` (oracle reconstruction mode).
    RelativePose(WirePose),
}

impl WireFrame {
    pub fn from_frame(f: &Frame) -> Self {
        match f {
            Frame::Invalid => WireFrame::Invalid,
            Frame::Image(img) => WireFrame::Image(img.as_slice().to_vec()),
            Frame::RelativePose(g) => WireFrame::RelativePose(pose_to_wire(g)),
        }
    }

    /// `None` when the feature vector is too long or odd.
    pub fn to_frame(&self) -> Option<Frame> {
        Some(match self {
            WireFrame::Invalid => Frame::Invalid,
            WireFrame::Image(v) => Frame::Image(Image::from_slice(v)?),
            WireFrame::RelativePose(a) => Frame::RelativePose(pose_from_wire(a)),
        })
    }
}

/// `visync/<run>/camera/<i>/<j>`: image of body j in body i's camera,
/// published by j only when i sees j.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraFrame {
    pub observer: u32,
    pub target: u32,
    pub frame: WireFrame,
}

/// The records of one step in a [`TelemetryBatch`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepTelemetry {
    pub step: u64,
    /// `telemetry/<i>`: body i's record; `telemetry/batch/<p>`: every body
    /// of process p, in member order.
    pub bodies: Vec<Telemetry>,
}

/// The payload of `visync/<run>/telemetry/<i>` and (`--shared-session`)
/// `telemetry/batch/<p>`: the telemetry of several steps in one message
/// (the envelope's step is the first one's). Sent every few steps, not
/// per step: the coordinator does not gate the bodies, so telemetry is off
/// the lockstep's message budget (docs/protocol.md, "Telemetry").
pub type TelemetryBatch = Vec<StepTelemetry>;

/// What the coordinator schedules on the agents for a step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Action {
    /// A run event, the core's type (`visync_core::events`). Process faults
    /// never travel as such: the coordinator pairs them into `Down`.
    Event(visync_core::events::Action),
    /// Process fault: the agent process hosting `bodies` is down over the
    /// steps `step..until` (killed then restarted, or paused then resumed).
    /// Its bodies are motionless and invisible: every frame into or out of
    /// them is invalid, so nobody waits for their inputs; they rejoin at
    /// `until` (docs/protocol.md, "Process faults").
    Down { bodies: Vec<u32>, until: u64 },
}

/// An action scheduled for a step (applied before that step's capture).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    pub step: u64,
    pub action: Action,
}

/// The physical state of a body's plant: what survives its process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantState {
    /// `g_wi`.
    pub pose: WirePose,
    /// Body velocity `V = [v; ω]` of a Newton–Euler plant; `None` for a kinematic one.
    pub velocity: Option<[f64; 6]>,
}

impl PlantState {
    pub fn of(p: &visync_core::plant::Plant) -> Self {
        PlantState {
            pose: pose_to_wire(p.pose()),
            velocity: p.velocity().map(|v| vec6_to_wire(&v)),
        }
    }

    /// `template` (the scenario's plant of the body) in this state.
    pub fn apply(&self, template: &visync_core::plant::Plant) -> visync_core::plant::Plant {
        template.with_state(
            pose_from_wire(&self.pose),
            self.velocity.as_ref().map(vec6_from_wire),
        )
    }
}

/// The `--resume` file of a restarted agent process (one `Envelope` whose
/// step is the rejoin step): what `ctl/start` said, and each body's plant
/// state at the rejoin step. The controller state is not in it: the
/// restarted process starts cold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResumeFile {
    pub scenario_sha256: String,
    pub realtime: bool,
    pub events: Vec<Event>,
    pub bodies: Vec<(u32, PlantState)>,
}

/// What a restarted process knows when it starts (its `--resume` file).
#[derive(Debug, Clone)]
pub struct Resumed {
    pub step: u64,
    pub file: ResumeFile,
}

impl Resumed {
    pub fn read(path: &std::path::Path, run: &str, sha: &str) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("cannot read the resume file {}", path.display()))?;
        let (step, file): (u64, ResumeFile) =
            decode(&bytes, run).with_context(|| format!("resume file {}", path.display()))?;
        if file.scenario_sha256 != sha {
            anyhow::bail!(
                "resume file {}: written for another scenario file",
                path.display()
            );
        }
        Ok(Resumed { step, file })
    }

    pub fn plant(&self, id: u32) -> anyhow::Result<&PlantState> {
        self.file
            .bodies
            .iter()
            .find(|(b, _)| *b == id)
            .map(|(_, p)| p)
            .with_context(|| format!("the resume file has no state for body {id}"))
    }
}

/// Counters of rejected or redundant messages, per body.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Frames on a key this body does not expect (e.g. from a body it does not see).
    pub unexpected_key: u64,
    /// Messages for a step already completed (late re-sends, or after the end).
    pub stale_step: u64,
    /// Messages for a step beyond the next one (impossible in lockstep).
    pub future_step: u64,
    /// Undecodable payloads, wrong version or wrong run id.
    pub malformed: u64,
    /// Re-sent copies of a message already held (harmless).
    pub duplicates: u64,
    /// Times this body re-published its last outputs while stalled.
    pub resends: u64,
    /// The messages counted above (all but `resends`), by key (relative to
    /// `visync/<run>/`) and cause, in key order.
    pub dropped: Vec<Dropped>,
}

/// `count` messages on `key` dropped for `cause`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dropped {
    pub key: String,
    pub cause: Cause,
    pub count: u64,
}

/// Distinct keys kept per body in [`Counters::dropped`]: the catch-all
/// camera subscriber admits any last chunk, so a flood of invented keys
/// must not grow a report without bound. The rest is summed under `*`.
pub const DROPPED_KEYS: usize = 64;

impl Counters {
    /// The per-cause counts, in [`Cause`] order.
    pub fn causes(&self) -> [u64; 5] {
        [
            self.unexpected_key,
            self.stale_step,
            self.future_step,
            self.malformed,
            self.duplicates,
        ]
    }

    /// Attribute to `key` what the counters gained since `before` (a
    /// [`Counters::causes`] snapshot).
    pub fn attribute(&mut self, key: &str, before: [u64; 5]) {
        const CAUSES: [Cause; 5] = [
            Cause::UnexpectedKey,
            Cause::StaleStep,
            Cause::FutureStep,
            Cause::Malformed,
            Cause::Duplicate,
        ];
        for ((cause, now), was) in CAUSES.into_iter().zip(self.causes()).zip(before) {
            if now > was {
                self.note(key, cause, now - was);
            }
        }
    }

    /// One more message dropped for `cause` (attributed by [`Counters::attribute`]).
    pub fn count(&mut self, cause: Cause) {
        match cause {
            Cause::UnexpectedKey => self.unexpected_key += 1,
            Cause::StaleStep => self.stale_step += 1,
            Cause::FutureStep => self.future_step += 1,
            Cause::Malformed => self.malformed += 1,
            Cause::Duplicate => self.duplicates += 1,
        }
    }

    fn note(&mut self, key: &str, cause: Cause, n: u64) {
        let distinct = self
            .dropped
            .iter()
            .map(|d| d.key.as_str())
            .collect::<std::collections::BTreeSet<_>>();
        let key = if distinct.contains(key) || distinct.len() < DROPPED_KEYS {
            key
        } else {
            "*"
        };
        match self
            .dropped
            .binary_search_by(|d| (d.key.as_str(), d.cause).cmp(&(key, cause)))
        {
            Ok(i) => self.dropped[i].count += n,
            Err(i) => self.dropped.insert(
                i,
                Dropped {
                    key: key.into(),
                    cause,
                    count: n,
                },
            ),
        }
    }
}

/// `visync/<run>/ctl/...` from the coordinator to the agents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum CoordinatorToAgent {
    /// `ctl/start`: begin at step 0. The agents check the scenario hash.
    Start {
        scenario_sha256: String,
        realtime: bool,
        events: Vec<Event>,
    },
    /// `ctl/stop`: end the run (after completion or on abort).
    Stop { reason: String },
    /// `ctl/event`: a late event; rejected if its step has passed.
    Event(Event),
    /// `ctl/ping/<p>`: raw round trip with agent process p.
    Ping { seq: u64 },
    /// `ctl/resume`: the halted (paused) `bodies` go on at the envelope's step.
    Resume { bodies: Vec<u32> },
    /// `ctl/resend`: the coordinator folded every step before the
    /// envelope's and lacks, of each body named in `bodies`, the steps its
    /// [`Lack`] names (a broken link swallowed them): the groups re-send
    /// the records they kept inside those steps, and may forget the steps
    /// before the envelope's.
    Resend { bodies: Vec<Lack> },
}

/// `visync/<run>/ctl/...` from an agent to the coordinator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum AgentToCoordinator {
    /// `ctl/done/<p>`: these bodies of agent process p finished all steps
    /// (at most [`DONE_BODIES`] a message). One key per process: a put on
    /// a key Zenoh has no route for costs a match against every declared
    /// key, and 1 000 of them made the last steps of a 1 000-body run its
    /// slowest.
    Done { bodies: Vec<BodyDone> },
    /// `ctl/report/<i>`: body i cannot go on.
    Failed { body: u32, reason: String },
    /// `ctl/pong/<p>`: the answer to `Ping { seq }`.
    Pong { seq: u64 },
    /// `ctl/report/<i>`: body i halted at the envelope's step (the start of a
    /// down interval, or an unannounced crash), after publishing its down
    /// steps' telemetry; `plant` is its state at the rejoin step.
    Halted { body: u32, plant: PlantState },
}

/// Body `body` finished all steps; `counters` are its dropped messages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BodyDone {
    pub body: u32,
    pub counters: Counters,
}

/// The most bodies one `Done` message names (a bounded message whatever
/// the process hosts).
pub const DONE_BODIES: usize = 64;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("message format version {got}, this build speaks version {expected}: run agents and coordinator of the same visync release")]
    Version { got: u16, expected: u16 },
    #[error("message for run `{got}`, this run is `{expected}`")]
    Run { got: String, expected: String },
    #[error("undecodable message: {0}")]
    Malformed(String),
}

pub fn encode<T: Serialize>(run: &str, step: u64, payload: &T) -> Vec<u8> {
    #[derive(Serialize)]
    struct Out<'a, T> {
        version: u16,
        run: &'a str,
        step: u64,
        payload: &'a T,
    }
    postcard::to_stdvec(&Out {
        version: FORMAT_VERSION,
        run,
        step,
        payload,
    })
    .expect("in-memory postcard encoding cannot fail")
}

/// Decode a message of run `run`; the version is checked first so an old
/// or new peer gets a clear error instead of garbage.
pub fn decode<T: DeserializeOwned>(bytes: &[u8], run: &str) -> Result<(u64, T), DecodeError> {
    let (version, _) = postcard::take_from_bytes::<u16>(bytes)
        .map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if version != FORMAT_VERSION {
        return Err(DecodeError::Version {
            got: version,
            expected: FORMAT_VERSION,
        });
    }
    let env: Envelope<T> =
        postcard::from_bytes(bytes).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if env.run != run {
        return Err(DecodeError::Run {
            got: env.run,
            expected: run.to_string(),
        });
    }
    Ok((env.step, env.payload))
}

/// The key space of one run (design.md §9). Bodies are named by their scenario ids.
#[derive(Debug, Clone)]
pub struct Keys {
    pub run: String,
}

impl Keys {
    pub fn new(run: &str) -> Self {
        Keys { run: run.into() }
    }
    pub fn world(&self, i: u32) -> String {
        format!("visync/{}/world/{i}", self.run)
    }
    pub fn camera(&self, observer: u32, target: u32) -> String {
        format!("visync/{}/camera/{observer}/{target}", self.run)
    }
    /// Every image into body i's camera (the observer subscribes to this
    /// and rejects frames of bodies it does not see).
    pub fn camera_into(&self, observer: u32) -> String {
        format!("visync/{}/camera/{observer}/*", self.run)
    }
    pub fn telemetry(&self, i: u32) -> String {
        format!("visync/{}/telemetry/{i}", self.run)
    }
    /// Telemetry of all bodies of agent process `p` (`--shared-session`).
    pub fn telemetry_batch(&self, p: u32) -> String {
        format!("visync/{}/telemetry/batch/{p}", self.run)
    }
    pub fn telemetry_batch_all(&self) -> String {
        format!("visync/{}/telemetry/batch/*", self.run)
    }
    /// Every body's telemetry key (the access-control rules grant it).
    pub fn telemetry_all(&self) -> String {
        format!("visync/{}/telemetry/*", self.run)
    }
    /// The finished bodies of agent process `p` (`Done`).
    pub fn done(&self, p: u32) -> String {
        format!("visync/{}/ctl/done/{p}", self.run)
    }
    pub fn done_all(&self) -> String {
        format!("visync/{}/ctl/done/*", self.run)
    }
    pub fn ctl(&self, what: &str) -> String {
        format!("visync/{}/ctl/{what}", self.run)
    }
    pub fn alive(&self, who: &str) -> String {
        format!("visync/{}/alive/{who}", self.run)
    }
    pub fn alive_all(&self) -> String {
        format!("visync/{}/alive/*", self.run)
    }
    /// `key` without the run's `visync/<run>/` prefix.
    pub fn relative<'k>(&self, key: &'k str) -> &'k str {
        key.strip_prefix("visync/")
            .and_then(|k| k.strip_prefix(self.run.as_str()))
            .and_then(|k| k.strip_prefix('/'))
            .unwrap_or(key)
    }
    /// The last chunk of a key (`.../alive/3` → `3`).
    pub fn last(key: &str) -> &str {
        key.rsplit('/').next().unwrap_or("")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use visync_core::law::EdgeSignals;

    fn sample_pose() -> Pose {
        use visync_core::se3::{exp_se3, Vec6};
        exp_se3(&Vec6::new(0.1, -2.0, 3.3, 0.4, -0.5, 0.6))
    }

    #[test]
    fn world_pose_round_trip_is_bit_exact() {
        let g = sample_pose();
        let msg = WorldPose {
            body: 3,
            pose: pose_to_wire(&g),
        };
        let bytes = encode("r1", 42, &msg);
        let (step, back): (u64, WorldPose) = decode(&bytes, "r1").unwrap();
        assert_eq!(step, 42);
        assert_eq!(back, msg);
        let g2 = pose_from_wire(&back.pose);
        for (a, b) in g.to_array().iter().zip(g2.to_array()) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn frames_and_telemetry_round_trip() {
        for frame in [
            WireFrame::Invalid,
            WireFrame::Image(vec![
                1.0,
                -0.0,
                f64::MIN_POSITIVE,
                1e300,
                0.1,
                0.2,
                3.0,
                4.0,
            ]),
            WireFrame::RelativePose(pose_to_wire(&sample_pose())),
        ] {
            let msg = CameraFrame {
                observer: 2,
                target: 1,
                frame,
            };
            let (_, back): (u64, CameraFrame) = decode(&encode("r", 7, &msg), "r").unwrap();
            assert_eq!(back, msg);
            let f = back.frame.to_frame().unwrap();
            assert_eq!(WireFrame::from_frame(&f), msg.frame);
        }
        let s = EdgeSignals {
            e_e: Vec6::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0),
            e_c: Vec6::new(-1.0, 0.5, 0.25, 1e-17, 0.0, -0.0),
            u: Vec6::repeat(0.1),
            measured: true,
            fit_fallback: true,
        };
        let t = Telemetry::new(
            2,
            &sample_pose(),
            &Vec6::repeat(0.3),
            vec![EdgeTelemetry::new(1, &sample_pose(), &s)],
        );
        let (_, back): (u64, Telemetry) = decode(&encode("r", 1, &t), "r").unwrap();
        assert_eq!(back, t);
        // The summary's term and the recording's norms, bit for bit as from
        // the signals themselves.
        let term = visync_core::metrics::EdgeTerm::of(&s);
        assert_eq!(back.edges[0].term().x2.to_bits(), term.x2.to_bits());
        assert_eq!(back.edges[0].term(), term);
        let (ee, ec) = back.edges[0].norms();
        assert_eq!(
            (ee.to_bits(), ec.to_bits()),
            (s.e_e.norm().to_bits(), s.e_c.norm().to_bits())
        );
        let c = CoordinatorToAgent::Start {
            scenario_sha256: "ab".into(),
            realtime: false,
            events: vec![Event {
                step: 10,
                action: Action::Event(visync_core::events::Action::EdgeDropped {
                    edge: 1,
                    dropped: true,
                }),
            }],
        };
        let (_, back): (u64, CoordinatorToAgent) = decode(&encode("r", 0, &c), "r").unwrap();
        assert_eq!(back, c);
        let plant = PlantState {
            pose: pose_to_wire(&sample_pose()),
            velocity: Some([0.5, -1.0, 0.0, 1e-300, 2.0, 3.0]),
        };
        let c = AgentToCoordinator::Halted {
            body: 3,
            plant: plant.clone(),
        };
        let (k, back): (u64, AgentToCoordinator) = decode(&encode("r", 7, &c), "r").unwrap();
        assert_eq!((k, back), (7, c));
        let c = CoordinatorToAgent::Resume { bodies: vec![3, 4] };
        let (k, back): (u64, CoordinatorToAgent) = decode(&encode("r", 7, &c), "r").unwrap();
        assert_eq!((k, back), (7, c));
        let f = ResumeFile {
            scenario_sha256: "ab".into(),
            realtime: false,
            events: vec![Event {
                step: 5,
                action: Action::Down {
                    bodies: vec![3],
                    until: 9,
                },
            }],
            bodies: vec![(3, plant)],
        };
        let (k, back): (u64, ResumeFile) = decode(&encode("r", 9, &f), "r").unwrap();
        assert_eq!((k, back), (9, f));
    }

    #[test]
    fn drops_are_attributed_to_their_key_and_cause() {
        let mut c = Counters::default();
        let before = c.causes();
        c.malformed += 2;
        c.duplicates += 1;
        c.attribute("camera/2/5", before);
        let before = c.causes();
        c.malformed += 1;
        c.attribute("camera/2/5", before);
        c.attribute("world/3", c.causes()); // nothing new: nothing noted
        assert_eq!(
            c.dropped,
            [
                Dropped {
                    key: "camera/2/5".into(),
                    cause: Cause::Malformed,
                    count: 3
                },
                Dropped {
                    key: "camera/2/5".into(),
                    cause: Cause::Duplicate,
                    count: 1
                },
            ]
        );
        // Invented keys beyond DROPPED_KEYS are summed under `*`.
        for n in 0..DROPPED_KEYS + 10 {
            let before = c.causes();
            c.unexpected_key += 1;
            c.attribute(&format!("camera/2/x{n}"), before);
        }
        let keys: std::collections::BTreeSet<&str> =
            c.dropped.iter().map(|d| d.key.as_str()).collect();
        assert_eq!(keys.len(), DROPPED_KEYS + 1);
        let total: u64 = c.dropped.iter().map(|d| d.count).sum();
        assert_eq!(total, c.causes().iter().sum::<u64>());
    }

    #[test]
    fn version_mismatch_is_a_clear_error() {
        let mut bytes = encode("r", 0, &CoordinatorToAgent::Ping { seq: 1 });
        bytes[0] = 8; // version varint: the previous format
        let err = decode::<CoordinatorToAgent>(&bytes, "r").unwrap_err();
        assert_eq!(
            err,
            DecodeError::Version {
                got: 8,
                expected: FORMAT_VERSION
            }
        );
        assert!(err.to_string().contains("version 8"));
    }

    #[test]
    fn wrong_run_and_garbage_are_rejected() {
        let bytes = encode("a", 0, &CoordinatorToAgent::Ping { seq: 1 });
        assert!(matches!(
            decode::<CoordinatorToAgent>(&bytes, "b"),
            Err(DecodeError::Run { .. })
        ));
        assert!(matches!(
            decode::<CoordinatorToAgent>(&bytes[..3], "a"),
            Err(DecodeError::Malformed(_))
        ));
    }

    /// docs/protocol.md "Size of an ask": a 1 000-body ask, every body
    /// named with the most ranges and steps of 3-byte varints, is 24 bytes
    /// a body plus the envelope; it round-trips, and a lack of another
    /// shape is refused as malformed.
    #[test]
    fn a_1000_body_ask_stays_small() {
        let big = (1 << 21) - 1; // the largest 3-byte varint
        let lack = |body| Lack {
            body,
            ranges: (0..LACK_RANGES as u64 - 1)
                .map(|n| StepRange {
                    start: big - 10 + 2 * n,
                    end: big - 9 + 2 * n,
                })
                .collect(),
            from: big,
        };
        // Ids 1 000..2 000 take 2 bytes each, as any id below 16 384.
        let ask = CoordinatorToAgent::Resend {
            bodies: (1000..2000).map(lack).collect(),
        };
        let bytes = encode("ab", big, &ask);
        // version, run id (length + 2), step (3), variant, count (2).
        let envelope = 1 + 1 + 2 + 3 + 1 + 2;
        assert_eq!(bytes.len(), envelope + 1000 * (2 + 1 + 7 * 3));
        assert!(bytes.len() <= 24_000 + 8 + 2);
        let (k, back): (u64, CoordinatorToAgent) = decode(&bytes, "ab").unwrap();
        assert_eq!((k, back), (big, ask));
        // One more range than allowed, or ranges out of order: malformed.
        let mut too_many = lack(7);
        too_many.ranges.push(StepRange {
            start: big + 1,
            end: big + 2,
        });
        too_many.from = big + 3;
        let mut reversed = lack(7);
        reversed.ranges.swap(0, 1);
        for bad in [too_many, reversed] {
            let bytes = encode("ab", 0, &CoordinatorToAgent::Resend { bodies: vec![bad] });
            assert!(matches!(
                decode::<CoordinatorToAgent>(&bytes, "ab"),
                Err(DecodeError::Malformed(_))
            ));
        }
    }

    #[test]
    fn layout_is_the_documented_one() {
        // docs/protocol.md: version varint, run (len + UTF-8), step varint,
        // then the payload; f64 as 8 little-endian bytes.
        let bytes = encode(
            "ab",
            300,
            &WorldPose {
                body: 5,
                pose: [1.5; 12],
            },
        );
        assert_eq!(&bytes[..6], &[9, 2, b'a', b'b', 0xac, 0x02]);
        assert_eq!(bytes[6], 5);
        assert_eq!(&bytes[7..15], &1.5f64.to_le_bytes());
        assert_eq!(bytes.len(), 7 + 12 * 8);
        // A telemetry batch: the steps' count, then per step its number,
        // the records' count and the records (no edges here).
        let t = |body| Telemetry {
            body,
            pose: [1.5; 12],
            command_finite: true,
            edges: vec![],
        };
        let batch: TelemetryBatch = vec![
            StepTelemetry {
                step: 300,
                bodies: vec![t(3)],
            },
            StepTelemetry {
                step: 301,
                bodies: vec![t(3)],
            },
        ];
        let bytes = encode("ab", 300, &batch);
        // Body, pose, command finite, edges' count.
        let record = 1 + 12 * 8 + 1 + 1;
        assert_eq!(&bytes[..7], &[9, 2, b'a', b'b', 0xac, 0x02, 2]);
        assert_eq!(&bytes[7..10], &[0xac, 0x02, 1]);
        assert_eq!(bytes[10], 3);
        assert_eq!(&bytes[11..19], &1.5f64.to_le_bytes());
        assert_eq!(&bytes[10 + record - 2..10 + record], &[1, 0]);
        assert_eq!(&bytes[10 + record..10 + record + 4], &[0xad, 0x02, 1, 3]);
        assert_eq!(bytes.len(), 7 + 2 * (3 + record));
        // A ranged ask: variant 5, the lacks' count, per lack the body,
        // the ranges' count, each range's start and end, the tail.
        let ask = CoordinatorToAgent::Resend {
            bodies: vec![Lack {
                body: 3,
                ranges: vec![StepRange { start: 5, end: 7 }],
                from: 300,
            }],
        };
        assert_eq!(
            encode("ab", 5, &ask),
            [9, 2, b'a', b'b', 5, 5, 1, 3, 1, 5, 7, 0xac, 0x02]
        );
    }
}
