//! The coordinator's Zenoh side of `visync spawn`: the session (secure or
//! `--insecure`), the subscriptions that feed every sample into one event
//! channel for the run loop, the wait for the bodies to join, and the
//! `--ping` baseline.

use super::processes::Agents;
use super::SpawnArgs;
use crate::secure;
use anyhow::bail;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use visync_agents::net;
use visync_agents::protocol::{
    decode, encode, AgentToCoordinator as FromAgent, CoordinatorToAgent as ToAgent, Keys,
};
use visync_core::Model;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// What reaches the run loop, one kind per subscription.
pub(super) enum Event {
    Alive(String, bool),
    /// Samples: key, payload.
    Telemetry(String, Vec<u8>),
    TelemetryBatch(String, Vec<u8>),
    Report(String, Vec<u8>),
    /// `ctl/done/<p>`: bodies of process p that finished.
    Done(String, Vec<u8>),
    Pong(Vec<u8>),
}

/// The open session and what keeps its subscriptions alive.
pub(super) struct Net {
    pub(super) session: zenoh::Session,
    pub(super) rx: mpsc::UnboundedReceiver<Event>,
    /// The endpoint agents connect to (the router's, if there is one).
    pub(super) connect: String,
    /// One certificate (and Zenoh configuration) per agent process of
    /// this layout.
    pub(super) principals: Vec<Vec<u32>>,
    /// Zenoh configuration of each agent process.
    pub(super) agent_configs: Vec<Option<PathBuf>>,
    /// Set by Ctrl-C (the process's one handler, [`crate::cancel`]).
    pub(super) interrupted: Arc<AtomicBool>,
    _alive_sub: zenoh::pubsub::Subscriber<()>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    _token: zenoh::liveliness::LivelinessToken,
}

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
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

/// One exact key per agent process of the layout, or the wildcard `all`
/// when agents are started by hand (no layout: any process index).
fn per_process(blocks: &[Vec<u32>], key: impl Fn(u32) -> String, all: String) -> Vec<String> {
    match blocks.len() {
        0 => vec![all],
        n => (0..n as u32).map(key).collect(),
    }
}

/// Open the coordinator's session for the run of `model` over the process
/// layout `blocks` (credentials under `out` unless `--credentials`),
/// subscribe to everything the run loop takes, and declare the
/// coordinator's liveliness token.
pub(super) async fn open(
    args: &SpawnArgs,
    model: &Model,
    keys: &Keys,
    blocks: &[Vec<u32>],
    out: &Path,
) -> anyhow::Result<Net> {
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
    let principals = crate::layout::principals(model, blocks);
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
            model,
            keys,
            &principals,
            topology,
            args.monitor_config.as_deref(),
        )?
    };
    let session = net::open(config).await?;

    let (tx, rx) = mpsc::unbounded_channel::<Event>();
    let alive_sub = {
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
    let batch_keys = match args.shared_session {
        false => vec![],
        true => per_process(
            blocks,
            |p| keys.telemetry_batch(p),
            keys.telemetry_batch_all(),
        ),
    };
    for k in batch_keys {
        subs.push(forward(&session, k, &tx, Event::TelemetryBatch).await?);
    }
    subs.push(forward(&session, keys.ctl("report/*"), &tx, Event::Report).await?);
    for k in per_process(blocks, |p| keys.done(p), keys.done_all()) {
        subs.push(forward(&session, k, &tx, Event::Done).await?);
    }
    subs.push(forward(&session, keys.ctl("pong/0"), &tx, |_, b| Event::Pong(b)).await?);
    let token = session
        .liveliness()
        .declare_token(keys.alive("coordinator"))
        .await
        .map_err(zerr)?;
    Ok(Net {
        session,
        rx,
        connect,
        principals,
        agent_configs,
        interrupted: crate::cancel::on_ctrl_c(),
        _alive_sub: alive_sub,
        _subs: subs,
        _token: token,
    })
}

impl Net {
    /// Wait for every body's liveliness token.
    pub(super) async fn wait_for_bodies(
        &mut self,
        model: &Model,
        agents: &mut Agents,
        timeout: f64,
    ) -> anyhow::Result<()> {
        let all: HashSet<String> = model.bodies.iter().map(|b| b.id.to_string()).collect();
        let mut alive: HashSet<String> = HashSet::new();
        let join_deadline = Instant::now() + Duration::from_secs_f64(timeout.max(30.0));
        while !all.is_subset(&alive) {
            if let Some((ids, st)) = agents.exited() {
                bail!("the agent process of bodies {ids:?} exited before the start ({st})");
            }
            if Instant::now() > join_deadline {
                let mut missing: Vec<&String> = all.difference(&alive).collect();
                missing.sort();
                bail!(
                    "bodies {missing:?} did not join within {:.0} s",
                    timeout.max(30.0)
                );
            }
            match tokio::time::timeout(Duration::from_millis(100), self.rx.recv()).await {
                Ok(Some(Event::Alive(who, true))) => {
                    alive.insert(who);
                }
                Ok(Some(Event::Alive(who, false))) => {
                    alive.remove(&who);
                }
                _ => {}
            }
            if self.interrupted.load(Ordering::Relaxed) {
                bail!("interrupted");
            }
        }
        Ok(())
    }

    /// Baseline: `count` raw Zenoh round trips with agent process 0, in µs.
    pub(super) async fn ping(
        &mut self,
        count: u32,
        keys: &Keys,
        run_id: &str,
    ) -> anyhow::Result<Vec<f64>> {
        let mut rtts = vec![];
        if count > 0 {
            let ping_key = keys.ctl("ping/0");
            let publ = self
                .session
                .declare_publisher(ping_key)
                .congestion_control(CongestionControl::Block)
                .express(true)
                .await
                .map_err(zerr)?;
            // Wait until agent 0's ping subscriber is known.
            let t = Instant::now();
            while !publ.matching_status().await.map_err(zerr)?.matching()
                && t.elapsed().as_secs() < 5
            {
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            for seq in 0..count as u64 {
                let t0 = Instant::now();
                publ.put(encode(run_id, 0, &ToAgent::Ping { seq }))
                    .await
                    .map_err(zerr)?;
                loop {
                    match tokio::time::timeout(Duration::from_secs(2), self.rx.recv()).await {
                        Ok(Some(Event::Pong(b))) => {
                            if let Ok((_, FromAgent::Pong { seq: s })) =
                                decode::<FromAgent>(&b, run_id)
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
        Ok(rtts)
    }
}
