//! The coordinator's side of agent process faults (docs/protocol.md,
//! "Process faults"): a script's faults paired with the processes
//! ([`pair_faults`]), when to kill, freeze, continue or restart an agent
//! process so that it happens at an exact step ([`FaultRunner`]), and
//! carrying the [`Due`] actions out ([`apply_fault`]). The run loop feeds
//! the runner what it receives.
//!
//! A process halts by itself at the start of its fault step k (each body
//! reports `Halted` after publishing its down steps' telemetry). The OS
//! action (SIGKILL / SIGSTOP) waits until every other body that is up at
//! k−1 has completed k−1, so no message of k−1 from the victim is lost
//! with it. The rejoin at k2 (restart / SIGCONT) waits until every body
//! up at k2−1 outside the process has completed k2−1: the others really
//! ran the down steps without it. For a restart the coordinator also waits
//! for the old process's liveliness tokens to vanish (that loss is
//! expected and not a failure).

use super::processes::{agent_command, freeze, Agents};
use super::script::Script;
use super::SpawnArgs;
use crate::faults::{FaultEvent, FaultKind, ProcessFault};
use anyhow::{bail, Context};
use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};
use visync_agents::protocol::{
    encode, Action, CoordinatorToAgent as ToAgent, Event, Keys, PlantState, ResumeFile,
};
use visync_core::ids::IdMap;
use visync_core::Model;

/// Longest wait for a killed process's liveliness tokens to vanish.
const TOKEN_LOSS_WAIT: Duration = Duration::from_secs(5);

/// An OS-level action due now on agent process `process`.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Due {
    /// SIGKILL (a kill to be restarted, or an unannounced crash).
    Kill { process: usize },
    /// SIGSTOP.
    Stop { process: usize },
    /// SIGCONT, then `ctl/resume` of `bodies` at `step`.
    Continue {
        process: usize,
        step: u64,
        bodies: Vec<u32>,
    },
    /// Start the process again with a resume file (its bodies' plant states).
    Restart {
        process: usize,
        step: u64,
        plants: Vec<(u32, PlantState)>,
    },
}

#[derive(Debug, Clone, PartialEq)]
enum State {
    /// Until the process halted and the others completed k−1.
    Waiting,
    /// Killed or frozen at `at`.
    Acted {
        at: Instant,
    },
    Finished,
}

pub(super) struct FaultRunner {
    faults: Vec<(ProcessFault, State)>,
    /// Body ids per process.
    blocks: Vec<Vec<u32>>,
    index_of: IdMap<u32, usize>,
    /// Down intervals per body index (restarts and pauses).
    outages: Vec<Vec<(u64, u64)>>,
    /// Highest telemetry step seen per body index.
    latest: Vec<Option<u64>>,
    /// `Halted` reports: (body id, step) → plant state.
    halted: HashMap<(u32, u64), PlantState>,
    /// Liveliness tokens seen vanishing (body ids), since the last kill.
    lost: HashSet<u32>,
}

impl FaultRunner {
    pub fn new(model: &Model, blocks: &[Vec<u32>], faults: &[ProcessFault]) -> Self {
        let index_of: IdMap<u32, usize> = model
            .bodies
            .iter()
            .enumerate()
            .map(|(n, b)| (b.id, n))
            .collect();
        let mut outages = vec![vec![]; model.bodies.len()];
        for f in faults {
            if let Some(until) = f.until() {
                for id in &blocks[f.process] {
                    outages[index_of[id]].push((f.from, until));
                }
            }
        }
        FaultRunner {
            faults: faults.iter().map(|f| (*f, State::Waiting)).collect(),
            blocks: blocks.to_vec(),
            index_of,
            outages,
            latest: vec![None; model.bodies.len()],
            halted: HashMap::new(),
            lost: HashSet::new(),
        }
    }

