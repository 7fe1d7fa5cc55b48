//! End-to-end tests of agent process faults (kill / restart / pause /
//! resume at exact steps, docs/protocol.md "Process faults"): real agent
//! processes against their in-process twin, on ch4_pose cut to 1 s.
//! Needs `visync-agent` next to `visync` (`cargo build --release --workspace`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::Duration;

mod common;
mod recording;
use common::{agent_exists, json, root, unmeasured, visync};

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("faults")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Every run here is bounded by three minutes.
fn run_visync(args: &[&str]) -> Output {
    visync(args, Duration::from_secs(180))
}

/// A recorded topic by step (h = 1 ms: the log time in ms).
fn by_step(mcap: &Path, topic: &str) -> BTreeMap<u64, serde_json::Value> {
    recording::topic(mcap, topic)
        .into_iter()
        .map(|(ns, v)| (ns / 1_000_000, v))
        .collect()
}

/// Body `b`'s true position by step (its `world→body<b>` transform).
fn positions(mcap: &Path, b: u32) -> BTreeMap<u64, serde_json::Value> {
    let frame = format!("body{b}");
    by_step(mcap, "/tf")
        .into_iter()
        .map(|(k, v)| {
            let t = v["transforms"]
                .as_array()
                .unwrap()
                .iter()
                .find(|t| t["child_frame_id"] == frame.as_str())
                .unwrap()
                .clone();
            (k, t["translation"].clone())
        })
        .collect()
}

const FAULT_CAMPAIGN: &str = r#"
set = { duration = 1.0 }
record_every_step = true

[[expect]]
kind = "aborted"
value = false

# Body 3 (3 sees 2; 5 sees 3) killed at step 300, restarted at 500.
[[cases]]
name = "kill_agents"
backend = "agents"
[[cases.events]]
kind = "kill_agent"
step = 300
body = 3
[[cases.events]]
kind = "restart_agent"
step = 500
body = 3

[[cases]]
name = "kill_inproc"
[[cases.events]]
kind = "kill_agent"
step = 300
body = 3
[[cases.events]]
kind = "restart_agent"
step = 500
body = 3

# Body 2 (2 sees 1; 3 and 4 see 2) paused over the same steps, in the
# process {1, 2}: the leader is paused with it.
[[cases]]
name = "pause_agents"
backend = "agents"
processes = [[1, 2], [3], [4, 5]]
[[cases.events]]
kind = "pause_agent"
step = 300
body = 2
[[cases.events]]
kind = "resume_agent"
step = 500
body = 2

[[cases]]
name = "pause_inproc"
processes = [[1, 2], [3], [4, 5]]
[[cases.events]]
kind = "pause_agent"
step = 300
body = 2
[[cases.events]]
kind = "resume_agent"
step = 500
body = 2

[[cases]]
name = "plain"

[[compare]]
left = "kill_agents"
op = "=="
right = "kill_inproc"
metric = "final_state_sha256"

[[compare]]
left = "pause_agents"
op = "=="
right = "pause_inproc"
metric = "final_state_sha256"
"#;

