//! `visync spawn`: run a scenario as distributed agents. Starts the agent
//! processes (bodies spread over them), waits for every body's liveliness
//! token, starts the run, records the telemetry to `run.mcap`, writes the
//! same `summary.json` as `visync run`, stops and reaps every agent.
//!
//! One job per module: [`script`] reads the event script, [`processes`]
//! starts, freezes and kills the agent processes, [`faults`] pairs the
//! process faults and carries them out at their exact steps, [`session`] is
//! the coordinator's Zenoh side (subscriptions, join, ping), [`run_loop`]
//! the run: a state struct with one handler per kind of event. The process
//! layout is [`crate::layout`], shared with `visync acl` and the campaign.

mod faults;
mod losses;
mod processes;
mod run_loop;
mod script;
mod session;

#[cfg(test)]
pub(crate) use script::fuzz_events;

use crate::layout::layout;
use crate::record::{Recorder, TelemetryFeed};
use anyhow::{bail, Context};
use faults::{FaultContext, FaultRunner};
use run_loop::RunLoop;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};
use visync_agents::agent::scenario_sha256;
use visync_agents::protocol::{encode, CoordinatorToAgent as ToAgent, Counters, Keys};
use visync_core::aggregate::Aggregator;
use zenoh::qos::CongestionControl;

#[derive(clap::Args, Debug, Clone)]
pub struct SpawnArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Agent processes to start, bodies spread over them in blocks of
    /// whole subtrees of the visibility graph, so few edges cross (default:
    /// one per body, at most 16). 0 = start none and wait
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

/// A run id names Zenoh keys and files: letters, digits, `-` and `_`.
pub(crate) fn check_run_id(id: &str) -> anyhow::Result<()> {
    if id.is_empty()
        || !id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        bail!("--run-id = {id}: use letters, digits, '-' and '_' only");
    }
    Ok(())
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

/// `--run-id`, checked, or a fresh one.
fn run_id(args: &SpawnArgs) -> anyhow::Result<String> {
    Ok(match &args.run_id {
        Some(r) => {
            check_run_id(r)?;
            r.clone()
        }
        None => format!(
            "r{:x}{:x}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.subsec_nanos())
                .unwrap_or(0)
        ),
    })
}

async fn coordinate(args: SpawnArgs) -> anyhow::Result<ExitCode> {
    let t_wall = Instant::now();
    let (model, text) = crate::run::load_model_text(&args.scenario)?;
    let sha = scenario_sha256(&text);
    let script = match &args.events {
        Some(p) => script::read_events(p, &model)?,
        None => script::Script {
            events: vec![],
            faults: vec![],
        },
    };
    let blocks = layout(&model, args.processes, args.partition.as_deref())?;
    let faults = faults::script_faults(args.events.as_deref(), &model, &script, &blocks)?;
    let runner = FaultRunner::new(&model, &blocks, &faults);
    let mut events = script.events;
    events.extend(runner.start_events());
    events.sort_by_key(|e| e.step);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(&model.name));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let run_id = run_id(&args)?;
    let keys = Keys::new(&run_id);
    let mut net = session::open(&args, &model, &keys, &blocks, &out).await?;

    let scenario_abs = std::fs::canonicalize(&args.scenario)?;
    let (mut agents, bin_path) = processes::start(
        &args,
        &scenario_abs,
        &blocks,
        &net.principals,
        |p| runner.crash_step(p),
        &run_id,
        &net.connect,
        &net.agent_configs,
    )?;
    net.wait_for_bodies(&model, &mut agents, args.timeout)
        .await?;
    let rtts = net.ping(args.ping, &keys, &run_id).await?;

    let recorder = Recorder::create(&out.join("run.mcap"), &model, &args.live.options())?;
    let start = ToAgent::Start {
        scenario_sha256: sha,
        realtime: args.realtime,
        events,
    };
    net.session
        .put(keys.ctl("start"), encode(&run_id, 0, &start))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut run = RunLoop {
        args: &args,
        model: &model,
        run_id: &run_id,
        keys: &keys,
        session: &net.session,
        blocks: &blocks,
        agents: &mut agents,
        fault_cx: FaultContext {
            args: &args,
            bin: bin_path,
            scenario: &scenario_abs,
            run_id: &run_id,
            connect: &net.connect,
            out: &out,
            start: &start,
            configs: &net.agent_configs,
        },
        runner,
        recorder,
        feed: TelemetryFeed::default(),
        agg: Aggregator::new(model.clone(), "agents"),
        counters: BTreeMap::new(),
        dropped: Counters::default(),
        last_telemetry: Instant::now(),
        last_ask: Instant::now(),
        resent_from: None,
        stall: Duration::from_secs_f64(args.timeout + 5.0),
        aborted: None,
        lost: Default::default(),
        router_gone: None,
        last_child_check: Instant::now(),
        interrupted: net.interrupted.clone(),
    };
    let t_run = Instant::now();
    run.run(&mut net.rx).await?;
    let run_wall = t_run.elapsed().as_secs_f64();
    let outcome = run
        .finish(
            &mut net.rx,
            &out,
            || t_wall.elapsed().as_secs_f64(),
            run_wall,
            rtts,
        )
        .await?;
    agents.reap(Duration::from_secs(3));
    drop(net);
    eprintln!(
        "visync spawn: {} steps in {:.3} s ({:.0} steps/s) over {} processes{}; {}",
        outcome.steps,
        run_wall,
        outcome.steps_per_second,
        blocks.len(),
        outcome
            .ping_rtt_median_us
            .map_or(String::new(), |m| format!(
                ", Zenoh round trip median {m:.1} µs"
            )),
        out.join("summary.json").display()
    );
    match outcome.aborted {
        Some(reason) => {
            eprintln!("error: run aborted: {reason}");
            Ok(ExitCode::FAILURE)
        }
        None => Ok(ExitCode::SUCCESS),
    }
}
