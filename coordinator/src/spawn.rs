//! `visync spawn`: run a scenario as distributed agents. Starts the agent
//! processes (bodies spread over them), waits for every body's liveliness
//! token, starts the run, records the telemetry to `run.mcap`, writes the
//! same `summary.json` as `visync run`, stops and reaps every agent.

use crate::faults::{FaultEvent, ProcessFault};
use crate::record::{Recorder, TelemetryFeed};
use crate::secure;
use crate::spawn_faults::{Due, FaultRunner};
use crate::spawn_losses::Losses;
use anyhow::{bail, Context};
use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use visync_agents::agent::scenario_sha256;
use visync_agents::aggregate::Aggregator;
use visync_agents::net;
use visync_agents::protocol::{
    decode, encode, Action as ProtoAction, AgentToCoordinator as FromAgent,
    CoordinatorToAgent as ToAgent, Counters, Event as ProtoEvent, Keys, ResumeFile, Telemetry,
    TelemetryBatch,
};
use visync_core::events::{Action, Event as RunEvent};
use visync_core::Model;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

#[derive(clap::Args, Debug, Clone)]
pub struct SpawnArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Agent processes to start, bodies spread over them in contiguous
    /// blocks (default: one per body, at most 16). 0 = start none and wait
    /// for agents started by hand (`visync-agent --connect ...`).
    #[arg(long, conflicts_with = "partition")]
    pub processes: Option<usize>,
    /// Agent processes given by their bodies: groups of body ids separated
    /// by `;`, ids by `,` (e.g. `1,2,3;4,5`); every body in exactly one group.
    #[arg(long)]
    pub partition: Option<String>,
    /// Timed event script (JSON): a list of `{"step": k, "action": A}` with
    /// A one of `{"leader_velocity": [6 numbers] | null}`,
    /// `{"edge_dropped": {"edge": e, "dropped": bool}}` (e: index into the
    /// scenario's edges, observer order), `{"pixel_std": s}`, or a process
    /// fault `{"kill_agent" | "restart_agent" | "pause_agent" |
    /// "resume_agent": {"body": id}}` on the agent process hosting body `id`
    /// (docs/protocol.md, "Process faults"). An event at step k acts before
    /// step k runs, as in `visync campaign`.
    #[arg(long)]
    pub events: Option<PathBuf>,
    /// Output directory (default `out/<scenario name>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Zenoh endpoint the coordinator listens on, repeatable (default a
    /// free port on 127.0.0.1). Outside peers or routers may connect to it.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh JSON5 configuration file for the coordinator and its agents
    /// (with --insecure only: a secure run generates its own).
    #[arg(long, requires = "insecure")]
    pub zenoh_config: Option<PathBuf>,
    /// Plain TCP without authentication or access control (the pre-TLS
    /// behaviour): any process that reaches the endpoint can read and
    /// forge every message of the run.
    #[arg(long)]
    pub insecure: bool,
    /// Where the run's CA, certificates, keys and per-process Zenoh
    /// configurations go (default `<out>/credentials`).
    #[arg(long, conflicts_with = "insecure")]
    pub credentials: Option<PathBuf>,
    /// Write a Zenoh JSON5 configuration for a read-only observer (the
    /// monitor certificate, the CA, the coordinator's endpoint) to FILE.
    #[arg(long, conflicts_with = "insecure")]
    pub monitor_config: Option<PathBuf>,
    /// Meet the agents through a Zenoh router at this TLS endpoint instead
    /// of listening: every session, the coordinator's too, is a client of
    /// it, and the router enforces the access control. Writes the router's
    /// configuration to `<credentials>/router.json5` (`zenohd -c` it).
    #[arg(long, conflicts_with = "insecure")]
    pub router: Option<String>,
    /// Pace the steps to the wall clock (step k at k h).
    #[arg(long)]
    pub realtime: bool,
    /// Run id (a key chunk; default: generated).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Longest wait (s) for one step's inputs in an agent, and for the
    /// agents to join.
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
    /// One Zenoh session and one task per agent process instead of one per
    /// body (large networks): co-hosted bodies exchange poses and frames in
    /// memory, telemetry goes as one batch per process and step.
    #[arg(long)]
    pub shared_session: bool,
    /// Record every n-th step to run.mcap (the summary uses every step).
    #[arg(long, default_value_t = 1)]
    pub record_every: u64,
    #[command(flatten)]
    pub live: crate::record::LiveArgs,
    /// Measure the raw Zenoh round trip with agent process 0 this many
    /// times before the run (written to agents.json).
    #[arg(long, default_value_t = 0)]
    pub ping: u32,
    /// Worker threads of each agent's async runtime.
    #[arg(long, default_value_t = 1)]
    pub agent_threads: usize,
    /// The `visync-agent` executable (default: next to `visync`).
    #[arg(long)]
    pub agent_bin: Option<PathBuf>,
}

