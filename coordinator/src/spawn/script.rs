//! The event script of `visync spawn --events`: read, checked against the
//! scenario, split into the protocol's events and the process faults
//! (paired per process in [`super::faults`]).

use crate::faults::FaultEvent;
use anyhow::{bail, Context};
use visync_agents::protocol::{Action as ProtoAction, Event as ProtoEvent};
use visync_core::events::{Action, Event as RunEvent};
use visync_core::Model;

/// An event script: the protocol's events, and the process faults (still
/// to be paired per process) with their position in the script.
pub(super) struct Script {
    pub(super) events: Vec<ProtoEvent>,
    pub(super) faults: Vec<(usize, FaultEvent)>,
}

/// Read and check an event script; the protocol's events, in step order
/// (file order within a step).
pub(super) fn read_events(path: &std::path::Path, model: &Model) -> anyhow::Result<Script> {
    let text = crate::input::read_text(path)?;
    parse_events(&text, &path.display().to_string(), model)
}

/// Parse and check the text of an event script (`file` names it in errors).
pub(super) fn parse_events(text: &str, file: &str, model: &Model) -> anyhow::Result<Script> {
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

/// The event-script reader end to end on a text, for the fuzz tests: parse,
/// check, pair the process faults over the default layout.
#[cfg(test)]
pub(crate) fn fuzz_events(text: &str, file: &str, model: &Model) -> Result<(), String> {
    let script = parse_events(text, file, model).map_err(|e| format!("{e:#}"))?;
    super::faults::pair_faults(
        std::path::Path::new(file),
        model,
        &script,
        &crate::layout::default_blocks(model),
    )
    .map(|_| ())
    .map_err(|e| format!("{e:#}"))
}
