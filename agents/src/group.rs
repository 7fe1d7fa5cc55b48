//! A group of bodies that share one Zenoh session, driven by one async task.
//!
//! By default every body is a group of its own (its own task and its own
//! Zenoh session, besides the process's session that watches the
//! coordinator and answers pings). With `--shared-session`
//! all bodies of an agent process form one group: what one member sends to
//! another is handed over in memory (a function call into the receiver's
//! [`BodyState`]), and only what crosses processes goes through Zenoh, on
//! exactly the keys of the protocol. The members' telemetry of several
//! steps then leaves as one `telemetry/batch/<p>` message (a lone body's
//! as one `telemetry/<i>` message: [`TelemetryOut`]). This is what lets a 1000-body
//! network run in a few processes: per message, Zenoh routing costs microseconds,
//! a member's step costs about one.

use crate::body::{BodyState, Output, Status};
use crate::protocol::{
    decode, encode, pose_from_wire, AgentToCoordinator, BodyDone, CameraFrame, CoordinatorToAgent,
    DecodeError, Keys, Lack, Resumed, StepTelemetry, Telemetry, TelemetryBatch, WorldPose,
    DONE_BODIES,
};
use anyhow::bail;
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use visync_core::ids::IdMap;
use visync_core::Model;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Session;

/// Re-publish the last outputs after this long without any message: a
/// frame sent while the peer mesh was still forming is never lost for good.
const RESEND_AFTER: Duration = Duration::from_millis(50);
/// Telemetry kept after it left, for the coordinator's `ctl/resend`: at
/// most this many steps and records (the oldest go first). A lone body
/// keeps 4 s of a 1 kHz run; a 250-body group 262 steps.
const KEPT_STEPS: usize = 4096;
const KEPT_RECORDS: usize = 65_536;
/// An ask for the step last answered is answered again only after this
/// long (asks queued behind a stalled link arrive together: one re-send).
const ANSWER_AGAIN: Duration = Duration::from_millis(200);
/// Telemetry records sent in one message at most (whole steps; at least
/// one): the coordinator does not gate the bodies, so a lone body's
/// telemetry need not travel every step (ch4_pose in 5 processes: 1, 4, 8,
/// 16, 32 steps measured, 16 and 32 best), while a shared session's step is
/// already one large message (250 records: holding several made the
/// 1 000-body tree slower; BENCHMARKS.md).
const TELEMETRY_RECORDS: usize = 32;
/// Telemetry is never held longer than this (a body waiting for inputs, at
/// realtime pacing, or before a process fault's halt, flushes it): the
/// coordinator's stall detection and `--live` see every step soon.
const TELEMETRY_HOLD: Duration = Duration::from_millis(20);
/// How long after the links are back a group whose members are all done
/// stays (it exits when the coordinator's token is gone for good).
const RELINK_RESEND: Duration = Duration::from_secs(1);

/// Express (unbatched) frames measured no faster for ch4_pose and halve the
/// throughput of large networks (one socket write per message): batch them.
const EXPRESS: bool = false;

pub struct GroupSpec<'a> {
    pub session: &'a Session,
    pub keys: &'a Keys,
    pub model: &'a Model,
    /// 0-based body indices of the members.
    pub members: &'a [usize],
    /// SHA-256 of the scenario text (checked against `ctl/start`).
    pub sha: &'a str,
    /// Longest wait for one step's inputs (and for the start).
    pub timeout: Duration,
    /// Agent process index: names the telemetry batch key.
    pub process: u32,
    /// Process faults: halt unannounced at this step (`--halt-at`).
    pub halt_at: Option<u64>,
    /// Process faults: a restarted process (`--resume`).
    pub resumed: Option<&'a Resumed>,
}

/// A received sample: its key, then its payload.
enum Inbox {
    World(String, Vec<u8>),
    Camera(String, Vec<u8>),
    Ctl(String, Vec<u8>),
}

/// Where the members' telemetry goes: `telemetry/<i>` for one member,
/// `telemetry/batch/<p>` for several; a step is complete once every member
/// sent its record, and the complete steps leave together
/// ([`TELEMETRY_RECORDS`], [`TELEMETRY_HOLD`]).
struct TelemetryOut {
    publisher: Publisher<'static>,
    /// `ctl/done/<p>`: the members that finished (after their telemetry).
    done: Publisher<'static>,
    hold: TelemetryHold,
    kept: TelemetryKept,
}

/// The members' telemetry records until they leave (no network, no clock
/// of its own: the group passes `now`).
#[derive(Debug)]
struct TelemetryHold {
    members: usize,
    /// Steps some members have not reported yet.
    partial: BTreeMap<u64, Vec<Telemetry>>,
    /// Complete steps not sent yet, in completion order.
    ready: TelemetryBatch,
    /// When the first of `ready` completed.
    since: Option<Instant>,
}

impl TelemetryHold {
    fn new(members: usize) -> Self {
        TelemetryHold {
            members,
            partial: BTreeMap::new(),
            ready: vec![],
            since: None,
        }
    }

    /// A member's record of `step`; the step is complete (ready to go) once
    /// every member sent its own.
    fn push(&mut self, step: u64, t: Telemetry, now: Instant) {
        let records = self.partial.entry(step).or_default();
        records.push(t);
        if records.len() == self.members {
            let bodies = self.partial.remove(&step).expect("present");
            self.ready.push(StepTelemetry { step, bodies });
            self.since.get_or_insert(now);
        }
    }

    /// When the held steps must go at the latest.
    fn due(&self) -> Option<Instant> {
        self.since.map(|t| t + TELEMETRY_HOLD)
    }

    /// Whether the held steps should go now.
    fn full_or_due(&self, now: Instant) -> bool {
        self.ready.len() * self.members >= TELEMETRY_RECORDS || self.due().is_some_and(|t| now >= t)
    }

