//! `visync bench --peers`: the Python peers (benches/peers/edge_step.py,
//! numba and batched numpy) against visync's pinhole edge-step on the same
//! 101-body tree, all in turns ([`TURNS`]): a slice of visync, a slice of
//! each peer, again and again, so that each ratio is of the same moments
//! of the machine. The peer script serves the slices (`--serve`): its
//! peers are compiled once and their state carries on from slice to slice,
//! one long run each, like visync's.

use anyhow::Context as _;
use std::io::{BufRead as _, BufReader, Write as _};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use visync_core::Simulation;

/// Bodies of the peers' tree (seed 7, pinhole: the peers' generator is
/// visync_core::tree::random_tree's).
pub const BODIES: usize = 101;

/// Turns of a run: each of the three gets `seconds / TURNS` a turn.
const TURNS: u32 = 8;

/// The peers, in the order they are reported.
const PEERS: [&str; 2] = ["numba", "numpy"];

/// One peer measured: ns per edge-step of it, and of visync in the same
/// turns.
pub struct Measured {
    pub peer: &'static str,
    pub peer_ns: f64,
    pub visync_ns: f64,
}

/// The peer script, started with `--serve`.
struct Server {
    child: Child,
    stdin: Option<ChildStdin>,
    stdout: BufReader<ChildStdout>,
    what: String,
}

impl Server {
    fn start(python: &std::path::Path, script: &std::path::Path) -> anyhow::Result<Server> {
        let what = format!("{} {}", python.display(), script.display());
        let mut child = Command::new(python)
            .arg(script)
            .args(["--bodies", &BODIES.to_string(), "--serve"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {}", python.display()))?;
        let stdin = child.stdin.take();
        let stdout = BufReader::new(child.stdout.take().context("no stdout")?);
        let mut s = Server {
            child,
            stdin,
            stdout,
            what,
        };
        let ready = s.answer()?;
        anyhow::ensure!(
            ready["ready"] == true,
            "{}: its first line is not `ready`: {ready}",
            s.what
        );
        Ok(s)
    }

    /// The next JSON line; the script's error output if it has stopped.
    fn answer(&mut self) -> anyhow::Result<serde_json::Value> {
        let mut line = String::new();
        let n = self.stdout.read_line(&mut line)?;
        if n == 0 {
            drop(self.stdin.take());
            let mut err = String::new();
            if let Some(mut e) = self.child.stderr.take() {
                let _ = std::io::Read::read_to_string(&mut e, &mut err);
            }
            let status = self.child.wait()?;
            anyhow::bail!("{} stopped ({status}): {}", self.what, err.trim());
        }
        serde_json::from_str(&line)
            .with_context(|| format!("{}: not a JSON line: {}", self.what, line.trim()))
    }

    /// A slice of `peer` for `seconds`: (ns, steps) it took.
    fn slice(&mut self, peer: &str, seconds: f64) -> anyhow::Result<(f64, u64)> {
        let stdin = self.stdin.as_mut().context("stdin closed")?;
        writeln!(stdin, "{peer} {seconds}")?;
        stdin.flush()?;
        let v = self.answer()?;
        let field = |k: &str| {
            v[k].as_f64()
                .with_context(|| format!("{}: no `{k}` in {v}", self.what))
        };
        Ok((field("seconds")? * 1e9, field("steps")? as u64))
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        drop(self.stdin.take()); // the script ends at the end of its input
        let _ = self.child.wait();
    }
}

/// Run the peers and visync's edge-step (`sim`: the peers' tree at its
/// start) in turns, both on the CPU the calling thread is on
/// ([`super::one_core`]: the ratio of one core's speed, not two); with
/// `fixed`, one turn of `fixed` steps of visync and the peers' shortest
/// slices. Also returns where the turns ran, for the report.
pub fn run(
    python: &std::path::Path,
    script: &std::path::Path,
    mut sim: Simulation,
    seconds: f64,
    fixed: Option<u64>,
) -> anyhow::Result<(Vec<Measured>, String)> {
    // Before the server starts: it inherits the one CPU.
    let core = super::one_core::OneCore::pin();
    let mut server = Server::start(python, script)?;
    let edges = (sim.model().edges.len()).max(1) as f64;
    let (turns, slice) = match fixed {
        Some(_) => (1, 0.0),
        None => (TURNS, seconds / TURNS as f64),
    };
    let mut peers = [(0.0, 0u64); PEERS.len()];
    let mut ours = (0.0, 0u64);
    for _ in 0..turns {
        // visync's run goes on from where its last slice stopped.
        let (ns, steps) = super::timed_steps(&mut sim, slice, fixed);
        ours = (ours.0 + ns as f64, ours.1 + steps);
        for (acc, peer) in peers.iter_mut().zip(PEERS) {
            let (ns, steps) = server.slice(peer, slice)?;
            *acc = (acc.0 + ns, acc.1 + steps);
        }
    }
    let per_edge = |(ns, steps): (f64, u64)| ns / steps.max(1) as f64 / edges;
    let measured = PEERS
        .into_iter()
        .zip(peers)
        .map(|(peer, t)| Measured {
            peer,
            peer_ns: per_edge(t),
            visync_ns: per_edge(ours),
        })
        .collect();
    Ok((measured, core.describe()))
}
