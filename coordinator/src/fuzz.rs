//! Fuzzing the campaign reader and the `--events` fault-script reader
//! (unit tests: both readers are private to the binary). The properties:
//! nothing panics or hangs; a refused file gets a short message naming
//! it; an accepted campaign's first case runs its first steps.

#[path = "../../tests/fuzz_harness.rs"]
mod harness;

use crate::campaign::plan;
use crate::campaign::spec;
use harness::Check;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use visync_core::{Model, Simulation};

const CAMPAIGNS: &[&[u8]] = &[
    include_bytes!("../../models/campaigns/thesis.toml"),
    include_bytes!("../../models/campaigns/literal_vs_feedforward.toml"),
    include_bytes!("../../models/campaigns/robustness.toml"),
    include_bytes!("../../models/campaigns/faults.toml"),
];

fn campaigns_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/campaigns")
}

fn message_ok(msg: &str) -> Result<(), String> {
    if !msg.starts_with("fuzz.toml: ") {
        return Err(format!("the message does not name the file: {msg}"));
    }
    if msg.len() > 2000 {
        return Err(format!("a {}-byte message: {}", msg.len(), &msg[..200]));
    }
    Ok(())
}

static PLANNED: AtomicUsize = AtomicUsize::new(0);

fn check_campaign(bytes: &[u8]) -> Result<(), String> {
    let text = match visync_core::scenario::decode_utf8(bytes, "fuzz.toml") {
        Ok(t) => t,
        Err(e) => return message_ok(&e.to_string()),
    };
    let spec = match spec::parse(text, "fuzz.toml") {
        Ok(s) => s,
        Err(e) => return message_ok(&e.to_string()),
    };
    let plan = match plan::plan(&spec, "fuzz.toml", &campaigns_dir()) {
        Ok(p) => p,
        Err(e) => return message_ok(&e.to_string()),
    };
    PLANNED.fetch_add(1, Ordering::Relaxed);
    // Case names are directories: unique and confined.
    let mut dirs = std::collections::BTreeSet::new();
    for c in &plan.cases {
        if !dirs.insert(c.dir.clone()) {
            return Err(format!("two cases write into {}", c.dir.display()));
        }
        if c.dir
            .components()
            .any(|p| !matches!(p, std::path::Component::Normal(_)))
        {
            return Err(format!(
                "case directory {} leaves the output",
                c.dir.display()
            ));
        }
    }
    let mut m = plan.cases[0].model.clone();
    m.steps = m.steps.min(3);
    if let Ok(mut sim) = Simulation::new(m) {
        let _ = sim.run();
    }
    Ok(())
}

/// The model the event scripts are read against (ch4_pose: 5 bodies, 4 edges).
fn ch4() -> &'static Model {
    static M: OnceLock<Model> = OnceLock::new();
    M.get_or_init(|| {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/ch4_pose.toml");
        Model::from_toml(&std::fs::read_to_string(p).unwrap(), "ch4_pose.toml").unwrap()
    })
}

const SCRIPTS: &[&[u8]] = &[
    br#"[{"step": 1000, "action": {"kill_agent": {"body": 3}}},
       {"step": 1200, "action": {"restart_agent": {"body": 3}}}]"#,
    br#"[{"step": 0, "action": {"leader_velocity": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]}},
       {"step": 4, "action": {"edge_dropped": {"edge": 2, "dropped": true}}},
       {"step": 4, "action": {"leader_velocity": null}},
       {"step": 7, "action": {"pixel_std": 0.5}},
       {"step": 9, "action": {"pause_agent": {"body": 2}}},
       {"step": 12, "action": {"resume_agent": {"body": 2}}}]"#,
];

fn check_script(bytes: &[u8]) -> Result<(), String> {
    let Ok(text) = std::str::from_utf8(bytes) else {
        return Ok(());
    };
    match crate::spawn::fuzz_events(text, "fuzz.json", ch4()) {
        Ok(()) => Ok(()),
        Err(msg) if !msg.starts_with("fuzz.json") => Err(format!("unnamed file: {msg}")),
        Err(msg) if msg.len() > 2000 => Err(format!("a {}-byte message", msg.len())),
        Err(_) => Ok(()),
    }
}

#[test]
fn fuzz_campaign_files() {
    let check: Check = Arc::new(check_campaign);
    let cases = harness::fuzz("campaign", 300, harness::mutated(CAMPAIGNS, 3), check);
    let planned = PLANNED.load(Ordering::Relaxed);
    assert!(
        planned * 20 >= cases,
        "only {planned} of {cases} campaigns were planned"
    );
}

#[test]
fn fuzz_event_scripts() {
    harness::fuzz(
        "events",
        3000,
        harness::mutated(SCRIPTS, 3),
        Arc::new(check_script),
    );
}

#[test]
fn replay_the_campaign_and_event_corpora() {
    harness::replay("campaign", Arc::new(check_campaign));
    harness::replay("events", Arc::new(check_script));
}