    /// The complete steps, to send in one message (empty: nothing to send).
    fn take(&mut self) -> TelemetryBatch {
        self.since = None;
        std::mem::take(&mut self.ready)
    }
}

/// The telemetry that left, for the coordinator's `ctl/resend` (no
/// network, no clock of its own). A broken link loses what was in flight
/// and what a body put while its own session had no route to the
/// coordinator, which may be long (its session reconnects on its own time,
/// or the coordinator's does while the bodies go on); only the coordinator
/// knows which steps it lacks, so it asks.
#[derive(Debug, Default)]
struct TelemetryKept {
    /// In the order they left (a shared session's steps may complete out of order).
    steps: VecDeque<StepTelemetry>,
    records: usize,
    /// The step of the last answered ask, and when.
    answered: Option<(u64, Instant)>,
}

impl TelemetryKept {
    /// Steps that just left; the oldest go beyond [`KEPT_STEPS`] or
    /// [`KEPT_RECORDS`] (a step larger than that stays alone).
    fn keep(&mut self, batch: TelemetryBatch) {
        for s in batch {
            self.records += s.bodies.len();
            self.steps.push_back(s);
        }
        while self.steps.len() > 1 && (self.steps.len() > KEPT_STEPS || self.records > KEPT_RECORDS)
        {
            let s = self.steps.pop_front().expect("more than one");
            self.records -= s.bodies.len();
        }
    }

    /// The coordinator folded every step before `step`: those are forgotten.
    fn forget_before(&mut self, step: u64) {
        self.steps.retain(|s| s.step >= step);
        self.records = self.steps.iter().map(|s| s.bodies.len()).sum();
    }

    /// The coordinator folded every step before `step` and lacks, of the
    /// bodies `lacks` names, the steps each names (at `now`): the kept
    /// records inside those steps (only them: a step's records of bodies
    /// not named, or of steps the coordinator holds, stay), in messages of
    /// whole steps of at most [`TELEMETRY_RECORDS`] records; nothing if
    /// `step` was answered less than [`ANSWER_AGAIN`] ago (no storm from
    /// asks that queued up).
    fn ask(&mut self, step: u64, lacks: &[Lack], now: Instant) -> Vec<TelemetryBatch> {
        self.forget_before(step);
        if self
            .answered
            .is_some_and(|(k, t)| k == step && now < t + ANSWER_AGAIN)
        {
            return vec![];
        }
        self.answered = Some((step, now));
        // Each body's lacks, looked up once a record (an ask names every
        // lacking body of the run, a group keeps up to 65 536 records).
        let mut by_body: HashMap<u32, Vec<&Lack>> = HashMap::new();
        for l in lacks {
            by_body.entry(l.body).or_default().push(l);
        }
        let lacked = |body: u32, k: u64| {
            by_body
                .get(&body)
                .is_some_and(|ls| ls.iter().any(|l| l.contains(k)))
        };
        let mut out: Vec<TelemetryBatch> = vec![];
        let mut records = 0;
        for s in &self.steps {
            let bodies: Vec<Telemetry> = s
                .bodies
                .iter()
                .filter(|t| lacked(t.body, s.step))
                .cloned()
                .collect();
            if bodies.is_empty() {
                continue;
            }
            let n = bodies.len();
            let s = StepTelemetry {
                step: s.step,
                bodies,
            };
            match out.last_mut() {
                Some(b) if records + n <= TELEMETRY_RECORDS => b.push(s),
                _ => {
                    records = 0;
                    out.push(vec![s]);
                }
            }
            records += n;
        }
        out
    }
}

/// The publisher of a re-sendable output.
#[derive(Clone, Copy)]
enum Dest {
    World(u32),
    Camera(u32, u32),
}

/// Parse `.../camera/<observer>/<target>`.
fn camera_key(key: &str) -> Option<(u32, u32)> {
    let mut it = key.rsplit('/');
    let target = it.next()?.parse().ok()?;
    let observer = it.next()?.parse().ok()?;
    Some((observer, target))
}

async fn publisher(session: &Session, key: String) -> anyhow::Result<Publisher<'static>> {
    session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .express(EXPRESS)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// Put the samples on `key` that `wrap` keeps into the group's inbox.
async fn subscribe(
    session: &Session,
    key: String,
    tx: &mpsc::UnboundedSender<Inbox>,
    wrap: impl Fn(&Sample) -> Option<Inbox> + Send + Sync + 'static,
) -> anyhow::Result<Subscriber<()>> {
    let tx = tx.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            if let Some(m) = wrap(&s) {
                let _ = tx.send(m);
            }
        })
        .await
        .map_err(zerr)
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

struct Group<'a> {
    keys: &'a Keys,
    bodies: Vec<BodyState>,
    /// Member position of a body id.
    pos: IdMap<u32, usize>,
    /// For a sender id: the members that need its world pose.
    world_receivers: IdMap<u32, Vec<usize>>,
    /// The same for the members' own poses, by member position (a
    /// member's pose is handed to these in memory every step).
    member_receivers: Vec<Vec<usize>>,
    /// `world/<member>` for members seen from another process.
    world_out: IdMap<u32, Publisher<'static>>,
    /// `camera/<observer>/<member>` for observers in another process.
    camera_out: IdMap<(u32, u32), Publisher<'static>>,
    telemetry: TelemetryOut,
    /// Encoded remote outputs of the last two steps, for re-sending.
    sent: Vec<(u64, Dest, Vec<u8>)>,
    /// Every link broke (a client lost its router): until the links are
    /// back and a little longer, a group whose members are all done stays
    /// (None: never broke).
    relink_until: Option<Instant>,
    /// Members to pump, and whether each is queued.
    work: VecDeque<usize>,
    queued: Vec<bool>,
    reported_done: Vec<bool>,
    /// Halted members that reported it (process faults: no timeout then).
    reported_halt: Vec<bool>,
    /// Realtime pacing: the wall clock of step 0.
    pace: Option<Instant>,
    h: f64,
    /// Members ready but not yet due (realtime), with their due time.
    not_due: Vec<(Instant, usize)>,
    /// Something was sent since the last check (postpones re-sends).
    sent_any: bool,
    /// `ctl/start` (or the resume file) arrived.
    started: bool,
    /// The last time a member completed a step (or the run started).
    last_progress: Instant,
    /// The scenario hash `ctl/start` must carry.
    sha: String,
    /// A start for another scenario file: dropped (a forged one must not
    /// end the run), and named if no valid start comes.
    rejected_start: Option<String>,
}

