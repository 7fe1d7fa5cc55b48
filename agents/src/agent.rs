//! An agent process: hosts one or more bodies, each an async task with its
//! own Zenoh session (or one shared session with `--shared-session`),
//! driving a [`BodyState`] from the messages it receives.

use crate::body::{BodyState, Output, Status};
use crate::net;
use crate::protocol::{
    decode, encode, pose_from_wire, CameraFrame, Ctl, DecodeError, Keys, PlantState, ResumeFile,
    Telemetry, TelemetryBatch, WorldPose,
};
use anyhow::{bail, Context};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, watch};
use visync_core::Model;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Locality, SampleKind};
use zenoh::Session;

#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub scenario: PathBuf,
    /// Scenario ids of the hosted bodies; `None` = all.
    pub bodies: Option<Vec<u32>>,
    pub run: String,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub zenoh_config: Option<PathBuf>,
    /// Index of this process (ping/pong key).
    pub process: u32,
    pub shared_session: bool,
    /// Longest wait for the inputs of one step (and for the start).
    pub timeout: Duration,
    /// Process faults (docs/protocol.md): a restarted process's `--resume` file.
    pub resume: Option<PathBuf>,
    /// Halt at this step unannounced (`--halt-at`: a crash the coordinator
    /// turns into a SIGKILL at an exact step).
    pub halt_at: Option<u64>,
}

/// What a restarted process knows when it starts (its `--resume` file).
#[derive(Debug, Clone)]
struct Resumed {
    step: u64,
    file: ResumeFile,
}

impl Resumed {
    fn read(path: &std::path::Path, run: &str, sha: &str) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("cannot read the resume file {}", path.display()))?;
        let (step, file): (u64, ResumeFile) =
            decode(&bytes, run).with_context(|| format!("resume file {}", path.display()))?;
        if file.scenario_sha256 != sha {
            bail!(
                "resume file {}: written for another scenario file",
                path.display()
            );
        }
        Ok(Resumed { step, file })
    }

    fn plant(&self, id: u32) -> anyhow::Result<&PlantState> {
        self.file
            .bodies
            .iter()
            .find(|(b, _)| *b == id)
            .map(|(_, p)| p)
            .with_context(|| format!("the resume file has no state for body {id}"))
    }
}