#[test]
fn faulted_agents_end_in_the_state_of_their_inproc_twin_and_the_down_interval_is_exact() {
    agent_exists();
    let d = dir("twins");
    let f = d.join("c.toml");
    let scen = root().join("models/ch4_pose.toml");
    std::fs::write(
        &f,
        format!("name = \"twins\"\nscenario = {scen:?}\n{FAULT_CAMPAIGN}"),
    )
    .unwrap();
    let out = d.join("out");
    let o = run_visync(&[
        "campaign",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--jobs",
        "1",
    ]);
    assert!(
        o.status.success(),
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let s = |case: &str| json(&out.join(case).join("summary.json"));
    let (kill_a, kill_i) = (s("kill_agents"), s("kill_inproc"));
    let (pause_a, pause_i, plain) = (s("pause_agents"), s("pause_inproc"), s("plain"));
    // (a), (b): the same fault script ends in the same state on both fronts,
    // and the faults had an effect.
    assert_eq!(kill_a["final_state_sha256"], kill_i["final_state_sha256"]);
    assert_eq!(pause_a["final_state_sha256"], pause_i["final_state_sha256"]);
    assert_ne!(pause_a["final_state_sha256"], plain["final_state_sha256"]);
    assert_ne!(kill_a["final_state_sha256"], plain["final_state_sha256"]);
    assert_ne!(kill_a["final_state_sha256"], pause_a["final_state_sha256"]);
    assert_eq!(kill_a["front"], "agents");
    // The metrics cover every step, as in-process.
    assert_eq!(kill_a["l2_error_norm"], kill_i["l2_error_norm"]);
    assert_eq!(pause_a["l2_error_norm"], pause_i["l2_error_norm"]);
    assert_eq!(kill_a["steps"], 1000);
    // (d) Edges 2→1, 3→2, 4→2, 5→3: unmeasured for exactly the 200 down steps.
    assert_eq!(unmeasured(&plain), [0, 0, 0, 0]);
    assert_eq!(unmeasured(&kill_a), [0, 200, 0, 200]);
    assert_eq!(unmeasured(&kill_i), [0, 200, 0, 200]);
    // Bodies 1 and 2 down: 2→1 is unmeasured, and so are 3→2 and 4→2.
    assert_eq!(unmeasured(&pause_a), [200, 200, 200, 0]);
    // The recording says the same step by step: body 3's edge (3→2) and
    // body 5's edge (5→3, which looks at 3) unmeasured over the down steps
    // 300..500 only (a message at t_{k+1} carries the signals of step k),
    // body 3 motionless (kinematic) there.
    let mcap = out.join("kill_agents").join("run.mcap");
    let e3 = by_step(&mcap, "/edges/3_2");
    let e5 = by_step(&mcap, "/edges/5_3");
    assert_eq!(e3.len(), 1001);
    let blind = |t: &BTreeMap<u64, serde_json::Value>| -> Vec<u64> {
        t.iter()
            .filter(|(_, v)| v["measured"] == false)
            .map(|(k, _)| *k)
            .collect()
    };
    let down: Vec<u64> = (301..=500).collect();
    assert_eq!(blind(&e3), down);
    assert_eq!(blind(&e5), down);
    let p3 = positions(&mcap, 3);
    for k in 300..500 {
        assert_eq!(p3[&k], p3[&300], "step {k}");
    }
    assert_ne!(p3[&500], p3[&501], "moving again");
    // The restarted process was started with its plant state.
    assert!(out.join("kill_agents").join("resume-p2-500.bin").is_file());
}

#[test]
fn a_kill_without_restart_is_a_crash_that_aborts_the_run_naming_the_body() {
    agent_exists();
    let d = dir("crash");
    let text = std::fs::read_to_string(root().join("models/ch4_pose.toml")).unwrap();
    let scen = d.join("short.toml");
    std::fs::write(&scen, text.replace("duration = 5.0", "duration = 1.0")).unwrap();
    let ev = d.join("events.json");
    std::fs::write(
        &ev,
        r#"[{"step": 300, "action": {"kill_agent": {"body": 3}}}]"#,
    )
    .unwrap();
    let out = d.join("out");
    let o = run_visync(&[
        "spawn",
        scen.to_str().unwrap(),
        "--events",
        ev.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("body 3"), "{err}");
    let s = json(&out.join("summary.json"));
    let reason = s["aborted"].as_str().expect("aborted");
    assert!(reason.contains("body 3"), "{reason}");
    // Killed at the start of step 300: step 299 is the last complete one.
    assert_eq!(s["steps"], 299);
    // Readable to its summary section, every message decodes, not empty;
    // the last recorded state is that of step 299.
    let n: usize = recording::topics(&out.join("run.mcap")).values().sum();
    assert!(n > 0, "readable, not empty");
    assert!(positions(&out.join("run.mcap"), 3).keys().max() == Some(&299));
}

#[test]
fn malformed_fault_scripts_are_rejected_naming_file_field_and_value() {
    let d = dir("bad");
    let f = d.join("c.toml");
    let scen = root().join("models/ch4_pose.toml");
    let ev = |kind: &str, step: u64, body: u32| {
        format!("[[cases.events]]\nkind = \"{kind}\"\nstep = {step}\nbody = {body}\n")
    };
    for (backend, events, want) in [
        (
            "\"agents\"",
            ev("pause_agent", 10, 2),
            "cases[0].events[0].kind = pause_agent: pause_agent without a later resume_agent",
        ),
        (
            "\"agents\"",
            ev("restart_agent", 10, 2),
            "cases[0].events[0].kind = restart_agent: restart_agent without an earlier kill_agent",
        ),
        (
            "\"inproc\"",
            ev("resume_agent", 10, 2),
            "cases[0].events[0].kind = resume_agent: resume_agent without an earlier pause_agent",
        ),
        (
            // Bodies 1 and 2 share a process: a pause of 2 while 1's is killed.
            "\"agents\"\nprocesses = [[1, 2], [3, 4, 5]]",
            ev("kill_agent", 10, 1) + &ev("pause_agent", 20, 2) + &ev("restart_agent", 30, 1),
            "cases[0].events[1].kind = pause_agent: the process of bodies 1, 2 is already down",
        ),
        (
            "\"agents\"",
            ev("kill_agent", 10, 3) + &ev("restart_agent", 10, 3),
            "cases[0].events[1].kind = restart_agent: step 10: must be after the kill_agent",
        ),
        (
            "\"agents\"",
            ev("kill_agent", 10, 3) + &ev("resume_agent", 20, 3),
            "cases[0].events[1].kind = resume_agent",
        ),
        (
            "\"agents\"",
            ev("kill_agent", 0, 3) + &ev("restart_agent", 20, 3),
            "cases[0].events[0].kind = kill_agent: a process fault needs step ≥ 1",
        ),
        (
            "\"inproc\"",
            ev("kill_agent", 10, 3),
            "cases[0].events[0].kind = kill_agent: a kill_agent without a later restart_agent is an unannounced crash",
        ),
        (
            "\"agents\"",
            ev("kill_agent", 10, 6),
            "cases[0].events[0].body = 6: unknown body id",
        ),
    ] {
        std::fs::write(
            &f,
            format!(
                "name = \"bad\"\nscenario = {scen:?}\nset = {{ duration = 0.1 }}\n[[cases]]\nname = \"x\"\nbackend = {backend}\n{events}"
            ),
        )
        .unwrap();
        let o = run_visync(&["campaign", f.to_str().unwrap(), "--list"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{events}");
        assert!(err.contains(f.to_str().unwrap()), "{err}");
        assert!(err.contains(want), "{events}: {err}");
    }
    // The same rules on `visync spawn --events`, before any process starts.
    let text = std::fs::read_to_string(&scen).unwrap();
    let short = d.join("short.toml");
    std::fs::write(&short, text.replace("duration = 5.0", "duration = 0.1")).unwrap();
    let script = d.join("events.json");
    for (events, want) in [
        (
            r#"[{"step": 10, "action": {"pause_agent": {"body": 2}}}]"#,
            "event 0: pause_agent.body = 2: pause_agent without a later resume_agent",
        ),
        (
            r#"[{"step": 10, "action": {"kill_agent": {"body": 1}}},
                {"step": 20, "action": {"kill_agent": {"body": 2}}},
                {"step": 30, "action": {"restart_agent": {"body": 1}}}]"#,
            "event 1: kill_agent.body = 2: the process of bodies 1, 2 is already down since its kill_agent at step 10",
        ),
        (
            r#"[{"step": 10, "action": {"restart_agent": {"body": 9}}}]"#,
            "event 0: restart_agent.body = 9: the scenario has no such body",
        ),
    ] {
        std::fs::write(&script, events).unwrap();
        let o = run_visync(&[
            "spawn",
            short.to_str().unwrap(),
            "--events",
            script.to_str().unwrap(),
            "--partition",
            "1,2;3;4,5",
            "--out",
            d.join("out").to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{events}");
        assert!(err.contains(script.to_str().unwrap()), "{err}");
        assert!(err.contains(want), "{events}: {err}");
    }
}