/// What the group does after a coordinator message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Flow {
    Go,
    Stop,
}

impl Group<'_> {
    /// A restarted process (`--resume`): no `ctl/start` comes again; go on at once.
    async fn on_resumed(&mut self, r: &Resumed) -> anyhow::Result<()> {
        let mut out = vec![];
        for m in 0..self.bodies.len() {
            for ev in &r.file.events {
                self.bodies[m]
                    .schedule(ev.step, ev.action.clone())
                    .map_err(|e| anyhow::anyhow!("resume file: {e}"))?;
            }
            let plant = r.plant(self.bodies[m].id())?.clone();
            self.bodies[m].restore(r.step, &plant, &mut out);
            self.route(m, &mut out).await?;
            self.enqueue(m);
        }
        let behind = Duration::from_secs_f64(r.step as f64 * self.h);
        self.pace = r.file.realtime.then(|| {
            Instant::now()
                .checked_sub(behind)
                .unwrap_or_else(Instant::now)
        });
        self.started = true;
        Ok(())
    }

    /// `world/<i>` from another process: to the members that see body i.
    /// A pose whose payload names another body than its key is forged: it
    /// is counted (`unexpected_key`) on the first member that sees the
    /// key's body (else the first member).
    fn on_world(&mut self, key: &str, k: u64, w: WorldPose) {
        let pose = pose_from_wire(&w.pose);
        let from_outside = !self.pos.contains_key(&w.body);
        // The key names the sender.
        let on_its_key = Keys::last(key) == w.body.to_string();
        let blame = Keys::last(key)
            .parse::<u32>()
            .ok()
            .and_then(|from| self.world_receivers.get(&from))
            .and_then(|rs| rs.first().copied())
            .unwrap_or(0);
        match self
            .world_receivers
            .get_mut(&w.body)
            .filter(|_| from_outside && on_its_key)
            .map(std::mem::take)
        {
            Some(rs) => {
                for &r in &rs {
                    self.bodies[r].on_world(w.body, k, pose);
                    self.enqueue(r);
                }
                self.world_receivers.insert(w.body, rs);
            }
            _ => self.bodies[blame].counters.unexpected_key += 1,
        }
    }

    /// `camera/<o>/<t>` from another process: to member o if it sees t.
    fn on_camera(&mut self, key: &str, k: u64, c: CameraFrame) {
        let parsed = camera_key(key);
        let member = parsed.and_then(|(o, _)| self.pos.get(&o).copied());
        match (parsed, c.frame.to_frame(), member) {
            (Some((o, t)), Some(f), Some(r))
                if o == c.observer && t == c.target && !self.pos.contains_key(&t) =>
            {
                self.bodies[r].on_camera(o, t, k, f);
                self.enqueue(r);
            }
            (_, _, Some(r)) => self.bodies[r].counters.unexpected_key += 1,
            _ => {}
        }
    }

    /// A coordinator message of step `k`.
    async fn on_ctl(&mut self, k: u64, msg: CoordinatorToAgent) -> anyhow::Result<Flow> {
        match msg {
            CoordinatorToAgent::Start {
                scenario_sha256,
                realtime,
                events,
            } => self.on_start(&scenario_sha256, realtime, &events).await?,
            CoordinatorToAgent::Stop { reason } => {
                self.on_stop(&reason);
                return Ok(Flow::Stop);
            }
            CoordinatorToAgent::Resume { bodies } => self.on_resume(&bodies).await?,
            CoordinatorToAgent::Resend { bodies } => self.on_resend(k, &bodies).await?,
            CoordinatorToAgent::Event(ev) => self.on_event(k, &ev),
            // Pings go to the process's `ctl/ping/<p>` subscriber.
            CoordinatorToAgent::Ping { .. } => {}
        }
        Ok(Flow::Go)
    }

    /// `ctl/start`: schedule the run's events and begin step 0 (once).
    async fn on_start(
        &mut self,
        scenario_sha256: &str,
        realtime: bool,
        events: &[crate::protocol::Event],
    ) -> anyhow::Result<()> {
        if self.started {
            return Ok(());
        }
        if scenario_sha256 != self.sha {
            // Dropped, not fatal: a forged start must not end the run. It
            // is counted (`malformed` on `ctl/start`) and named if no valid
            // start comes within the timeout.
            let why = format!(
                "a start for another scenario file: SHA-256 {scenario_sha256}, mine {}",
                self.sha
            );
            eprintln!("visync-agent: rejected {why}");
            self.rejected_start = Some(why);
            self.bodies[0].counters.malformed += 1;
            return Ok(());
        }
        for b in &mut self.bodies {
            for ev in events {
                if let Err(e) = b.schedule(ev.step, ev.action.clone()) {
                    bail!("start: {e}");
                }
            }
        }
        self.started = true;
        self.last_progress = Instant::now();
        self.pace = realtime.then(Instant::now);
        let mut out = vec![];
        for m in 0..self.bodies.len() {
            self.bodies[m].start(&mut out);
            self.route(m, &mut out).await?;
            self.enqueue(m);
        }
        Ok(())
    }

    /// `ctl/stop`: the run ends (an abort if members are not done).
    fn on_stop(&self, reason: &str) {
        if self.bodies.iter().any(|b| !b.is_done()) && !reason.is_empty() {
            eprintln!(
                "visync-agent: bodies {:?} stopped at step {}: {reason}",
                self.pos.keys().collect::<std::collections::BTreeSet<_>>(),
                self.min_step()
            );
        }
    }

    /// `ctl/resume`: the halted (paused) members among `bodies` go on.
    async fn on_resume(&mut self, bodies: &[u32]) -> anyhow::Result<()> {
        let mut out = vec![];
        for m in 0..self.bodies.len() {
            if bodies.contains(&self.bodies[m].id()) && self.reported_halt[m] {
                self.bodies[m].rejoin(&mut out);
                self.reported_halt[m] = false;
                self.route(m, &mut out).await?;
                self.enqueue(m);
            }
        }
        self.last_progress = Instant::now();
        Ok(())
    }

    /// `ctl/resend` of step `k`: the coordinator folded every step before
    /// k and lacks the steps `lacks` names of some bodies; if a member is
    /// named, the group re-sends what it kept of them inside those steps
    /// (records in flight when the coordinator asked count there as
    /// duplicates).
    async fn on_resend(&mut self, k: u64, lacks: &[Lack]) -> anyhow::Result<()> {
        let kept = &mut self.telemetry.kept;
        if !lacks.iter().any(|l| self.pos.contains_key(&l.body)) {
            kept.forget_before(k);
            return Ok(());
        }
        for batch in kept.ask(k, lacks, Instant::now()) {
            let bytes = encode(&self.keys.run, batch[0].step, &batch);
            self.telemetry.publisher.put(bytes).await.map_err(zerr)?;
        }
        Ok(())
    }

    /// `ctl/event` of step `k`: a late event, for every member.
    fn on_event(&mut self, k: u64, ev: &crate::protocol::Event) {
        for b in &mut self.bodies {
            if let Err(e) = b.schedule(ev.step.max(k), ev.action.clone()) {
                eprintln!("visync-agent: body {}: late event rejected: {e}", b.id());
            }
        }
    }
    fn enqueue(&mut self, m: usize) {
        if !std::mem::replace(&mut self.queued[m], true) {
            self.work.push_back(m);
        }
    }

    fn min_step(&self) -> u64 {
        self.bodies.iter().map(|b| b.step()).min().unwrap_or(0)
    }

    /// Run every member as far as its inputs allow; returns whether any
    /// member completed a step.
    async fn progress(&mut self, session: &Session) -> anyhow::Result<bool> {
        let mut stepped = false;
        let mut out = vec![];
        let mut done = vec![];
        while let Some(m) = self.work.pop_front() {
            self.queued[m] = false;
            loop {
                match self.bodies[m].pump(&mut out) {
                    Status::Ready => {
                        if let Some(t0) = self.pace {
                            let due = t0
                                + Duration::from_secs_f64(
                                    (self.bodies[m].step() + 1) as f64 * self.h,
                                );
                            if Instant::now() < due {
                                self.not_due.push((due, m));
                                break;
                            }
                        }
                        self.bodies[m].complete_step(&mut out)?;
                        stepped = true;
                        self.route(m, &mut out).await?;
                        // Here too: when every body is in this process,
                        // this loop does not end before the run does.
                        self.flush_telemetry_if_due().await?;
                    }
                    Status::Waiting => break,
                    Status::Halted => {
                        // The down steps' telemetry first, then the report
                        // (the coordinator waits for both).
                        self.route(m, &mut out).await?;
                        self.flush_telemetry().await?;
                        if !std::mem::replace(&mut self.reported_halt[m], true) {
                            let b = &self.bodies[m];
                            let msg = AgentToCoordinator::Halted {
                                body: b.id(),
                                plant: b.plant_state(),
                            };
                            session
                                .put(
                                    self.keys.ctl(&format!("report/{}", b.id())),
                                    encode(&self.keys.run, b.halted_at(), &msg),
                                )
                                .congestion_control(CongestionControl::Block)
                                .await
                                .map_err(zerr)?;
                        }
                        // The coordinator decides when it goes on.
                        stepped = true;
                        break;
                    }
                    Status::Done => {
                        self.route(m, &mut out).await?;
                        // Reported after the loop, once the last steps'
                        // telemetry of every member is out in one message:
                        // a flush and a blocking put per member made the
                        // last step of a 250-body group its slowest.
                        if !std::mem::replace(&mut self.reported_done[m], true) {
                            done.push(m);
                        }
                        break;
                    }
                }
            }
            self.route(m, &mut out).await?;
        }
        let keep = self
            .bodies
            .iter()
            .map(|b| b.resend_floor())
            .min()
            .unwrap_or(0);
        // The last RESENT_STEPS steps stay for re-sending.
        self.sent
            .retain(|(s, _, _)| s + BodyState::RESENT_STEPS > keep);
        if done.is_empty() {
            self.flush_telemetry_if_due().await?;
        } else {
            // The telemetry first, then the reports (the coordinator
            // waits for both).
            self.flush_telemetry().await?;
            for chunk in done.chunks(DONE_BODIES) {
                let bodies = chunk
                    .iter()
                    .map(|&m| BodyDone {
                        body: self.bodies[m].id(),
                        counters: self.bodies[m].counters.clone(),
                    })
                    .collect();
                let step = self.bodies[chunk[0]].step();
                let msg = encode(&self.keys.run, step, &AgentToCoordinator::Done { bodies });
                self.telemetry.done.put(msg).await.map_err(zerr)?;
            }
        }
        Ok(stepped)
    }

    /// Deliver member m's outputs: in memory to members, Zenoh to the rest.
    async fn route(&mut self, m: usize, out: &mut Vec<Output>) -> anyhow::Result<()> {
        let id = self.bodies[m].id();
        let keys = self.keys;
        let run = &keys.run;
        for o in out.drain(..) {
            match o {
                Output::World { step, pose } => {
                    for &r in &self.member_receivers[m] {
                        self.bodies[r].on_world(id, step, pose);
                        // `enqueue`, on the fields (`member_receivers` is borrowed).
                        if !std::mem::replace(&mut self.queued[r], true) {
                            self.work.push_back(r);
                        }
                    }
                    if let Some(p) = self.world_out.get(&id) {
                        let b = encode(
                            run,
                            step,
                            &WorldPose {
                                body: id,
                                pose: pose.to_array(),
                            },
                        );
                        p.put(b.clone()).await.map_err(zerr)?;
                        self.sent.push((step, Dest::World(id), b));
                        self.sent_any = true;
                    }
                }
                Output::Camera {
                    observer,
                    step,
                    frame,
                } => {
                    if let Some(&r) = self.pos.get(&observer) {
                        self.bodies[r].on_camera(observer, id, step, frame);
                        self.enqueue(r);
                    } else if let Some(p) = self.camera_out.get(&(observer, id)) {
                        let b = encode(
                            run,
                            step,
                            &CameraFrame {
                                observer,
                                target: id,
                                frame: crate::protocol::WireFrame::from_frame(&frame),
                            },
                        );
                        p.put(b.clone()).await.map_err(zerr)?;
                        self.sent.push((step, Dest::Camera(observer, id), b));
                        self.sent_any = true;
                    }
                }
                Output::Telemetry { step, telemetry } => {
                    self.telemetry.hold.push(step, telemetry, Instant::now())
                }
            }
        }
        Ok(())
    }

    /// Send the held steps if there are enough or the oldest waited long
    /// enough; called after a step's frames and poses are out, so
    /// telemetry stays off the lockstep's critical path.
    async fn flush_telemetry_if_due(&mut self) -> anyhow::Result<()> {
        if self.telemetry.hold.full_or_due(Instant::now()) {
            self.flush_telemetry().await?;
        }
        Ok(())
    }

    /// Send the complete steps held (one message).
    async fn flush_telemetry(&mut self) -> anyhow::Result<()> {
        let batch = self.telemetry.hold.take();
        let Some(first) = batch.first().map(|s| s.step) else {
            return Ok(());
        };
        let bytes = encode(&self.keys.run, first, &batch);
        self.telemetry.publisher.put(bytes).await.map_err(zerr)?;
        self.telemetry.kept.keep(batch);
        Ok(())
    }

    async fn resend(&self) -> anyhow::Result<()> {
        for (_, d, b) in &self.sent {
            let p = match d {
                Dest::World(id) => self.world_out.get(id),
                Dest::Camera(o, id) => self.camera_out.get(&(*o, *id)),
            };
            if let Some(p) = p {
                p.put(b.clone()).await.map_err(zerr)?;
            }
        }
        Ok(())
    }

    /// The missing inputs of the members furthest behind (at most 12).
    fn missing(&self) -> String {
        let k = self.min_step();
        let mut m: Vec<String> = self
            .bodies
            .iter()
            .filter(|b| b.step() == k && !b.is_done())
            .flat_map(|b| b.missing(&self.keys.run))
            .collect();
        let more = m.len().saturating_sub(12);
        m.truncate(12);
        if more > 0 {
            m.push(format!("and {more} more"));
        }
        m.join(", ")
    }
}