/// SHA-256 of the scenario text: the coordinator's `start` carries it so
/// an agent started by hand with another file refuses to run.
pub fn scenario_sha256(text: &str) -> String {
    Sha256::digest(text.as_bytes())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Re-publish the last outputs after this long without any message: a
/// frame sent while the peer mesh was still forming is never lost for good.
/// Express (unbatched) frames measured no faster for ch4_pose and halve the
/// throughput of large networks (one write per message): batch them.
const EXPRESS: bool = false;
const RESEND_AFTER: Duration = Duration::from_millis(50);

pub async fn run(opts: AgentOptions) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&opts.scenario)
        .with_context(|| format!("cannot read scenario {}", opts.scenario.display()))?;
    let model = Model::from_toml(&text, &opts.scenario.display().to_string())?;
    let sha = scenario_sha256(&text);
    let indices: Vec<usize> = match &opts.bodies {
        None => (0..model.bodies.len()).collect(),
        Some(ids) => ids
            .iter()
            .map(|id| {
                model
                    .bodies
                    .iter()
                    .position(|b| b.id == *id)
                    .ok_or_else(|| {
                        anyhow::anyhow!(
                            "--bodies: scenario {} has no body with id {id}",
                            opts.scenario.display()
                        )
                    })
            })
            .collect::<anyhow::Result<_>>()?,
    };
    let keys = Keys::new(&opts.run);
    let resumed = match &opts.resume {
        Some(p) => Some(Resumed::read(p, &opts.run, &sha)?),
        None => None,
    };
    let config = || {
        let listen = if opts.listen.is_empty() && opts.zenoh_config.is_none() {
            vec!["tcp/127.0.0.1:0".to_string()]
        } else {
            opts.listen.clone()
        };
        net::peer_config(opts.zenoh_config.as_deref(), &listen, &opts.connect)
    };
    let process_session = net::open(config()?).await?;

    // Agents exit when the coordinator disappears (its liveliness token goes).
    let (gone_tx, gone_rx) = watch::channel(false);
    let coord = process_session
        .liveliness()
        .declare_subscriber(keys.alive("coordinator"))
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    tokio::spawn(async move {
        while let Ok(s) = coord.recv_async().await {
            if s.kind() == SampleKind::Delete {
                let _ = gone_tx.send(true);
                break;
            }
        }
    });
    spawn_pong(&process_session, &keys, opts.process).await?;

    // Inboxes exist before any body publishes, so in-memory frames of a
    // fast body wait in the channel of a slower one.
    let inboxes: Vec<_> = indices
        .iter()
        .map(|_| mpsc::unbounded_channel::<Inbox>())
        .collect();
    let bus = opts.shared_session.then(|| {
        Arc::new(LocalBus {
            inboxes: indices
                .iter()
                .zip(&inboxes)
                .map(|(&i, (tx, _))| (model.bodies[i].id, tx.clone()))
                .collect(),
        })
    });
    let batch = match opts.shared_session {
        true => Some(spawn_batcher(
            publisher(
                &process_session,
                keys.telemetry_batch(opts.process),
                false,
                Locality::Any,
            )
            .await?,
            keys.run.clone(),
            indices.len(),
        )),
        false => None,
    };
    let mut tasks = vec![];
    for (i, inbox) in indices.into_iter().zip(inboxes) {
        let session = if opts.shared_session {
            process_session.clone()
        } else {
            net::open(config()?).await?
        };
        let (keys, model, sha, gone) = (keys.clone(), model.clone(), sha.clone(), gone_rx.clone());
        let timeout = opts.timeout;
        let (bus, batch) = (bus.clone(), batch.clone());
        let faults = (opts.halt_at, resumed.clone());
        tasks.push(tokio::spawn(async move {
            let id = model.bodies[i].id;
            let r = body_task(
                &session, &keys, model, i, &sha, timeout, gone, inbox, bus, batch, faults,
            )
            .await;
            if let Err(e) = &r {
                // Tell the coordinator before going away.
                let msg = Ctl::Failed {
                    body: id,
                    reason: format!("{e:#}"),
                };
                let _ = session
                    .put(
                        keys.ctl(&format!("report/{id}")),
                        encode(&keys.run, 0, &msg),
                    )
                    .congestion_control(CongestionControl::Block)
                    .await;
            }
            r.with_context(|| format!("body {id}"))
        }));
    }
    let mut first_err = None;
    for t in tasks {
        if let Err(e) = t.await? {
            eprintln!("visync-agent: {e:#}");
            first_err.get_or_insert(e);
        }
    }
    match first_err {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Answer the coordinator's `ctl/ping/<p>` on `ctl/pong/<p>` (baseline RTT).
async fn spawn_pong(session: &Session, keys: &Keys, process: u32) -> anyhow::Result<()> {
    let sub = session
        .declare_subscriber(keys.ctl(&format!("ping/{process}")))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let publ = session
        .declare_publisher(keys.ctl(&format!("pong/{process}")))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let run = keys.run.clone();
    tokio::spawn(async move {
        while let Ok(s) = sub.recv_async().await {
            if let Ok((_, Ctl::Ping { seq })) = decode::<Ctl>(&s.payload().to_bytes(), &run) {
                let _ = publ.put(encode(&run, 0, &Ctl::Pong { seq })).await;
            }
        }
    });
    Ok(())
}

pub(crate) enum Inbox {
    World(Vec<u8>),
    Camera(String, Vec<u8>),
    Ctl(Vec<u8>),
}

/// In-memory delivery between the bodies of one process that share a Zenoh
/// session (`--shared-session`). A frame for a co-hosted body goes straight
/// into its inbox; the Zenoh copy is published for remote subscribers only
/// (`Locality::Remote`), so an outside spy on `visync/**` still sees every
/// world pose and frame, and nobody receives a message twice.
#[derive(Default)]
pub(crate) struct LocalBus {
    inboxes: HashMap<u32, mpsc::UnboundedSender<Inbox>>,
}

impl LocalBus {
    fn inbox(&self, body: u32) -> Option<&mpsc::UnboundedSender<Inbox>> {
        self.inboxes.get(&body)
    }
}

/// Where a re-sendable output goes.
#[derive(Clone, Copy)]
enum Dest {
    World,
    Camera(u32),
}

/// A Zenoh publisher and the co-hosted receivers of the same messages.
struct Link {
    zenoh: Publisher<'static>,
    local: Vec<mpsc::UnboundedSender<Inbox>>,
    /// Some receiver is in another process: wait for it to match.
    remote: bool,
}

impl Link {
    async fn put(&self, key: &str, b: &[u8], camera: bool) -> anyhow::Result<()> {
        for tx in &self.local {
            let _ = tx.send(if camera {
                Inbox::Camera(key.to_string(), b.to_vec())
            } else {
                Inbox::World(b.to_vec())
            });
        }
        self.zenoh
            .put(b.to_vec())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))
    }
}

