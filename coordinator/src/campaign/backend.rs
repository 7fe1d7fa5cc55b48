//! Backends a case runs on. Every backend runs the same model with the same
//! events at the same steps and writes `summary.json` + `run.mcap` into the
//! case's directory; the campaign only reads the summary.

use super::events::{Action, Event};
use super::plan::Case;
use super::spec::BackendName;
use crate::run::{self, RunOptions};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use visync_core::Summary;

pub trait Backend: Sync {
    /// Run `case` into `out`; `stop` asks for an early end (Ctrl-C).
    fn run(&self, case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary>;
}

/// The backend of a name, or why this build has none.
pub fn backend(name: BackendName) -> Result<&'static dyn Backend, String> {
    match name {
        BackendName::Inproc => Ok(&Inproc),
        BackendName::Agents => Err(
            "backend `agents` is not available in this build (the distributed agents \
             front end, `visync spawn`, is not wired into campaigns yet)"
                .into(),
        ),
        BackendName::Fmu => Err(
            "backend `fmu` is not available in this build (the FMU front end is not \
             wired into campaigns yet)"
                .into(),
        ),
    }
}

/// The in-process simulator (`visync run`): events act in `before_step`.
pub struct Inproc;

impl Backend for Inproc {
    fn run(&self, case: &Case, out: &Path, stop: &AtomicBool) -> anyhow::Result<Summary> {
        let opts = RunOptions {
            progress: false,
            plots: case.figures,
            samples: case.samples,
        };
        let mut next = 0;
        let events: &[Event] = &case.events;
        run::simulate(case.model.clone(), out, &opts, stop, &mut |sim| {
            let k = sim.step_index();
            while next < events.len() && events[next].step <= k {
                match &events[next].action {
                    Action::LeaderVelocity(v) => sim.set_leader_velocity(*v),
                    Action::EdgeDropped { edge, dropped } => sim.set_edge_dropped(*edge, *dropped),
                    Action::PixelStd(s) => sim.set_pixel_std(*s),
                    Action::Agent { .. } => {
                        anyhow::bail!("agent process events need the `agents` backend")
                    }
                }
                next += 1;
            }
            Ok(())
        })
    }
}