/// Run the members until the coordinator's stop; `Err` names what failed.
pub async fn run_group(spec: GroupSpec<'_>, mut gone: watch::Receiver<bool>) -> anyhow::Result<()> {
    let GroupSpec {
        session,
        keys,
        model,
        members,
        sha,
        timeout,
        process,
        halt_at,
        resumed,
    } = spec;
    let shared = std::sync::Arc::new(model.clone());
    let mut bodies: Vec<BodyState> = members
        .iter()
        .map(|&i| BodyState::new(shared.clone(), i))
        .collect();
    if let Some(k) = halt_at {
        bodies.iter_mut().for_each(|b| b.crash_at(k));
    }
    let pos: IdMap<u32, usize> = bodies
        .iter()
        .enumerate()
        .map(|(m, b)| (b.id(), m))
        .collect();
    let is_member = |id: &u32| pos.contains_key(id);

    let (tx, mut rx) = mpsc::unbounded_channel::<Inbox>();
    let mut subs = vec![];
    let mut world_receivers: IdMap<u32, Vec<usize>> = IdMap::default();
    for (m, b) in bodies.iter().enumerate() {
        for o in b.observer_ids() {
            world_receivers.entry(o).or_default().push(m);
        }
    }
    let member_receivers: Vec<Vec<usize>> = bodies
        .iter()
        .map(|b| world_receivers.get(&b.id()).cloned().unwrap_or_default())
        .collect();
    // Only the poses of the bodies that see a member reach it (the light
    // path); members' poses come in memory.
    let mut remote_world: Vec<u32> = world_receivers
        .keys()
        .copied()
        .filter(|o| !is_member(o))
        .collect();
    remote_world.sort_unstable();
    let payload = |s: &Sample| s.payload().to_bytes().into_owned();
    let key = |s: &Sample| s.key_expr().as_str().to_string();
    let camera = move |s: &Sample| Inbox::Camera(key(s), payload(s));
    for o in remote_world {
        subs.push(
            subscribe(session, keys.world(o), &tx, move |s| {
                Some(Inbox::World(key(s), payload(s)))
            })
            .await?,
        );
    }
    for b in &bodies {
        let id = b.id();
        let remote: HashSet<u32> = b
            .target_ids()
            .into_iter()
            .filter(|t| !is_member(t))
            .collect();
        // One exact-key subscriber per frame expected from another process:
        // Zenoh caches the route of a key it has a resource for; frames on
        // wildcard-only keys are routed by matching every resource.
        for &t in &remote {
            subs.push(subscribe(session, keys.camera(id, t), &tx, move |s| Some(camera(s))).await?);
        }
        // Everything else sent into the member's camera is rejected and
        // counted (frames of co-hosted targets never travel by Zenoh).
        let catch_all = move |s: &Sample| {
            let expected =
                camera_key(s.key_expr().as_str()).is_some_and(|(_, t)| remote.contains(&t));
            (!expected).then(|| camera(s))
        };
        subs.push(subscribe(session, keys.camera_into(id), &tx, catch_all).await?);
    }
    for what in ["start", "stop", "event", "resume", "resend"] {
        subs.push(
            subscribe(session, keys.ctl(what), &tx, move |s| {
                Some(Inbox::Ctl(key(s), payload(s)))
            })
            .await?,
        );
    }
    drop(tx);

    let mut world_out = IdMap::default();
    let mut camera_out = IdMap::default();
    for b in &bodies {
        let id = b.id();
        if b.target_ids().iter().any(|t| !is_member(t)) {
            world_out.insert(id, publisher(session, keys.world(id)).await?);
        }
        for o in b.observer_ids().into_iter().filter(|o| !is_member(o)) {
            camera_out.insert((o, id), publisher(session, keys.camera(o, id)).await?);
        }
    }
    let telemetry = TelemetryOut {
        publisher: match bodies.len() {
            1 => publisher(session, keys.telemetry(bodies[0].id())).await?,
            _ => publisher(session, keys.telemetry_batch(process)).await?,
        },
        done: publisher(session, keys.done(process)).await?,
        hold: TelemetryHold::new(bodies.len()),
        kept: TelemetryKept::default(),
    };
    // Ready when every remote receiver of the members' frames and poses is
    // known; the re-send on stall covers a peer that connects later.
    let t_ready = Instant::now();
    loop {
        let mut all = true;
        for p in world_out.values().chain(camera_out.values()) {
            all &= p.matching_status().await.map_err(zerr)?.matching();
        }
        if all || t_ready.elapsed() > timeout {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let mut tokens = vec![];
    for b in &bodies {
        tokens.push(
            session
                .liveliness()
                .declare_token(keys.alive(&b.id().to_string()))
                .await
                .map_err(zerr)?,
        );
    }

    let n = bodies.len();
    let mut g = Group {
        keys,
        bodies,
        pos,
        world_receivers,
        member_receivers,
        world_out,
        camera_out,
        telemetry,
        sent: vec![],
        relink_until: None,
        work: VecDeque::new(),
        queued: vec![false; n],
        reported_done: vec![false; n],
        reported_halt: vec![false; n],
        pace: None,
        h: model.h,
        not_due: vec![],
        sent_any: false,
        started: false,
        last_progress: Instant::now(),
        sha: sha.to_string(),
        rejected_start: None,
    };
    if let Some(r) = resumed {
        g.on_resumed(r).await?;
    }
    let r = drive(&mut g, session, &mut rx, &mut gone, timeout).await;
    // Whatever ends the group (a failure, the stop), the coordinator gets
    // the telemetry of the steps done first (its abort reasons and the
    // summary of the steps so far rely on it).
    let flushed = g.flush_telemetry().await;
    r.and(flushed)
}

/// The group's event loop: progress, then wait for a message, a due member,
/// the telemetry's hold time or the re-send.
async fn drive(
    g: &mut Group<'_>,
    session: &Session,
    rx: &mut mpsc::UnboundedReceiver<Inbox>,
    gone: &mut watch::Receiver<bool>,
    timeout: Duration,
) -> anyhow::Result<()> {
    let keys = g.keys;
    let run = keys.run.clone();
    let n = g.bodies.len();
    let mut last_change = Instant::now();
    let mut logged_malformed = false;
    loop {
        if g.started {
            if g.progress(session).await? {
                g.last_progress = Instant::now();
            }
            if std::mem::take(&mut g.sent_any) {
                last_change = Instant::now();
            }
        }
        let resend_at = last_change + RESEND_AFTER;
        let wake = g
            .not_due
            .iter()
            .map(|&(d, _)| d)
            .chain(g.telemetry.hold.due())
            .min()
            .map_or(resend_at, |d| d.min(resend_at));
        let msg = tokio::select! {
            // Messages first: a `stop` already received wins over the
            // coordinator's token going.
            biased;
            m = rx.recv() => m,
            _ = tokio::time::sleep_until(wake.into()) => {
                let now = Instant::now();
                for (_, m) in std::mem::take(&mut g.not_due) {
                    g.enqueue(m);
                }
                // Waiting: what is held goes now.
                if g.telemetry.hold.due().is_some_and(|t| now >= t) {
                    g.flush_telemetry().await?;
                }
                if now < resend_at {
                    continue;
                }
                // Re-send after RESEND_AFTER without anything new from us (the
                // duplicates others re-send must not postpone ours).
                last_change = now;
                if g.started {
                    g.resend().await?;
                    for b in &mut g.bodies {
                        b.counters.resends += 1;
                    }
                }
                // Every member done, the coordinator's token gone since its
                // link broke and not back within `timeout`: nothing is
                // waiting for us any more.
                let all_done = g.bodies.iter().all(|b| b.is_done());
                if all_done && *gone.borrow() && g.relink_until.is_some_and(|t| now >= t) {
                    return Ok(());
                }
                let waited = g.last_progress.elapsed();
                let waiting = (0..n).any(|m| !g.bodies[m].is_done() && !g.reported_halt[m]);
                if waiting && waited > timeout {
                    if !g.started {
                        let why = g.rejected_start.as_ref().map_or(String::new(), |r| format!(" ({r})"));
                        bail!("no start from the coordinator within {} s{why}", timeout.as_secs_f64());
                    }
                    bail!(
                        "waited {:.1} s at step {} for: {}",
                        waited.as_secs_f64(),
                        g.min_step(),
                        g.missing()
                    );
                }
                continue;
            }
            r = gone.changed() => {
                // The watcher ends only with the session: gone for good.
                if r.is_ok() && !*gone.borrow_and_update() {
                    // The coordinator's token is back (linked again): re-send
                    // the frames now. Telemetry is re-sent when the
                    // coordinator asks (`ctl/resend`): this token is seen by
                    // the process's session, whose link may come back before
                    // or after this group's own.
                    if g.relink_until.is_some() {
                        g.relink_until = Some(Instant::now() + RELINK_RESEND);
                        g.resend().await?;
                    }
                    continue;
                }
                // A client (no peers, only a router) whose router link
                // broke loses every token at once, the coordinator's too:
                // Zenoh reconnects to its endpoint (perhaps already did, so
                // the link itself proves nothing), the re-sends replace the
                // frames in flight and the coordinator asks for the
                // telemetry it lacks (`ctl/resend`). The wait
                // for inputs is bounded by `timeout` as always. This holds
                // after the last step too: the last telemetry may have been
                // in flight (a router killed at the end of a run); a group
                // whose members are all done waits for the coordinator's
                // token at most `timeout` (below), then leaves.
                if r.is_ok() && session.info().peers_zid().await.next().is_none() {
                    g.relink_until = Some(Instant::now() + timeout);
                    continue;
                }
                // After the last step nothing is lost: the coordinator's
                // `stop` can be overtaken by the deletion of its token
                // (declarations travel at a higher priority than data).
                if g.bodies.iter().all(|b| b.is_done()) {
                    return Ok(());
                }
                bail!("the coordinator disappeared")
            }
        };
        let Some(msg) = msg else {
            bail!("inbox closed")
        };
        // Take everything already queued before pumping again.
        let mut batch = vec![msg];
        while let Ok(m) = rx.try_recv() {
            batch.push(m);
        }
        for msg in batch {
            // The members a message is for (whose counters it may change):
            // the owner of a camera key, the receivers of a world pose, else
            // the first member.
            let (Inbox::World(key, _) | Inbox::Camera(key, _) | Inbox::Ctl(key, _)) = &msg;
            let key = key.clone();
            let mut touched: Vec<usize> = match &msg {
                Inbox::Camera(..) => camera_key(&key)
                    .and_then(|(o, _)| g.pos.get(&o).copied())
                    .into_iter()
                    .collect(),
                Inbox::World(..) => Keys::last(&key)
                    .parse::<u32>()
                    .ok()
                    .and_then(|from| g.world_receivers.get(&from).cloned())
                    .unwrap_or_default(),
                Inbox::Ctl(..) => vec![],
            };
            if touched.is_empty() {
                touched.push(0);
            }
            let before: Vec<[u64; 5]> = touched
                .iter()
                .map(|&m| g.bodies[m].counters.causes())
                .collect();
            let r: Result<(), DecodeError> = match msg {
                Inbox::World(_, b) => {
                    decode::<WorldPose>(&b, &run).map(|(k, w)| g.on_world(&key, k, w))
                }
                Inbox::Camera(_, b) => {
                    decode::<CameraFrame>(&b, &run).map(|(k, c)| g.on_camera(&key, k, c))
                }
                Inbox::Ctl(_, b) => match decode::<CoordinatorToAgent>(&b, &run) {
                    Ok((k, msg)) => {
                        if g.on_ctl(k, msg).await? == Flow::Stop {
                            return Ok(());
                        }
                        Ok(())
                    }
                    Err(e) => Err(e),
                },
            };
            if let Err(e) = r {
                // Counted on the member the message was for.
                let m = touched[0];
                g.bodies[m].counters.malformed += 1;
                if !logged_malformed {
                    eprintln!(
                        "visync-agent: body {}: rejected a message: {e}",
                        g.bodies[m].id()
                    );
                    logged_malformed = true;
                }
            }
            for (&m, b) in touched.iter().zip(&before) {
                g.bodies[m].counters.attribute(keys.relative(&key), *b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(body: u32) -> Telemetry {
        Telemetry {
            body,
            pose: [0.0; 12],
            command_finite: true,
            edges: vec![],
        }
    }

    fn steps(batches: &[TelemetryBatch]) -> Vec<Vec<u64>> {
        batches
            .iter()
            .map(|b| b.iter().map(|s| s.step).collect())
            .collect()
    }

    fn batch(range: std::ops::Range<u64>, members: u32) -> TelemetryBatch {
        range
            .map(|step| StepTelemetry {
                step,
                bodies: (0..members).map(record).collect(),
            })
            .collect()
    }

    /// Every step from `from` on, of bodies `0..members` (the old ask).
    fn from_on(from: u64, members: u32) -> Vec<Lack> {
        (0..members)
            .map(|body| Lack {
                body,
                ranges: vec![],
                from,
            })
            .collect()
    }

    /// The trace of the flake (secure.rs, every link reset): body 5 put
    /// steps 397..=402 while its session had no route to the coordinator,
    /// and went on at once; what it kept must come back when asked, however
    /// many steps it ran since, and only from the asked step on.
    #[test]
    fn kept_telemetry_is_resent_from_the_asked_step_once_per_ask() {
        let t0 = Instant::now();
        let mut k = TelemetryKept::default();
        k.keep(batch(380..397, 1));
        k.keep(batch(397..403, 1)); // lost on the way
        for s in (403..1000).step_by(20) {
            k.keep(batch(s..s + 20, 1));
        }
        let again = k.ask(397, &from_on(397, 1), t0);
        let all: Vec<u64> = steps(&again).concat();
        assert_eq!(all, (397..1003).collect::<Vec<_>>());
        // Whole steps, at most TELEMETRY_RECORDS records per message.
        assert!(again.iter().all(|b| b.len() <= TELEMETRY_RECORDS));
        assert_eq!(again[0].len(), TELEMETRY_RECORDS);
        // The steps before the ask were folded: forgotten.
        assert_eq!(k.steps.front().map(|s| s.step), Some(397));
        assert_eq!(k.records, 1003 - 397);
        // The same ask queued behind it: no second re-send, until later.
        assert!(k
            .ask(397, &from_on(397, 1), t0 + ANSWER_AGAIN / 2)
            .is_empty());
        assert_eq!(
            k.ask(397, &from_on(397, 1), t0 + ANSWER_AGAIN).len(),
            again.len()
        );
        // A later step is answered at once, from that step on.
        assert_eq!(
            steps(&k.ask(990, &from_on(990, 1), t0 + ANSWER_AGAIN))[0][0],
            990
        );
        // A step of more members than a message holds goes alone.
        let mut k = TelemetryKept::default();
        k.keep(batch(0..3, TELEMETRY_RECORDS as u32 + 1));
        assert_eq!(
            steps(&k.ask(0, &from_on(0, TELEMETRY_RECORDS as u32 + 1), t0)),
            [vec![0], vec![1], vec![2]]
        );
    }

    /// A ranged ask: exactly the kept records inside each named body's
    /// ranges and tail come back, none of a body not named, none outside.
    #[test]
    fn kept_telemetry_answers_exactly_the_records_inside_the_ranges() {
        use crate::protocol::StepRange;
        let t0 = Instant::now();
        let mut k = TelemetryKept::default();
        k.keep(batch(0..100, 4)); // members 0..4
        let lacks = [
            Lack {
                body: 1,
                ranges: vec![
                    StepRange { start: 5, end: 8 },
                    StepRange { start: 20, end: 21 },
                ],
                from: 95,
            },
            Lack {
                body: 3,
                ranges: vec![],
                from: 60,
            },
            Lack {
                body: 9, // not a member: ignored
                ranges: vec![],
                from: 0,
            },
        ];
        let again = k.ask(3, &lacks, t0);
        let got: Vec<(u64, u32)> = again
            .iter()
            .flatten()
            .flat_map(|s| s.bodies.iter().map(move |t| (s.step, t.body)))
            .collect();
        let mut want: Vec<(u64, u32)> = vec![];
        for step in 3..100 {
            if (5..8).contains(&step) || step == 20 || step >= 95 {
                want.push((step, 1));
            }
            if step >= 60 {
                want.push((step, 3));
            }
        }
        assert_eq!(got, want);
        // Whole steps of at most TELEMETRY_RECORDS records, each step once.
        assert!(again
            .iter()
            .all(|b| b.iter().map(|s| s.bodies.len()).sum::<usize>() <= TELEMETRY_RECORDS));
        let mut seen: Vec<u64> = steps(&again).concat();
        seen.dedup();
        assert_eq!(seen.len(), steps(&again).concat().len());
        // Nothing is lost: the steps before the ask only are forgotten.
        assert_eq!(k.steps.front().map(|s| s.step), Some(3));
        assert_eq!(k.records, 97 * 4);
    }

    #[test]
    fn kept_telemetry_is_bounded_in_steps_and_records() {
        let mut k = TelemetryKept::default();
        k.keep(batch(0..KEPT_STEPS as u64 + 10, 1));
        assert_eq!(k.steps.len(), KEPT_STEPS);
        assert_eq!(k.steps.front().map(|s| s.step), Some(10));
        // 100 members: the record bound comes first.
        let mut k = TelemetryKept::default();
        k.keep(batch(0..1000, 100));
        assert_eq!(k.records, KEPT_RECORDS / 100 * 100);
        assert_eq!(k.steps.back().map(|s| s.step), Some(999));
        // One step larger than the bound stays (alone).
        let mut k = TelemetryKept::default();
        k.keep(batch(0..2, KEPT_RECORDS as u32 + 1));
        assert_eq!(k.steps.len(), 1);
        assert_eq!(k.steps[0].step, 1);
    }

    #[test]
    fn telemetry_leaves_in_complete_steps_when_full_or_held_too_long() {
        let t0 = Instant::now();
        let mut h = TelemetryHold::new(2);
        // Step 1 of member 7 only: not complete, nothing held to send.
        h.push(1, record(7), t0);
        assert_eq!(h.due(), None);
        assert!(!h.full_or_due(t0 + Duration::from_secs(1)));
        // Steps may complete out of order (members in different steps).
        h.push(2, record(7), t0);
        h.push(2, record(8), t0);
        let later = t0 + TELEMETRY_HOLD / 2;
        h.push(1, record(8), later);
        assert_eq!(
            h.due(),
            Some(t0 + TELEMETRY_HOLD),
            "the first complete step's time"
        );
        assert!(!h.full_or_due(later));
        assert!(h.full_or_due(t0 + TELEMETRY_HOLD));
        let batch = h.take();
        let steps: Vec<(u64, Vec<u32>)> = batch
            .iter()
            .map(|s| (s.step, s.bodies.iter().map(|t| t.body).collect()))
            .collect();
        assert_eq!(steps, [(2, vec![7, 8]), (1, vec![7, 8])]);
        assert_eq!((h.due(), h.take().len()), (None, 0));
        // Full: TELEMETRY_RECORDS records go at once, however recent.
        let mut h = TelemetryHold::new(1);
        for k in 0..TELEMETRY_RECORDS as u64 {
            assert!(!h.full_or_due(t0));
            h.push(k, record(3), t0);
        }
        assert!(h.full_or_due(t0));
        assert_eq!(h.take().len(), TELEMETRY_RECORDS);
        // A step of more members than that goes alone.
        let mut h = TelemetryHold::new(TELEMETRY_RECORDS + 1);
        for b in 0..=TELEMETRY_RECORDS as u32 {
            assert!(!h.full_or_due(t0));
            h.push(0, record(b), t0);
        }
        assert!(h.full_or_due(t0));
    }
}
