//! Backends a case runs on. Every backend runs the same model with the same
//! events at the same steps and writes `summary.json` + `run.mcap` into the
//! case's directory; the campaign only reads the summary.

use super::events::{Action, Event};
use super::plan::Case;
use super::spec::BackendName;
use crate::run::{self, RunOptions};
use anyhow::{bail, Context};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use visync_core::Summary;

pub trait Backend: Sync {
    /// Run `case` into `out`; `stop` asks for an early end (Ctrl-C).
    fn run(&self, case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary>;
}

/// The backend of a name, or why this build has none.
pub fn backend(name: BackendName) -> Result<&'static dyn Backend, String> {
    match name {
        BackendName::Inproc => Ok(&Inproc),
        BackendName::Agents => Ok(&Agents),
        #[cfg(unix)]
        BackendName::Fmu => Ok(&Fmu),
        #[cfg(not(unix))]
        BackendName::Fmu => Err("backend `fmu` needs a Unix build (dlopen of the FMU)".into()),
        #[cfg(unix)]
        BackendName::Ssp => Ok(&Ssp),
        #[cfg(not(unix))]
        BackendName::Ssp => Err("backend `ssp` needs a Unix build (dlopen of the FMUs)".into()),
    }
}

/// The case's network FMU, imported through the FMI 2.0 C ABI
/// (`fmu_master`): events are FMU inputs set before the step they name.
#[cfg(unix)]
pub struct Fmu;

#[cfg(unix)]
impl Backend for Fmu {
    fn run(&self, case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary> {
        super::fmu_master::run(case, out, stop)
    }
}

/// The case's SSP of body FMUs under a Jacobi master (`ssp_master`):
/// drop_edge/restore_edge events are the body FMUs' `target[j].dropped`.
#[cfg(unix)]
pub struct Ssp;

#[cfg(unix)]
impl Backend for Ssp {
    fn run(&self, case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary> {
        super::ssp_master::run(case, out, stop)
    }
}

/// The in-process simulator (`visync run`): events act in `before_step`;
/// a process fault takes every body of its process (the case's layout)
/// down or up with `Simulation::set_body_down`, the twin of the agents'.
pub struct Inproc;

impl Backend for Inproc {
    fn run(&self, case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary> {
        let opts = RunOptions {
            progress: false,
            plots: case.figures,
            samples: case.samples,
            // Campaign cases run side by side: one thread each.
            threads: Some(1),
            record: crate::record::RecordOptions::default(),
        };
        let mut next = 0;
        let events: &[Event] = &case.events;
        run::simulate(case.model.clone(), out, &opts, stop, &mut |sim| {
            let k = sim.step_index();
            while next < events.len() && events[next].step <= k {
                let action = &events[next].action;
                match action.fault() {
                    // A process fault takes every body of its process (the case's layout).
                    Some((id, op)) => {
                        let i = case.model.body_index(id);
                        let group = case
                            .layout
                            .iter()
                            .find(|g| i.is_some_and(|i| g.contains(&i)));
                        for &b in group.into_iter().flatten() {
                            sim.apply(&op.on(case.model.bodies[b].id));
                        }
                    }
                    None => sim.apply(action),
                }
                next += 1;
            }
            Ok(())
        })
    }
}

/// The distributed front end: `visync spawn` as a child process, on the
/// case's scenario (overrides applied, written to `scenario.toml`), its
/// partition and its events (`events.json`, delivered in `ctl/start` and
/// applied by each agent before the step they name, as `Inproc` does).
pub struct Agents;

impl Backend for Agents {
    fn run(&self, case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary> {
        // Rejected when the campaign is planned (`events::resolve`).
        if let Some(e) = case
            .events
            .iter()
            .find(|e| matches!(e.action, Action::EstimateError { .. }))
        {
            bail!("{} events need the `inproc` backend", e.action.name());
        }
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let scenario = out.join("scenario.toml");
        std::fs::write(&scenario, &case.scenario_toml)
            .with_context(|| format!("cannot write {}", scenario.display()))?;
        let events = out.join("events.json");
        std::fs::write(&events, serde_json::to_string_pretty(&case.events)?)
            .with_context(|| format!("cannot write {}", events.display()))?;
        let summary_path = out.join("summary.json");
        let _ = std::fs::remove_file(&summary_path);
        let log = out.join("spawn.log");
        let log_file = std::fs::File::create(&log)
            .with_context(|| format!("cannot create {}", log.display()))?;
        let me = std::env::current_exe().context("cannot locate the visync executable")?;
        let stride = run::sample_stride(case.model.steps, case.samples);
        let mut cmd = Command::new(&me);
        cmd.arg("spawn")
            .arg(&scenario)
            .arg("--out")
            .arg(out)
            .arg("--events")
            .arg(&events)
            .arg("--record-every")
            .arg(stride.to_string());
        if let Some(p) = &case.processes {
            cmd.arg("--partition").arg(partition_arg(case, p));
        }
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(log_file.try_clone()?)
            .stderr(log_file)
            .spawn()
            .with_context(|| format!("cannot start {} spawn", me.display()))?;
        let status = loop {
            if let Some(st) = child.try_wait()? {
                break st;
            }
            if stop.load(Ordering::Relaxed) {
                // SIGINT first: `visync spawn` then stops and reaps its agents.
                interrupt(&child);
                let t = Instant::now();
                while t.elapsed() < Duration::from_secs(5) {
                    if child.try_wait()?.is_some() {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                let _ = child.kill();
                let _ = child.wait();
                bail!("interrupted");
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        let summary: Option<Summary> = std::fs::read(&summary_path)
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        match summary {
            // An aborted run has a summary (with `aborted`): the expectations judge it.
            Some(s) if status.success() || s.aborted.is_some() => Ok(s),
            _ => bail!(
                "visync spawn failed ({status}): {}",
                tail(&std::fs::read_to_string(&log).unwrap_or_default())
            ),
        }
    }
}

/// `--partition` text: body ids, groups separated by `;`.
fn partition_arg(case: &Case, groups: &[Vec<usize>]) -> String {
    groups
        .iter()
        .map(|g| {
            g.iter()
                .map(|&b| case.model.bodies[b].id.to_string())
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect::<Vec<_>>()
        .join(";")
}

#[cfg(unix)]
fn interrupt(child: &std::process::Child) {
    if let Ok(pid) = libc::pid_t::try_from(child.id()) {
        // SAFETY: kill(2) on our own child's pid; no memory is touched.
        unsafe {
            libc::kill(pid, libc::SIGINT);
        }
    }
}

#[cfg(not(unix))]
fn interrupt(_child: &std::process::Child) {}

/// The last lines of a log, for an error message.
fn tail(log: &str) -> String {
    let lines: Vec<&str> = log.lines().filter(|l| !l.trim().is_empty()).collect();
    let from = lines.len().saturating_sub(5);
    let t = lines[from..].join(" | ");
    if t.is_empty() {
        "no output".into()
    } else {
        t
    }
}