/// The agent processes; killed and reaped on drop, whatever happened.
struct Agents {
    procs: Vec<(Vec<u32>, Child)>,
    /// Processes killed on purpose and not restarted yet (process faults).
    killed: HashSet<usize>,
}

impl Agents {
    /// First process that exited (not on purpose), with its bodies and status.
    fn exited(&mut self) -> Option<(Vec<u32>, std::process::ExitStatus)> {
        for (p, (ids, c)) in self.procs.iter_mut().enumerate() {
            if self.killed.contains(&p) {
                continue;
            }
            if let Ok(Some(st)) = c.try_wait() {
                return Some((ids.clone(), st));
            }
        }
        None
    }

    /// Wait up to `grace` for every process to exit, then kill the rest.
    fn reap(&mut self, grace: Duration) {
        let t = Instant::now();
        for (_, c) in &mut self.procs {
            while t.elapsed() < grace {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            if !matches!(c.try_wait(), Ok(Some(_))) {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
    }
}

impl Drop for Agents {
    fn drop(&mut self) {
        self.reap(Duration::ZERO);
    }
}

fn agent_binary(args: &SpawnArgs) -> anyhow::Result<PathBuf> {
    if let Some(p) = &args.agent_bin {
        return Ok(p.clone());
    }
    let me = std::env::current_exe().context("cannot locate the visync executable")?;
    let p = me.with_file_name(format!("visync-agent{}", std::env::consts::EXE_SUFFIX));
    if !p.exists() {
        bail!(
            "{} not found: build it (cargo build --release -p visync-agents) or pass --agent-bin",
            p.display()
        );
    }
    Ok(p)
}

pub(crate) fn valid_run_id(id: &str) -> bool {
    !id.is_empty()
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// Bodies in depth-first order over the visibility graph (edges taken
/// both ways, neighbours in scenario order, components one after the
/// other): contiguous runs of this order are connected pieces of the
/// graph (subtrees of a tree), so few frames cross processes.
fn visibility_order(model: &Model) -> Vec<usize> {
    let n = model.bodies.len();
    let mut adj = vec![vec![]; n];
    for e in &model.edges {
        adj[e.observer].push(e.target);
        adj[e.target].push(e.observer);
    }
    for a in &mut adj {
        a.sort_unstable();
        a.dedup();
    }
    let mut seen = vec![false; n];
    let mut order = Vec::with_capacity(n);
    for root in 0..n {
        if seen[root] {
            continue;
        }
        let mut stack = vec![root];
        while let Some(i) = stack.pop() {
            if std::mem::replace(&mut seen[i], true) {
                continue;
            }
            order.push(i);
            stack.extend(adj[i].iter().rev().filter(|&&j| !seen[j]));
        }
    }
    order
}

/// Blocks of body ids, one per process: contiguous runs of
/// [`visibility_order`], ids sorted within a block.
fn spread(model: &Model, processes: usize) -> Vec<Vec<u32>> {
    let order = visibility_order(model);
    let n = processes.clamp(1, order.len());
    let mut out = vec![];
    for p in 0..n {
        let (a, b) = (p * order.len() / n, (p + 1) * order.len() / n);
        let mut ids: Vec<u32> = order[a..b].iter().map(|&i| model.bodies[i].id).collect();
        ids.sort_unstable();
        out.push(ids);
    }
    out
}

/// `--partition 1,2;3,4,5` into process blocks of body ids.
fn partition(model: &Model, text: &str) -> anyhow::Result<Vec<Vec<u32>>> {
    let ids: Vec<u32> = model.bodies.iter().map(|b| b.id).collect();
    let mut seen = HashSet::new();
    let mut out = vec![];
    for group in text.split(';') {
        let mut block = vec![];
        for id in group.split(',').map(str::trim) {
            let b: u32 = id
                .parse()
                .ok()
                .filter(|b| ids.contains(b))
                .with_context(|| {
                    format!("--partition = {text}: `{id}` is not a body id of the scenario (ids: {ids:?})")
                })?;
            if !seen.insert(b) {
                bail!("--partition = {text}: body {b} is in two groups");
            }
            block.push(b);
        }
        out.push(block);
    }
    if let Some(b) = ids.iter().find(|b| !seen.contains(b)) {
        bail!("--partition = {text}: body {b} is in no group");
    }
    Ok(out)
}

/// An event script: the protocol's events, and the process faults (still
/// to be paired per process) with their position in the script.
struct Script {
    events: Vec<ProtoEvent>,
    faults: Vec<(usize, FaultEvent)>,
}

/// Read and check an event script; the protocol's events, in step order
/// (file order within a step).
fn read_events(path: &std::path::Path, model: &Model) -> anyhow::Result<Script> {
    let text = crate::input::read_text(path)?;
    parse_events(&text, &path.display().to_string(), model)
}

/// Parse and check the text of an event script (`file` names it in errors).
fn parse_events(text: &str, file: &str, model: &Model) -> anyhow::Result<Script> {
    let file = visync_core::scenario::clip(file, 200);
    let script: Vec<RunEvent> =
        serde_json::from_str(text).with_context(|| format!("{file}: not an event script"))?;
    let mut out = vec![];
    let mut faults = vec![];
    for (n, ev) in script.into_iter().enumerate() {
        if ev.step >= model.steps {
            bail!(
                "{file}: event {n}: step = {}: not before the end of the run ({} steps)",
                ev.step,
                model.steps
            );
        }
        if let Err(e) = ev.action.check(model) {
            bail!("{file}: event {n}: {e}");
        }
        if let Some((body, op)) = ev.action.fault() {
            let i = model.body_index(body).unwrap_or(0); // checked above
            faults.push((
                n,
                FaultEvent {
                    step: ev.step,
                    body: i,
                    op,
                },
            ));
            continue;
        }
        if let Action::EstimateError { .. } = ev.action {
            bail!(
                "{file}: event {n}: estimate_error: moving an observer's estimate is a test \
                 of the in-process simulator (`visync campaign`, backend \"inproc\")"
            );
        }
        out.push(ProtoEvent {
            step: ev.step,
            action: ProtoAction::Event(ev.action),
        });
    }
    out.sort_by_key(|e| e.step);
    Ok(Script {
        events: out,
        faults,
    })
}

/// Pair a script's process faults over the process layout (body ids).
fn pair_faults(
    path: &std::path::Path,
    model: &Model,
    script: &Script,
    blocks: &[Vec<u32>],
) -> anyhow::Result<Vec<ProcessFault>> {
    let index = |id: &u32| model.body_index(*id).unwrap_or(0);
    let layout: Vec<Vec<usize>> = blocks
        .iter()
        .map(|g| g.iter().map(index).collect())
        .collect();
    let evs: Vec<FaultEvent> = script.faults.iter().map(|(_, e)| *e).collect();
    crate::faults::pair(&evs, &layout).map_err(|e| {
        let (n, ev) = script.faults[e.event];
        anyhow::anyhow!(
            "{}: event {n}: {}.body = {}: {}",
            path.display(),
            ev.op.name(),
            model.bodies[ev.body].id,
            e.reason
        )
    })
}

/// The process layout of `--processes N` / `--partition P` (none for 0).
pub fn layout(
    model: &Model,
    processes: Option<usize>,
    partition_text: Option<&str>,
) -> anyhow::Result<Vec<Vec<u32>>> {
    Ok(match (partition_text, processes) {
        (Some(p), _) => partition(model, p)?,
        (None, Some(0)) => vec![],
        (None, Some(n)) => spread(model, n),
        (None, None) => default_blocks(model),
    })
}

/// The event-script reader end to end on a text, for the fuzz tests: parse,
/// check, pair the process faults over the default layout.
#[cfg(test)]
pub fn fuzz_events(text: &str, file: &str, model: &Model) -> Result<(), String> {
    let script = parse_events(text, file, model).map_err(|e| format!("{e:#}"))?;
    pair_faults(
        std::path::Path::new(file),
        model,
        &script,
        &default_blocks(model),
    )
    .map(|_| ())
    .map_err(|e| format!("{e:#}"))
}

/// The default process layout of `visync spawn`: one process per body
/// (blocks of the visibility order when there are more than 16 bodies).
pub fn default_blocks(model: &Model) -> Vec<Vec<u32>> {
    spread(model, model.bodies.len().min(16))
}

/// The command line of the agent process `p` hosting `ids`; `config` is
/// its Zenoh configuration (a secure run's per-process one).
#[allow(clippy::too_many_arguments)]
fn agent_command(
    args: &SpawnArgs,
    bin: &std::path::Path,
    scenario: &std::path::Path,
    ids: &[u32],
    run_id: &str,
    connect: &str,
    p: usize,
    halt_at: Option<u64>,
    config: Option<&std::path::Path>,
) -> Command {
    let list: Vec<String> = ids.iter().map(u32::to_string).collect();
    let mut cmd = Command::new(bin);
    cmd.arg("--scenario")
        .arg(scenario)
        .arg("--bodies")
        .arg(list.join(","))
        .arg("--run")
        .arg(run_id)
        .arg("--connect")
        .arg(connect)
        .arg("--process")
        .arg(p.to_string())
        .arg("--timeout")
        .arg(args.timeout.to_string())
        .arg("--threads")
        .arg(args.agent_threads.to_string());
    if args.shared_session {
        cmd.arg("--shared-session");
    }
    if let Some(c) = config {
        cmd.arg("--zenoh-config").arg(c);
    }
    if let Some(k) = halt_at {
        cmd.arg("--halt-at").arg(k.to_string());
    }
    cmd
}

/// Freeze (SIGSTOP) or continue (SIGCONT) an agent process: a pause.
#[cfg(unix)]
fn freeze(child: &Child, frozen: bool) -> anyhow::Result<()> {
    let sig = if frozen { libc::SIGSTOP } else { libc::SIGCONT };
    let pid = libc::pid_t::try_from(child.id()).context("agent pid out of range")?;
    // SAFETY: kill(2) on our own child's pid; no memory is touched.
    if unsafe { libc::kill(pid, sig) } != 0 {
        bail!(
            "cannot signal agent process {pid}: {}",
            std::io::Error::last_os_error()
        );
    }
    Ok(())
}

#[cfg(not(unix))]
fn freeze(_child: &Child, _frozen: bool) -> anyhow::Result<()> {
    bail!("pausing an agent process needs a Unix system")
}

/// What carrying out a process fault needs from the run.
struct FaultContext<'a> {
    args: &'a SpawnArgs,
    bin: Option<PathBuf>,
    scenario: &'a std::path::Path,
    run_id: &'a str,
    connect: &'a str,
    out: &'a std::path::Path,
    start: &'a ToAgent,
    /// Zenoh configuration of each agent process.
    configs: &'a [Option<PathBuf>],
}

/// Carry out one due process fault (docs/protocol.md, "Process faults").
async fn apply_fault(
    due: Due,
    agents: &mut Agents,
    runner: &FaultRunner,
    session: &zenoh::Session,
    keys: &Keys,
    cx: &FaultContext<'_>,
) -> anyhow::Result<()> {
    match due {
        Due::Kill { process } => {
            let c = &mut agents.procs[process].1;
            let _ = c.kill(); // SIGKILL on Unix
            let _ = c.wait();
            if runner.is_killed(process) {
                agents.killed.insert(process);
            }
        }
        Due::Stop { process } => freeze(&agents.procs[process].1, true)?,
        Due::Continue {
            process,
            step,
            bodies,
        } => {
            freeze(&agents.procs[process].1, false)?;
            session
                .put(
                    keys.ctl("resume"),
                    encode(cx.run_id, step, &ToAgent::Resume { bodies }),
                )
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        Due::Restart {
            process,
            step,
            plants,
        } => {
            let ToAgent::Start {
                scenario_sha256,
                realtime,
                events,
            } = cx.start
            else {
                bail!("internal: no start message to resume from");
            };
            let file = ResumeFile {
                scenario_sha256: scenario_sha256.clone(),
                realtime: *realtime,
                events: events.clone(),
                bodies: plants,
            };
            let path = cx.out.join(format!("resume-p{process}-{step}.bin"));
            std::fs::write(&path, encode(cx.run_id, step, &file))
                .with_context(|| format!("cannot write {}", path.display()))?;
            let bin = cx.bin.as_ref().context("no agent executable")?;
            let ids = agents.procs[process].0.clone();
            // A later crash of the restarted process is its own `--halt-at`.
            let halt = runner.crash_step(process).filter(|&k| k > step);
            let mut cmd = agent_command(
                cx.args,
                bin,
                cx.scenario,
                &ids,
                cx.run_id,
                cx.connect,
                process,
                halt,
                cx.configs[process].as_deref(),
            );
            cmd.arg("--resume").arg(&path);
            let child = cmd
                .spawn()
                .with_context(|| format!("cannot restart {}", bin.display()))?;
            agents.procs[process].1 = child;
            agents.killed.remove(&process);
        }
    }
    Ok(())
}

/// The endpoint agents connect to: the first listen endpoint, with a
/// wildcard address replaced by loopback.
fn connect_endpoint(listen: &str) -> String {
    listen
        .replace("0.0.0.0", "127.0.0.1")
        .replace("[::]", "127.0.0.1")
}

/// Forward every sample on `key` to the coordinator's event loop as `wrap(payload)`.
async fn forward(
    session: &zenoh::Session,
    key: String,
    tx: &mpsc::UnboundedSender<Event>,
    wrap: fn(String, Vec<u8>) -> Event,
) -> anyhow::Result<zenoh::pubsub::Subscriber<()>> {
    let tx = tx.clone();
    session
        .declare_subscriber(key)
        .callback(move |s| {
            let key = s.key_expr().as_str().to_string();
            let _ = tx.send(wrap(key, s.payload().to_bytes().into_owned()));
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// How long a lost agent may take to explain itself (its `Failed` report).
const LOSS_GRACE: Duration = Duration::from_millis(300);

enum Event {
    Alive(String, bool),
    /// Samples: key, payload.
    Telemetry(String, Vec<u8>),
    TelemetryBatch(String, Vec<u8>),
    Report(String, Vec<u8>),
    Pong(Vec<u8>),
    Interrupt,
}

pub fn main(args: SpawnArgs) -> anyhow::Result<ExitCode> {
    if !(args.timeout > 0.0 && args.timeout.is_finite()) {
        bail!(
            "--timeout = {}: must be a positive number of seconds",
            args.timeout
        );
    }
    if args.record_every == 0 {
        bail!("--record-every = 0: must be at least 1");
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(coordinate(args))
}

#[derive(serde::Serialize)]
struct AgentsReport {
    run_id: String,
    processes: Vec<Vec<u32>>,
    steps_per_second: f64,
    run_wall_time_s: f64,
    ping_round_trips: usize,
    ping_rtt_median_us: Option<f64>,
    ping_rtt_mean_us: Option<f64>,
    counters: BTreeMap<u32, Counters>,
    rejected_telemetry: u64,
    /// Messages the coordinator dropped (undecodable, out-of-step,
    /// duplicate, on the wrong key), by key and cause.
    coordinator: Counters,
    /// Plain TCP, no authentication, no access control (`--insecure`).
    insecure: bool,
    /// Bodies whose agent process exited or whose liveliness token went
    /// during the run (empty unless the run aborted for it).
    lost_bodies: Vec<u32>,
    /// Times every lost liveliness token came back and the run went on.
    links_recovered: u32,
}

async fn coordinate(args: SpawnArgs) -> anyhow::Result<ExitCode> {
    let t_wall = Instant::now();
    let (model, text) = crate::run::load_model_text(&args.scenario)?;
    let sha = scenario_sha256(&text);
    let script = match &args.events {
        Some(p) => read_events(p, &model)?,
        None => Script {
            events: vec![],
            faults: vec![],
        },
    };
    let blocks = layout(&model, args.processes, args.partition.as_deref())?;
    let faults = match &args.events {
        Some(p) if !script.faults.is_empty() => {
            if blocks.is_empty() {
                bail!(
                    "{}: process faults need the agent processes started by visync spawn (not --processes 0)",
                    p.display()
                );
            }
            pair_faults(p, &model, &script, &blocks)?
        }
        _ => vec![],
    };
    let mut runner = FaultRunner::new(&model, &blocks, &faults);
    let mut events = script.events;
    events.extend(runner.start_events());
    events.sort_by_key(|e| e.step);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&model.name));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let run_id = match &args.run_id {
        Some(r) if valid_run_id(r) => r.clone(),
        Some(r) => bail!("--run-id = {r}: use letters, digits, '-' and '_' only"),
        None => format!(
            "r{:x}{:x}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.subsec_nanos())
                .unwrap_or(0)
        ),
    };
    let keys = Keys::new(&run_id);
    let scheme = if args.insecure { "tcp" } else { "tls" };
    let listen = if args.listen.is_empty() {
        vec![format!("{scheme}/127.0.0.1:{}", net::free_loopback_port()?)]
    } else {
        args.listen.clone()
    };
    // Agents connect to the router if there is one, else to the coordinator.
    let connect = args
        .router
        .clone()
        .unwrap_or_else(|| connect_endpoint(&listen[0]));
    // Agents started by hand (`--processes 0`) get the default layout's
    // certificates: one per body (blocks of the visibility order beyond 16).
    let principals = if blocks.is_empty() {
        default_blocks(&model)
    } else {
        blocks.clone()
    };
    let (config, agent_configs) = if args.insecure {
        eprintln!(
            "warning: --insecure: plain TCP without authentication or access control; any process reaching {} can read and forge every message of the run",
            listen.join(", ")
        );
        (
            net::peer_config(args.zenoh_config.as_deref(), &listen, &[])?,
            vec![args.zenoh_config.clone(); principals.len()],
        )
    } else {
        secure::check_tls_endpoints("--listen", &listen)?;
        let dir = args
            .credentials
            .clone()
            .unwrap_or_else(|| out.join("credentials"));
        let topology = match &args.router {
            Some(r) => secure::Topology::Router(r),
            None => secure::Topology::Peers {
                listen: &listen,
                connect: &connect,
            },
        };
        secure::configure(
            &dir,
            &model,
            &keys,
            &principals,
            topology,
            args.monitor_config.as_deref(),
        )?
    };
    let session = net::open(config).await?;
    let zerr = |e: zenoh::Error| anyhow::anyhow!("{e}");

    let (tx, mut rx) = mpsc::unbounded_channel::<Event>();
    let _alive_sub = {
        let tx = tx.clone();
        session
            .liveliness()
            .declare_subscriber(keys.alive_all())
            .history(true)
            .callback(move |s| {
                let who = Keys::last(s.key_expr().as_str()).to_string();
                let _ = tx.send(Event::Alive(who, s.kind() == SampleKind::Put));
            })
            .await
            .map_err(zerr)?
    };
    // Exact keys: Zenoh caches the route of a key it has a resource for.
    let mut subs = vec![];
    for b in &model.bodies {
        subs.push(forward(&session, keys.telemetry(b.id), &tx, Event::Telemetry).await?);
    }
    // `--shared-session` agents send one batch per process and step; agents
    // started by hand may have any process index.
    let batch_keys: Vec<String> = match (args.shared_session, blocks.len()) {
        (false, _) => vec![],
        (true, 0) => vec![keys.telemetry_batch_all()],
        (true, n) => (0..n as u32).map(|p| keys.telemetry_batch(p)).collect(),
    };
    for k in batch_keys {
        subs.push(forward(&session, k, &tx, Event::TelemetryBatch).await?);
    }
    subs.push(forward(&session, keys.ctl("report/*"), &tx, Event::Report).await?);
    subs.push(forward(&session, keys.ctl("pong/0"), &tx, |_, b| Event::Pong(b)).await?);
    {
        let tx = tx.clone();
        // A second handler cannot be installed (e.g. in tests): run without one.
        let _ = ctrlc::set_handler(move || {
            let _ = tx.send(Event::Interrupt);
        });
    }
    let _token = session
        .liveliness()
        .declare_token(keys.alive("coordinator"))
        .await
        .map_err(zerr)?;

    let scenario_abs = std::fs::canonicalize(&args.scenario)?;
    let mut agents = Agents {
        procs: vec![],
        killed: HashSet::new(),
    };
    let mut bin_path = None;
    if !blocks.is_empty() {
        let bin = agent_binary(&args)?;
        bin_path = Some(bin.clone());
        for (p, ids) in blocks.iter().enumerate() {
            let halt = runner.crash_step(p);
            let mut cmd = agent_command(
                &args,
                &bin,
                &scenario_abs,
                ids,
                &run_id,
                &connect,
                p,
                halt,
                agent_configs[p].as_deref(),
            );
            let child = cmd
                .spawn()
                .with_context(|| format!("cannot start {}", bin.display()))?;
            agents.procs.push((ids.clone(), child));
        }
    } else {
        eprintln!("visync spawn: run id {run_id}; waiting for agents:");
        for (p, ids) in principals.iter().enumerate() {
            let list: Vec<String> = ids.iter().map(u32::to_string).collect();
            let config = agent_configs[p].as_ref().map_or(String::new(), |c| {
                format!(" --zenoh-config {}", c.display())
            });
            eprintln!(
                "  visync-agent --scenario {} --run {run_id} --connect {connect} --process {p} --bodies {}{config}",
                args.scenario.display(),
                list.join(",")
            );
        }
    }

    // Wait for every body's liveliness token.
    let all: HashSet<String> = model.bodies.iter().map(|b| b.id.to_string()).collect();
    let mut alive: HashSet<String> = HashSet::new();
    let join_deadline = Instant::now() + Duration::from_secs_f64(args.timeout.max(30.0));
    while !all.is_subset(&alive) {
        if let Some((ids, st)) = agents.exited() {
            bail!("the agent process of bodies {ids:?} exited before the start ({st})");
        }
        if Instant::now() > join_deadline {
            let mut missing: Vec<&String> = all.difference(&alive).collect();
            missing.sort();
            bail!(
                "bodies {missing:?} did not join within {:.0} s",
                args.timeout.max(30.0)
            );
        }
        match tokio::time::timeout(Duration::from_millis(100), rx.recv()).await {
            Ok(Some(Event::Alive(who, true))) => {
                alive.insert(who);
            }
            Ok(Some(Event::Alive(who, false))) => {
                alive.remove(&who);
            }
            Ok(Some(Event::Interrupt)) => bail!("interrupted"),
            _ => {}
        }
    }

    // Baseline: raw Zenoh round trip with agent process 0.
    let mut rtts = vec![];
    if args.ping > 0 {
        let ping_key = keys.ctl("ping/0");
        let publ = session
            .declare_publisher(ping_key)
            .congestion_control(CongestionControl::Block)
            .express(true)
            .await
            .map_err(zerr)?;
        // Wait until agent 0's ping subscriber is known.
        let t = Instant::now();
        while !publ.matching_status().await.map_err(zerr)?.matching() && t.elapsed().as_secs() < 5 {
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        for seq in 0..args.ping as u64 {
            let t0 = Instant::now();
            publ.put(encode(&run_id, 0, &ToAgent::Ping { seq }))
                .await
                .map_err(zerr)?;
            loop {
                match tokio::time::timeout(Duration::from_secs(2), rx.recv()).await {
                    Ok(Some(Event::Pong(b))) => {
                        if let Ok((_, FromAgent::Pong { seq: s })) =
                            decode::<FromAgent>(&b, &run_id)
                        {
                            if s == seq {
                                rtts.push(t0.elapsed().as_secs_f64() * 1e6);
                                break;
                            }
                        }
                    }
                    Ok(Some(_)) => {}
                    _ => bail!("no pong from agent process 0 within 2 s"),
                }
            }
        }
    }

    let mut recorder = Recorder::create(&out.join("run.mcap"), &model, &args.live.options())?;
    let mut feed = TelemetryFeed::default();
    let mut agg = Aggregator::new(model.clone(), "agents");
    let start = ToAgent::Start {
        scenario_sha256: sha,
        realtime: args.realtime,
        events,
    };
    session
        .put(keys.ctl("start"), encode(&run_id, 0, &start))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(zerr)?;
    let fault_cx = FaultContext {
        args: &args,
        bin: bin_path,
        scenario: &scenario_abs,
        run_id: &run_id,
        connect: &connect,
        out: &out,
        start: &start,
        configs: &agent_configs,
    };
    let t_run = Instant::now();
    let mut counters = BTreeMap::new();
    // What the coordinator itself dropped, by key and cause.
    let mut dropped = Counters::default();
    let mut last_telemetry = Instant::now();
    let stall = Duration::from_secs_f64(args.timeout + 5.0);
    let mut aborted: Option<String> = None;
    let mut lost = Losses::default();
    let mut router_gone: Option<String> = None;
    let mut last_child_check = Instant::now();
    while !agg.is_finished() {
        let ev = tokio::time::timeout(Duration::from_millis(100), rx.recv()).await;
        match ev {
            // No message aborts the run: what cannot be used is dropped
            // and counted by key and cause (design.md §9).
            Ok(Some(Event::Telemetry(key, b))) => {
                let before = dropped.causes();
                match decode::<Telemetry>(&b, &run_id) {
                    // The key names the sender.
                    Ok((_, t)) if Keys::last(&key) != t.body.to_string() => {
                        dropped.unexpected_key += 1
                    }
                    Ok((k, t)) => match agg.check(k, &t) {
                        Ok(()) => {
                            last_telemetry = Instant::now();
                            runner.on_telemetry(t.body, k);
                            take_telemetry(
                                k,
                                t,
                                &args,
                                &model,
                                (&mut recorder, &mut feed),
                                &mut agg,
                            )?;
                        }
                        Err(cause) => dropped.count(cause),
                    },
                    Err(_) => dropped.malformed += 1,
                }
                dropped.attribute(keys.relative(&key), before);
            }
            Ok(Some(Event::TelemetryBatch(key, b))) => {
                let before = dropped.causes();
                // Process p's batch carries only p's bodies.
                let hosted = Keys::last(&key)
                    .parse::<usize>()
                    .ok()
                    .and_then(|p| blocks.get(p));
                match decode::<TelemetryBatch>(&b, &run_id) {
                    Ok((k, batch)) => {
                        for t in batch {
                            if hosted.is_some_and(|h| !h.contains(&t.body)) {
                                dropped.unexpected_key += 1;
                                continue;
                            }
                            match agg.check(k, &t) {
                                Ok(()) => {
                                    last_telemetry = Instant::now();
                                    runner.on_telemetry(t.body, k);
                                    take_telemetry(
                                        k,
                                        t,
                                        &args,
                                        &model,
                                        (&mut recorder, &mut feed),
                                        &mut agg,
                                    )?;
                                }
                                Err(cause) => dropped.count(cause),
                            }
                        }
                    }
                    Err(_) => dropped.malformed += 1,
                }
                dropped.attribute(keys.relative(&key), before);
            }
            Ok(Some(Event::Alive(who, false)))
                if who.parse().is_ok_and(|b| runner.on_token_lost(b)) => {}
            Ok(Some(Event::Alive(who, true))) if lost.any() => {
                if let Ok(b) = who.parse() {
                    lost.token_back(b);
                }
                if !lost.any() {
                    // Reconnected (the router restarted, a link reset):
                    // the bodies re-send what was in flight.
                    router_gone = None;
                    eprintln!(
                        "visync spawn: every lost liveliness token is back after step {}; the run goes on",
                        agg.last_step().map_or("none".into(), |k| k.to_string())
                    );
                }
            }
            Ok(Some(Event::Alive(who, false))) if who != "coordinator" => {
                if let Ok(b) = who.parse() {
                    lost.token_lost(b);
                }
                // Asked now, not at the end of the grace: a router
                // restarted meanwhile would hide that it went.
                if router_gone.is_none() {
                    router_gone = secure::router_lost(&session, args.router.as_deref()).await;
                }
            }
            Ok(Some(Event::Report(key, b))) => {
                let before = dropped.causes();
                // A report names its body in its key (`ctl/report/<i>`,
                // which only i's process may put in a secure run); pongs
                // come on `ctl/pong/<p>`, before the run.
                let of_key = |body: &u32| Keys::last(&key) == body.to_string();
                match decode::<FromAgent>(&b, &run_id) {
                    Ok((_, FromAgent::Failed { body, reason })) if of_key(&body) => {
                        aborted = Some(format!("body {body} failed: {reason}"));
                    }
                    Ok((_, FromAgent::Done { body, counters: c })) if of_key(&body) => {
                        counters.insert(body, c);
                    }
                    Ok((k, FromAgent::Halted { body, plant })) if of_key(&body) => {
                        runner.on_halted(body, k, plant)
                    }
                    Ok(_) => dropped.unexpected_key += 1,
                    Err(_) => dropped.malformed += 1,
                }
                dropped.attribute(keys.relative(&key), before);
            }
            Ok(Some(Event::Interrupt)) => aborted = Some("interrupted".into()),
            Ok(Some(_)) => {}
            Ok(None) => aborted = Some("event channel closed".into()),
            Err(_) => {}
        }
        if aborted.is_none() {
            for due in runner.poll(Instant::now()) {
                if let Err(e) =
                    apply_fault(due, &mut agents, &runner, &session, &keys, &fault_cx).await
                {
                    aborted = Some(format!("process fault: {e:#}"));
                }
            }
        }
        if aborted.is_none() && last_child_check.elapsed() > Duration::from_millis(100) {
            last_child_check = Instant::now();
            if let Some((ids, st)) = agents.exited() {
                lost.process_exited(ids, st);
            }
        }
        // A failing agent reports why before it goes: prefer that report
        // to the bare loss when it arrives within LOSS_GRACE; what went in
        // that time is named together. Tokens that went without a process
        // exiting get `--timeout` to come back (broken links reconnect).
        if aborted.is_none() && lost.due(LOSS_GRACE, Duration::from_secs_f64(args.timeout)) {
            let step = agg.last_step().map_or("none".into(), |k| k.to_string());
            if router_gone.is_none() {
                router_gone = secure::router_lost(&session, args.router.as_deref()).await;
            }
            aborted = Some(match &router_gone {
                Some(why) => format!("{why} after step {step}"),
                None => lost.describe(&blocks, &step),
            });
        }
        if aborted.is_none() && last_telemetry.elapsed() > stall {
            aborted = Some(format!(
                "no telemetry for {:.0} s; step {} still lacks bodies {:?}",
                stall.as_secs_f64(),
                agg.last_step().map_or(0, |k| k + 1),
                agg.waiting_for()
            ));
        }
        if aborted.is_some() {
            break;
        }
    }
    let run_wall = t_run.elapsed().as_secs_f64();
    let reason = aborted.clone().unwrap_or_default();
    let _ = session
        .put(
            keys.ctl("stop"),
            encode(&run_id, 0, &ToAgent::Stop { reason }),
        )
        .congestion_control(CongestionControl::Block)
        .await;
    // Collect the last reports while the agents wind down.
    let t_reports = Instant::now();
    while aborted.is_none()
        && counters.len() < model.bodies.len()
        && t_reports.elapsed().as_secs() < 2
    {
        if let Ok(Some(Event::Report(key, b))) =
            tokio::time::timeout(Duration::from_millis(50), rx.recv()).await
        {
            match decode::<FromAgent>(&b, &run_id) {
                Ok((_, FromAgent::Done { body, counters: c }))
                    if Keys::last(&key) == body.to_string() =>
                {
                    counters.insert(body, c);
                }
                _ => {}
            }
        }
    }
    recorder.finish()?;
    let summary = agg.summary(t_wall.elapsed().as_secs_f64(), aborted.clone());
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;
    let steps = agg.last_step().map_or(0, |k| k + 1);
    let report = AgentsReport {
        run_id,
        processes: blocks.clone(),
        steps_per_second: steps as f64 / run_wall,
        run_wall_time_s: run_wall,
        ping_round_trips: rtts.len(),
        ping_rtt_median_us: median(&mut rtts),
        ping_rtt_mean_us: (!rtts.is_empty()).then(|| rtts.iter().sum::<f64>() / rtts.len() as f64),
        counters,
        rejected_telemetry: agg.rejected,
        coordinator: dropped,
        insecure: args.insecure,
        lost_bodies: lost.bodies(),
        links_recovered: lost.recovered,
    };
    std::fs::write(
        out.join("agents.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    agents.reap(Duration::from_secs(3));
    drop(session);
    eprintln!(
        "visync spawn: {} steps in {:.3} s ({:.0} steps/s) over {} processes{}; {}",
        steps,
        run_wall,
        report.steps_per_second,
        blocks.len(),
        report.ping_rtt_median_us.map_or(String::new(), |m| format!(
            ", Zenoh round trip median {m:.1} µs"
        )),
        out.join("summary.json").display()
    );
    match aborted {
        Some(reason) => {
            eprintln!("error: run aborted: {reason}");
            Ok(ExitCode::FAILURE)
        }
        None => Ok(ExitCode::SUCCESS),
    }
}

/// Fold one body's telemetry of step k into the summary; record the steps
/// it completes.
fn take_telemetry(
    k: u64,
    t: Telemetry,
    args: &SpawnArgs,
    model: &Model,
    (recorder, feed): (&mut Recorder, &mut TelemetryFeed),
    agg: &mut Aggregator,
) -> anyhow::Result<()> {
    let done = agg.push(k, t);
    let n = done.len();
    for (m, rec) in done.into_iter().enumerate() {
        // Only the last step a push completes can have finished the run.
        let last = m + 1 == n && agg.is_finished();
        let keep = rec.step.is_multiple_of(args.record_every) || rec.step == model.steps || last;
        feed.push(model, rec, last, keep, |s| recorder.record(s))?;
    }
    Ok(())
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}
