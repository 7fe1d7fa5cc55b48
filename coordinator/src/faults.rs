//! Agent process faults (`kill_agent`, `restart_agent`, `pause_agent`,
//! `resume_agent`) paired into one fault per process and checked: the
//! rules `visync spawn --events` and `visync campaign` share
//! (docs/protocol.md, "Process faults").
//!
//! A fault names a body and acts on the process hosting it (all its
//! bodies). `kill` at k then `restart` at k2 > k: down over k..k2, cold
//! restart. `pause` at k then `resume` at k2 > k: down over k..k2, warm.
//! `kill` with no later `restart`: an unannounced crash (the run aborts).

pub use visync_core::events::FaultOp;

/// One fault event: `op` at `step` on the process hosting body `body` (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FaultEvent {
    pub step: u64,
    pub body: usize,
    pub op: FaultOp,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// Killed at `from`, started again (cold) for step `until`.
    Restart { until: u64 },
    /// Frozen at `from`, continued (warm) at step `until`.
    Pause { until: u64 },
    /// Killed at `from`, nobody told: the run aborts as for a lost agent.
    Crash,
}

/// The faults of one process (index into the process layout).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcessFault {
    pub process: usize,
    pub from: u64,
    pub kind: FaultKind,
}

impl ProcessFault {
    /// The rejoin step of a down interval (`None` for a crash).
    pub fn until(&self) -> Option<u64> {
        match self.kind {
            FaultKind::Restart { until } | FaultKind::Pause { until } => Some(until),
            FaultKind::Crash => None,
        }
    }
}

/// A malformed fault script: the offending event (index into the input) and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FaultError {
    pub event: usize,
    pub reason: String,
}