/// Where a body's telemetry goes: its own key, or the process's batcher.
enum TelemetrySink {
    Own(Publisher<'static>),
    Batch(mpsc::UnboundedSender<(u64, Telemetry)>),
}

/// Collect the telemetry of the `n` bodies of this process step by step and
/// publish each complete step as one [`TelemetryBatch`]: one message per
/// process and step instead of one per body (the coordinator's load).
fn spawn_batcher(
    publ: Publisher<'static>,
    run: String,
    n: usize,
) -> mpsc::UnboundedSender<(u64, Telemetry)> {
    let (tx, mut rx) = mpsc::unbounded_channel::<(u64, Telemetry)>();
    tokio::spawn(async move {
        let mut steps: std::collections::BTreeMap<u64, TelemetryBatch> = Default::default();
        while let Some((k, t)) = rx.recv().await {
            let batch = steps.entry(k).or_default();
            batch.push(t);
            if batch.len() == n {
                let batch = steps.remove(&k).expect("present");
                if publ.put(encode(&run, k, &batch)).await.is_err() {
                    break;
                }
            }
        }
    });
    tx
}

struct Outbox<'a> {
    keys: &'a Keys,
    id: u32,
    world: Option<Link>,
    cameras: HashMap<u32, Link>,
    telemetry: TelemetrySink,
    /// Encoded outputs of the last two steps, for re-sending.
    sent: Vec<(u64, Dest, Vec<u8>)>,
}

impl Outbox<'_> {
    async fn publish(&mut self, out: &mut Vec<Output>, current: u64) -> anyhow::Result<()> {
        let run = &self.keys.run;
        for o in out.drain(..) {
            match o {
                Output::World { step, pose } => {
                    let b = encode(
                        run,
                        step,
                        &WorldPose {
                            body: self.id,
                            pose: pose.to_array(),
                        },
                    );
                    if let Some(l) = &self.world {
                        l.put("", &b, false).await?;
                    }
                    self.sent.push((step, Dest::World, b));
                }
                Output::Camera {
                    observer,
                    step,
                    frame,
                } => {
                    let b = encode(
                        run,
                        step,
                        &CameraFrame {
                            observer,
                            target: self.id,
                            frame: crate::protocol::WireFrame::from_frame(&frame),
                        },
                    );
                    let l = &self.cameras[&observer];
                    let key = if l.local.is_empty() {
                        String::new()
                    } else {
                        self.keys.camera(observer, self.id)
                    };
                    l.put(&key, &b, true).await?;
                    self.sent.push((step, Dest::Camera(observer), b));
                }
                Output::Telemetry { step, telemetry } => match &self.telemetry {
                    TelemetrySink::Own(p) => p
                        .put(encode(run, step, &telemetry))
                        .await
                        .map_err(|e| anyhow::anyhow!("{e}"))?,
                    TelemetrySink::Batch(tx) => {
                        let _ = tx.send((step, telemetry));
                    }
                },
            }
        }
        self.sent.retain(|(s, _, _)| s + 1 >= current);
        Ok(())
    }

    /// Re-publish the last outputs on Zenoh (in-memory deliveries are never lost).
    async fn resend(&self) -> anyhow::Result<()> {
        for (_, d, b) in &self.sent {
            let l = match d {
                Dest::World => self.world.as_ref(),
                Dest::Camera(o) => self.cameras.get(o),
            };
            if let Some(l) = l.filter(|l| l.remote) {
                l.zenoh
                    .put(b.clone())
                    .await
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
            }
        }
        Ok(())
    }
}