    /// The `Down` events every agent gets in `ctl/start` (crashes are not announced).
    pub fn start_events(&self) -> Vec<Event> {
        self.faults
            .iter()
            .filter_map(|(f, _)| {
                f.until().map(|until| Event {
                    step: f.from,
                    action: Action::Down {
                        bodies: self.blocks[f.process].clone(),
                        until,
                    },
                })
            })
            .collect()
    }

    /// The crash step of process `p` (its `--halt-at`), if it has one.
    pub fn crash_step(&self, p: usize) -> Option<u64> {
        self.faults
            .iter()
            .find(|(f, _)| f.process == p && f.kind == FaultKind::Crash)
            .map(|(f, _)| f.from)
    }

    pub fn on_telemetry(&mut self, body: u32, step: u64) {
        if let Some(&i) = self.index_of.get(&body) {
            let l = &mut self.latest[i];
            *l = Some(l.map_or(step, |s| s.max(step)));
        }
    }

    pub fn on_halted(&mut self, body: u32, step: u64, plant: PlantState) {
        self.halted.insert((body, step), plant);
    }

    /// A body's liveliness token vanished: `true` if that is expected (its
    /// process was killed on purpose to be restarted), `false` if it is a failure.
    pub fn on_token_lost(&mut self, body: u32) -> bool {
        let expected = self.faults.iter().any(|(f, s)| {
            matches!(s, State::Acted { .. })
                && matches!(f.kind, FaultKind::Restart { .. })
                && self.blocks[f.process].contains(&body)
        });
        if expected {
            self.lost.insert(body);
        }
        expected
    }

    /// Whether process `p` is down on purpose (killed, not yet restarted):
    /// its exit is no failure.
    pub fn is_killed(&self, p: usize) -> bool {
        self.faults.iter().any(|(f, s)| {
            f.process == p
                && matches!(s, State::Acted { .. })
                && matches!(f.kind, FaultKind::Restart { .. })
        })
    }

    fn is_down(&self, i: usize, s: u64) -> bool {
        self.outages[i].iter().any(|&(f, u)| f <= s && s < u)
    }

    /// Every body outside process `p` that is up at step `s` has completed `s`.
    fn others_completed(&self, p: usize, s: u64) -> bool {
        self.index_of.iter().all(|(id, &i)| {
            self.blocks[p].contains(id) || self.is_down(i, s) || self.latest[i] >= Some(s)
        })
    }

    /// The actions due now (each returned once).
    pub fn poll(&mut self, now: Instant) -> Vec<Due> {
        let mut due = vec![];
        for n in 0..self.faults.len() {
            let (f, state) = self.faults[n].clone();
            let p = f.process;
            let ids = &self.blocks[p];
            match state {
                State::Waiting => {
                    let all_halted = ids
                        .iter()
                        .all(|id| self.halted.contains_key(&(*id, f.from)));
                    // Its own telemetry up to the rejoin (or the crash) has arrived.
                    let own = f.until().unwrap_or(f.from) - 1;
                    let own_in = ids
                        .iter()
                        .all(|id| self.latest[self.index_of[id]] >= Some(own));
                    if all_halted && own_in && self.others_completed(p, f.from - 1) {
                        due.push(match f.kind {
                            FaultKind::Pause { .. } => Due::Stop { process: p },
                            _ => Due::Kill { process: p },
                        });
                        if matches!(f.kind, FaultKind::Restart { .. }) {
                            self.lost.retain(|b| !ids.contains(b));
                        }
                        self.faults[n].1 = match f.kind {
                            FaultKind::Crash => State::Finished,
                            _ => State::Acted { at: now },
                        };
                    }
                }
                State::Acted { at } => {
                    let until = f.until().expect("crashes finish when killed");
                    if !self.others_completed(p, until - 1) {
                        continue;
                    }
                    match f.kind {
                        FaultKind::Pause { .. } => due.push(Due::Continue {
                            process: p,
                            step: until,
                            bodies: ids.clone(),
                        }),
                        _ => {
                            let gone = ids.iter().all(|b| self.lost.contains(b));
                            if !gone && now.duration_since(at) < TOKEN_LOSS_WAIT {
                                continue;
                            }
                            let plants = ids
                                .iter()
                                .filter_map(|id| {
                                    self.halted.get(&(*id, f.from)).map(|s| (*id, s.clone()))
                                })
                                .collect();
                            due.push(Due::Restart {
                                process: p,
                                step: until,
                                plants,
                            });
                        }
                    }
                    self.faults[n].1 = State::Finished;
                }
                State::Finished => {}
            }
        }
        due
    }
}