/// Pair the fault events (in script order) per process of `layout` (body
/// indices per process). Errors: a fault at step 0, a restart without a
/// kill, a resume without a pause, a pause without a resume, a kill/pause
/// while the process is already down (or at the step it rejoins), a rejoin
/// not after its start.
pub fn pair(events: &[FaultEvent], layout: &[Vec<usize>]) -> Result<Vec<ProcessFault>, FaultError> {
    let mut order: Vec<usize> = (0..events.len()).collect();
    order.sort_by_key(|&n| events[n].step); // stable: script order within a step
                                            // Per process: the open fault (its event index), the step the last one ended.
    let mut open: Vec<Option<usize>> = vec![None; layout.len()];
    let mut ended: Vec<Option<u64>> = vec![None; layout.len()];
    let mut out = vec![];
    let err = |event: usize, reason: String| FaultError { event, reason };
    for n in order {
        let ev = events[n];
        let Some(p) = layout.iter().position(|g| g.contains(&ev.body)) else {
            return Err(err(n, format!("body {} is in no process", ev.body + 1)));
        };
        let bodies = || {
            let ids: Vec<String> = layout[p].iter().map(|b| (b + 1).to_string()).collect();
            format!("the process of bodies {}", ids.join(", "))
        };
        match (ev.op, open[p]) {
            (FaultOp::Kill | FaultOp::Pause, Some(o)) => {
                let prev = events[o];
                return Err(err(
                    n,
                    format!(
                        "{} is already down since its {} at step {} (overlapping faults)",
                        bodies(),
                        prev.op.name(),
                        prev.step
                    ),
                ));
            }
            (FaultOp::Kill | FaultOp::Pause, None) => {
                if ev.step == 0 {
                    return Err(err(
                        n,
                        "a process fault needs step ≥ 1 (every process is up at step 0)".into(),
                    ));
                }
                if let Some(e) = ended[p].filter(|&e| ev.step <= e) {
                    return Err(err(
                        n,
                        format!(
                            "{} rejoins at step {e}: a new fault must start after it",
                            bodies()
                        ),
                    ));
                }
                open[p] = Some(n);
            }
            (FaultOp::Restart | FaultOp::Resume, None) => {
                let need = if ev.op == FaultOp::Restart {
                    FaultOp::Kill
                } else {
                    FaultOp::Pause
                };
                return Err(err(
                    n,
                    format!(
                        "{} without an earlier {} of {}",
                        ev.op.name(),
                        need.name(),
                        bodies()
                    ),
                ));
            }
            (FaultOp::Restart | FaultOp::Resume, Some(o)) => {
                let start = events[o];
                let pairs = matches!(
                    (start.op, ev.op),
                    (FaultOp::Kill, FaultOp::Restart) | (FaultOp::Pause, FaultOp::Resume)
                );
                if !pairs {
                    return Err(err(
                        n,
                        format!(
                            "{} after the {} at step {} of {}: a kill ends with restart_agent, a pause with resume_agent",
                            ev.op.name(),
                            start.op.name(),
                            start.step,
                            bodies()
                        ),
                    ));
                }
                if ev.step <= start.step {
                    return Err(err(
                        n,
                        format!(
                            "step {}: must be after the {} (step {})",
                            ev.step,
                            start.op.name(),
                            start.step
                        ),
                    ));
                }
                let until = ev.step;
                out.push(ProcessFault {
                    process: p,
                    from: start.step,
                    kind: if ev.op == FaultOp::Restart {
                        FaultKind::Restart { until }
                    } else {
                        FaultKind::Pause { until }
                    },
                });
                open[p] = None;
                ended[p] = Some(until);
            }
        }
    }
    for (p, o) in open.iter().enumerate() {
        let Some(o) = *o else { continue };
        match events[o].op {
            FaultOp::Kill => out.push(ProcessFault {
                process: p,
                from: events[o].step,
                kind: FaultKind::Crash,
            }),
            _ => {
                return Err(err(
                    o,
                    "pause_agent without a later resume_agent: a paused process must be resumed"
                        .into(),
                ))
            }
        }
    }
    out.sort_by_key(|f| (f.from, f.process));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(step: u64, body: usize, op: FaultOp) -> FaultEvent {
        FaultEvent { step, body, op }
    }

    #[test]
    fn faults_pair_per_process_and_malformed_scripts_name_the_event() {
        use FaultOp::*;
        let layout = vec![vec![0, 1], vec![2], vec![3, 4]];
        let ok = pair(
            &[
                ev(20, 2, Restart),
                ev(10, 2, Kill),
                ev(5, 1, Pause),
                ev(8, 0, Resume),
                ev(30, 4, Kill),
            ],
            &layout,
        )
        .unwrap();
        assert_eq!(
            ok,
            vec![
                ProcessFault {
                    process: 0,
                    from: 5,
                    kind: FaultKind::Pause { until: 8 }
                },
                ProcessFault {
                    process: 1,
                    from: 10,
                    kind: FaultKind::Restart { until: 20 }
                },
                ProcessFault {
                    process: 2,
                    from: 30,
                    kind: FaultKind::Crash
                },
            ]
        );
        for (script, event, want) in [
            (vec![ev(5, 0, Pause)], 0, "without a later resume_agent"),
            (
                vec![ev(5, 0, Restart)],
                0,
                "restart_agent without an earlier kill_agent",
            ),
            (
                vec![ev(5, 0, Resume)],
                0,
                "resume_agent without an earlier pause_agent",
            ),
            (
                vec![ev(5, 0, Kill), ev(7, 1, Pause), ev(9, 0, Restart)],
                1,
                "already down since its kill_agent at step 5",
            ),
            (
                vec![ev(5, 0, Kill), ev(5, 0, Restart)],
                1,
                "must be after the kill_agent",
            ),
            (
                vec![ev(5, 0, Kill), ev(9, 0, Resume)],
                1,
                "a kill ends with restart_agent",
            ),
            (vec![ev(0, 0, Kill), ev(9, 0, Restart)], 0, "step ≥ 1"),
            (
                vec![ev(5, 3, Pause), ev(9, 4, Resume), ev(9, 3, Kill)],
                2,
                "rejoins at step 9",
            ),
        ] {
            let e = pair(&script, &layout).unwrap_err();
            assert_eq!(e.event, event, "{script:?}: {}", e.reason);
            assert!(e.reason.contains(want), "{script:?}: {}", e.reason);
        }
    }
}