async fn publisher(
    session: &Session,
    key: String,
    express: bool,
    destination: Locality,
) -> anyhow::Result<Publisher<'static>> {
    session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .express(express)
        .allowed_destination(destination)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// The link to `receivers`: in memory to the co-hosted ones, Zenoh for the rest.
async fn link(
    session: &Session,
    key: String,
    bus: Option<&LocalBus>,
    receivers: &[u32],
) -> anyhow::Result<Link> {
    let local: Vec<_> = receivers
        .iter()
        .filter_map(|r| bus.and_then(|b| b.inbox(*r)).cloned())
        .collect();
    let remote = local.len() < receivers.len();
    let destination = if bus.is_some() {
        Locality::Remote
    } else {
        Locality::Any
    };
    Ok(Link {
        zenoh: publisher(session, key, EXPRESS, destination).await?,
        local,
        remote,
    })
}

/// Parse `.../camera/<observer>/<target>`.
fn camera_key(key: &str) -> Option<(u32, u32)> {
    let mut it = key.rsplit('/');
    let target = it.next()?.parse().ok()?;
    let observer = it.next()?.parse().ok()?;
    Some((observer, target))
}

#[allow(clippy::too_many_arguments)]
async fn body_task(
    session: &Session,
    keys: &Keys,
    model: Model,
    i: usize,
    sha: &str,
    timeout: Duration,
    mut gone: watch::Receiver<bool>,
    (tx, mut rx): (mpsc::UnboundedSender<Inbox>, mpsc::UnboundedReceiver<Inbox>),
    bus: Option<Arc<LocalBus>>,
    batch: Option<mpsc::UnboundedSender<(u64, Telemetry)>>,
    (halt_at, resumed): (Option<u64>, Option<Resumed>),
) -> anyhow::Result<()> {
    let h = model.h;
    let mut st = BodyState::new(model, i);
    if let Some(k) = halt_at {
        st.crash_at(k);
    }
    let id = st.id();
    let run = keys.run.clone();
    // Co-hosted senders deliver in memory: take only remote publications.
    let origin = if bus.is_some() {
        Locality::Remote
    } else {
        Locality::Any
    };
    let mut subs = vec![];
    let zerr = |e: zenoh::Error| anyhow::anyhow!("{e}");
    // Only the poses of the bodies that see me reach me (the light path).
    for o in st.observer_ids() {
        let tx = tx.clone();
        subs.push(
            session
                .declare_subscriber(keys.world(o))
                .allowed_origin(origin)
                .callback(move |s| {
                    let _ = tx.send(Inbox::World(s.payload().to_bytes().into_owned()));
                })
                .await
                .map_err(zerr)?,
        );
    }
    // One exact-key subscriber per frame I expect: an exact key is a
    // resource in Zenoh's routing tables, so its route is cached; frames on
    // wildcard-only keys are routed by matching every resource (O(N) per
    // message, which stalls a 1000-body run).
    for t in st.target_ids() {
        let tx = tx.clone();
        subs.push(
            session
                .declare_subscriber(keys.camera(id, t))
                .allowed_origin(origin)
                .callback(move |s| {
                    let _ = tx.send(Inbox::Camera(
                        s.key_expr().as_str().to_string(),
                        s.payload().to_bytes().into_owned(),
                    ));
                })
                .await
                .map_err(zerr)?,
        );
    }
    // Everything else sent into my camera: rejected and counted (the exact
    // subscribers above carry the expected frames).
    {
        let tx = tx.clone();
        let expected: std::collections::HashSet<u32> = st.target_ids().into_iter().collect();
        subs.push(
            session
                .declare_subscriber(keys.camera_into(id))
                .callback(move |s| {
                    let key = s.key_expr().as_str();
                    if camera_key(key).is_some_and(|(_, t)| expected.contains(&t)) {
                        return;
                    }
                    let _ = tx.send(Inbox::Camera(
                        key.to_string(),
                        s.payload().to_bytes().into_owned(),
                    ));
                })
                .await
                .map_err(zerr)?,
        );
    }
    for what in ["start", "stop", "event", "resume"] {
        let tx = tx.clone();
        subs.push(
            session
                .declare_subscriber(keys.ctl(what))
                .callback(move |s| {
                    let _ = tx.send(Inbox::Ctl(s.payload().to_bytes().into_owned()));
                })
                .await
                .map_err(zerr)?,
        );
    }
    let bus = bus.as_deref();
    let targets = st.target_ids();
    let world = if targets.is_empty() {
        None
    } else {
        Some(link(session, keys.world(id), bus, &targets).await?)
    };
    let mut cameras = HashMap::new();
    for o in st.observer_ids() {
        cameras.insert(o, link(session, keys.camera(o, id), bus, &[o]).await?);
    }
    let mut outbox = Outbox {
        keys,
        id,
        world,
        cameras,
        telemetry: match batch {
            Some(tx) => TelemetrySink::Batch(tx),
            None => TelemetrySink::Own(
                publisher(session, keys.telemetry(id), false, Locality::Any).await?,
            ),
        },
        sent: vec![],
    };
    // Ready when every remote receiver of my frames and poses is known; the
    // re-send on stall covers a peer that connects later.
    let t_ready = Instant::now();
    loop {
        let mut all = true;
        for l in outbox.world.iter().chain(outbox.cameras.values()) {
            if l.remote {
                all &= l.zenoh.matching_status().await.map_err(zerr)?.matching();
            }
        }
        if all || t_ready.elapsed() > timeout {
            break;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let _token = session
        .liveliness()
        .declare_token(keys.alive(&id.to_string()))
        .await
        .map_err(zerr)?;

    let mut out = vec![];
    let mut started: Option<Instant> = None;
    let mut realtime = false;
    let mut last_progress = Instant::now();
    let mut last_change = Instant::now();
    let mut progress_step = 0;
    let mut reported_done = false;
    let mut reported_halt = false;
    let mut logged_malformed = false;
    if let Some(r) = &resumed {
        // A restarted process: no `ctl/start` comes again; go on at once.
        for ev in &r.file.events {
            st.schedule(ev.step, ev.action.clone())
                .map_err(|e| anyhow::anyhow!("resume file: {e}"))?;
        }
        realtime = r.file.realtime;
        let behind = Duration::from_secs_f64(r.step as f64 * h);
        started = Some(
            Instant::now()
                .checked_sub(behind)
                .unwrap_or_else(Instant::now),
        );
        st.restore(r.step, r.plant(id)?, &mut out);
    }
    loop {
        if let Some(t0) = started {
            loop {
                match st.pump(&mut out) {
                    Status::Ready => {
                        if realtime {
                            let due = t0 + Duration::from_secs_f64((st.step() + 1) as f64 * h);
                            tokio::time::sleep_until(due.into()).await;
                        }
                        st.complete_step(&mut out)?;
                    }
                    Status::Waiting => break,
                    Status::Halted => {
                        if !reported_halt {
                            // The down steps' telemetry first, then the report.
                            outbox.publish(&mut out, st.resend_floor()).await?;
                            let msg = Ctl::Halted {
                                body: id,
                                plant: st.plant_state(),
                            };
                            session
                                .put(
                                    keys.ctl(&format!("report/{id}")),
                                    encode(&run, st.halted_at(), &msg),
                                )
                                .congestion_control(CongestionControl::Block)
                                .await
                                .map_err(zerr)?;
                            reported_halt = true;
                        }
                        // The coordinator decides when it goes on: no timeout.
                        last_progress = Instant::now();
                        break;
                    }
                    Status::Done => {
                        if !reported_done {
                            outbox.publish(&mut out, st.step()).await?;
                            let msg = Ctl::Done {
                                body: id,
                                counters: st.counters.clone(),
                            };
                            session
                                .put(
                                    keys.ctl(&format!("report/{id}")),
                                    encode(&run, st.step(), &msg),
                                )
                                .congestion_control(CongestionControl::Block)
                                .await
                                .map_err(zerr)?;
                            reported_done = true;
                        }
                        break;
                    }
                }
            }
            if !out.is_empty() {
                last_change = Instant::now();
            }
            outbox.publish(&mut out, st.resend_floor()).await?;
            if st.step() != progress_step {
                progress_step = st.step();
                last_progress = Instant::now();
            }
        }
        let msg = tokio::select! {
            m = rx.recv() => m,
            // Re-send after RESEND_AFTER without anything new from me (the
            // duplicates others re-send must not postpone mine).
            _ = tokio::time::sleep_until((last_change + RESEND_AFTER).into()) => {
                last_change = Instant::now();
                if started.is_some() {
                    outbox.resend().await?;
                    st.counters.resends += 1;
                }
                let waited = last_progress.elapsed();
                if !st.is_done() && !reported_halt && waited > timeout {
                    if started.is_none() {
                        bail!("no start from the coordinator within {} s", timeout.as_secs_f64());
                    }
                    bail!(
                        "waited {:.1} s at step {} for: {}",
                        waited.as_secs_f64(),
                        st.step(),
                        st.missing(&run).join(", ")
                    );
                }
                continue;
            }
            _ = gone.changed() => bail!("the coordinator disappeared"),
        };
        let Some(msg) = msg else {
            bail!("inbox closed")
        };
        // Take everything already queued before pumping again.
        let mut batch = vec![msg];
        while let Ok(m) = rx.try_recv() {
            batch.push(m);
        }
        for m in batch {
            let r: Result<(), DecodeError> = match m {
                Inbox::World(b) => decode::<WorldPose>(&b, &run)
                    .map(|(k, w)| st.on_world(w.body, k, pose_from_wire(&w.pose))),
                Inbox::Camera(key, b) => decode::<CameraFrame>(&b, &run).map(|(k, c)| {
                    match (camera_key(&key), c.frame.to_frame()) {
                        (Some((o, t)), Some(f)) if o == c.observer && t == c.target => {
                            st.on_camera(o, t, k, f)
                        }
                        _ => st.counters.unexpected_key += 1,
                    }
                }),
                Inbox::Ctl(b) => match decode::<Ctl>(&b, &run) {
                    Ok((
                        _,
                        Ctl::Start {
                            scenario_sha256,
                            realtime: rt,
                            events,
                        },
                    )) => {
                        if started.is_some() {
                            continue;
                        }
                        if scenario_sha256 != sha {
                            bail!("the coordinator runs another scenario file (SHA-256 {scenario_sha256}, mine {sha})");
                        }
                        for ev in events {
                            if let Err(e) = st.schedule(ev.step, ev.action) {
                                bail!("start: {e}");
                            }
                        }
                        realtime = rt;
                        started = Some(Instant::now());
                        last_progress = Instant::now();
                        st.start(&mut out);
                        Ok(())
                    }
                    Ok((_, Ctl::Stop { reason })) => {
                        if !st.is_done() && !reason.is_empty() {
                            eprintln!(
                                "visync-agent: body {id} stopped at step {}: {reason}",
                                st.step()
                            );
                        }
                        return Ok(());
                    }
                    Ok((_, Ctl::Resume { bodies })) => {
                        if bodies.contains(&id) && reported_halt {
                            st.rejoin(&mut out);
                            reported_halt = false;
                            last_progress = Instant::now();
                        }
                        Ok(())
                    }
                    Ok((k, Ctl::Event(ev))) => {
                        if let Err(e) = st.schedule(ev.step.max(k), ev.action) {
                            eprintln!("visync-agent: body {id}: late event rejected: {e}");
                        }
                        Ok(())
                    }
                    Ok(_) => Ok(()),
                    Err(e) => Err(e),
                },
            };
            if let Err(e) = r {
                st.counters.malformed += 1;
                if !logged_malformed {
                    eprintln!("visync-agent: body {id}: rejected a message: {e}");
                    logged_malformed = true;
                }
            }
        }
    }
}
