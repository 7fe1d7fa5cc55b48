//! The agent processes of a run: where the `visync-agent` executable is,
//! the command line of each process, starting, freezing and killing them.

use super::SpawnArgs;
use anyhow::{bail, Context};
use std::collections::HashSet;
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// The agent processes; killed and reaped on drop, whatever happened.
pub(super) struct Agents {
    pub(super) procs: Vec<(Vec<u32>, Child)>,
    /// Processes killed on purpose and not restarted yet (process faults).
    pub(super) killed: HashSet<usize>,
}

impl Agents {
    /// First process that exited (not on purpose), with its bodies and status.
    pub(super) fn exited(&mut self) -> Option<(Vec<u32>, std::process::ExitStatus)> {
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
    pub(super) fn reap(&mut self, grace: Duration) {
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

pub(super) fn agent_binary(args: &SpawnArgs) -> anyhow::Result<PathBuf> {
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

/// The command line of the agent process `p` hosting `ids`; `config` is
/// its Zenoh configuration (a secure run's per-process one).
#[allow(clippy::too_many_arguments)]
pub(super) fn agent_command(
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
pub(super) fn freeze(child: &Child, frozen: bool) -> anyhow::Result<()> {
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
pub(super) fn freeze(_child: &Child, _frozen: bool) -> anyhow::Result<()> {
    bail!("pausing an agent process needs a Unix system")
}

/// Start one agent process per block (`crash_step(p)`: process p's
/// `--halt-at`), or, with no blocks (`--processes 0`), print the command
/// line of each agent of `principals` for the user to start by hand.
/// Returns the processes and the executable they run.
#[allow(clippy::too_many_arguments)]
pub(super) fn start(
    args: &SpawnArgs,
    scenario: &std::path::Path,
    blocks: &[Vec<u32>],
    principals: &[Vec<u32>],
    crash_step: impl Fn(usize) -> Option<u64>,
    run_id: &str,
    connect: &str,
    agent_configs: &[Option<PathBuf>],
) -> anyhow::Result<(Agents, Option<PathBuf>)> {
    let mut agents = Agents {
        procs: vec![],
        killed: HashSet::new(),
    };
    let mut bin_path = None;
    if !blocks.is_empty() {
        let bin = agent_binary(args)?;
        bin_path = Some(bin.clone());
        for (p, ids) in blocks.iter().enumerate() {
            let halt = crash_step(p);
            let mut cmd = agent_command(
                args,
                &bin,
                scenario,
                ids,
                run_id,
                connect,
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
    Ok((agents, bin_path))
}