/// The process faults of the `--events` script at `path` (none without
/// one), paired over the process layout `blocks`.
pub(super) fn script_faults(
    path: Option<&std::path::Path>,
    model: &Model,
    script: &Script,
    blocks: &[Vec<u32>],
) -> anyhow::Result<Vec<ProcessFault>> {
    Ok(match path {
        Some(p) if !script.faults.is_empty() => {
            if blocks.is_empty() {
                bail!(
                    "{}: process faults need the agent processes started by visync spawn (not --processes 0)",
                    p.display()
                );
            }
            pair_faults(p, model, script, blocks)?
        }
        _ => vec![],
    })
}

/// Pair a script's process faults over the process layout (body ids).
pub(super) fn pair_faults(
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

/// What carrying out a process fault needs from the run.
pub(super) struct FaultContext<'a> {
    pub(super) args: &'a SpawnArgs,
    pub(super) bin: Option<PathBuf>,
    pub(super) scenario: &'a std::path::Path,
    pub(super) run_id: &'a str,
    pub(super) connect: &'a str,
    pub(super) out: &'a std::path::Path,
    pub(super) start: &'a ToAgent,
    /// Zenoh configuration of each agent process.
    pub(super) configs: &'a [Option<PathBuf>],
}

/// Carry out one due process fault (docs/protocol.md, "Process faults").
pub(super) async fn apply_fault(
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

#[cfg(test)]
mod tests {
    use super::*;

    fn plant() -> PlantState {
        PlantState {
            pose: [0.0; 12],
            velocity: None,
        }
    }

    #[test]
    fn actions_wait_for_the_halt_the_others_and_the_token_loss() {
        let text = include_str!("../../../models/ch4_pose.toml");
        let model = Model::from_toml(text, "ch4_pose.toml").unwrap();
        let blocks = vec![vec![1], vec![2], vec![3], vec![4], vec![5]];
        let faults = [ProcessFault {
            process: 2,
            from: 10,
            kind: FaultKind::Restart { until: 20 },
        }];
        let mut r = FaultRunner::new(&model, &blocks, &faults);
        assert_eq!(
            r.start_events(),
            vec![Event {
                step: 10,
                action: Action::Down {
                    bodies: vec![3],
                    until: 20
                }
            }]
        );
        let t = Instant::now();
        // Body 3 halted and sent its down telemetry, but body 5 lags at step 8.
        r.on_halted(3, 10, plant());
        for b in [1, 2, 3, 4] {
            r.on_telemetry(b, if b == 3 { 19 } else { 9 });
        }
        r.on_telemetry(5, 8);
        assert!(r.poll(t).is_empty());
        r.on_telemetry(5, 9);
        assert_eq!(r.poll(t), vec![Due::Kill { process: 2 }]);
        assert!(r.is_killed(2));
        assert!(r.on_token_lost(3), "an expected loss");
        assert!(!r.on_token_lost(4), "a real one");
        // The others must complete step 19 before it rejoins at 20.
        assert!(r.poll(t).is_empty());
        for b in [1, 2, 4, 5] {
            r.on_telemetry(b, 19);
        }
        assert_eq!(
            r.poll(t),
            vec![Due::Restart {
                process: 2,
                step: 20,
                plants: vec![(3, plant())]
            }]
        );
        assert!(r.poll(t).is_empty());
        assert!(!r.is_killed(2));
        assert!(!r.on_token_lost(3), "after the restart a loss is a failure");
    }
}
