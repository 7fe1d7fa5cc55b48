//! An agent process: hosts one or more bodies, each an async task with its
//! own Zenoh session, or all of them one task on one shared session with
//! `--shared-session` (see [`crate::group`]).

use crate::group::{run_group, GroupSpec};
use crate::net;
use crate::protocol::{decode, encode, AgentToCoordinator, CoordinatorToAgent, Keys, Resumed};
use anyhow::Context;
use sha2::{Digest, Sha256};
use std::path::PathBuf;
use std::time::Duration;
use tokio::sync::watch;
use visync_core::Model;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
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

/// SHA-256 of the scenario text: the coordinator's `start` carries it so
/// an agent started by hand with another file refuses to run.
pub fn scenario_sha256(text: &str) -> String {
    visync_core::summary::hex(&Sha256::digest(text.as_bytes()))
}

pub async fn run(opts: AgentOptions) -> anyhow::Result<()> {
    // The same checks as `visync run` (regular file, size cap, UTF-8).
    let text = visync_files::read_text(&opts.scenario)?;
    let model = Model::from_toml(&text, &opts.scenario.display().to_string())?;
    let sha = scenario_sha256(&text);
    let indices: Vec<usize> = match &opts.bodies {
        None => (0..model.bodies.len()).collect(),
        Some(ids) => ids
            .iter()
            .map(|id| {
                model.body_index(*id).ok_or_else(|| {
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
    // It can come back: a client whose router link broke loses every token
    // and sees them again once reconnected.
    tokio::spawn(async move {
        while let Ok(s) = coord.recv_async().await {
            let _ = gone_tx.send(s.kind() == SampleKind::Delete);
        }
    });
    spawn_pong(&process_session, &keys, opts.process).await?;

    // One group per body with its own session, or one group of all hosted
    // bodies on the process session (`--shared-session`).
    let groups: Vec<Vec<usize>> = if opts.shared_session {
        vec![indices]
    } else {
        indices.into_iter().map(|i| vec![i]).collect()
    };
    let mut tasks = vec![];
    for members in groups {
        let session = if opts.shared_session {
            process_session.clone()
        } else {
            net::open(config()?).await?
        };
        let (keys, model, sha, gone) = (keys.clone(), model.clone(), sha.clone(), gone_rx.clone());
        let (timeout, process) = (opts.timeout, opts.process);
        let (halt_at, resumed) = (opts.halt_at, resumed.clone());
        tasks.push(tokio::spawn(async move {
            let spec = GroupSpec {
                session: &session,
                keys: &keys,
                model: &model,
                members: &members,
                sha: &sha,
                timeout,
                process,
                halt_at,
                resumed: resumed.as_ref(),
            };
            let r = run_group(spec, gone).await;
            let ids: Vec<String> = members
                .iter()
                .map(|&i| model.bodies[i].id.to_string())
                .collect();
            if let Err(e) = &r {
                // Tell the coordinator before going away.
                let body = model.bodies[members[0]].id;
                let msg = AgentToCoordinator::Failed {
                    body,
                    reason: format!("{e:#}"),
                };
                let _ = session
                    .put(
                        keys.ctl(&format!("report/{body}")),
                        encode(&keys.run, 0, &msg),
                    )
                    .congestion_control(CongestionControl::Block)
                    .await;
            }
            r.with_context(|| match ids.len() {
                1 => format!("body {}", ids[0]),
                _ => format!("bodies {}", ids.join(", ")),
            })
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
            if let Ok((_, CoordinatorToAgent::Ping { seq })) =
                decode::<CoordinatorToAgent>(&s.payload().to_bytes(), &run)
            {
                let _ = publ
                    .put(encode(&run, 0, &AgentToCoordinator::Pong { seq }))
                    .await;
            }
        }
    });
    Ok(())
}
