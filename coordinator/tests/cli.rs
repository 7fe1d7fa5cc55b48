//! `visync run` / `visync schema` end to end: the summary contract, the
//! recording, error paths.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
mod recording;
use common::{json, tmp};

fn visync() -> Command {
    Command::new(env!("CARGO_BIN_EXE_visync"))
}

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

fn summary(dir: &Path) -> serde_json::Value {
    json(&dir.join("summary.json"))
}

/// Topics and message counts of an MCAP file (fails if it is not readable
/// to the end, not finished, or a message does not decode as its schema).
fn mcap_topics(path: &Path) -> std::collections::BTreeMap<String, usize> {
    recording::topics(path)
}

#[test]
fn run_writes_the_summary_contract_recording_and_figures() {
    let out = tmp("run");
    let o = visync()
        .args([
            "run",
            models().join("ch4_pose.toml").to_str().unwrap(),
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("final_state_sha256"),
        "summary table printed: {stdout}"
    );
    let s = summary(&out);
    for key in [
        "scenario",
        "law",
        "steps",
        "h",
        "duration_s",
        "edges",
        "l2_error_norm",
        "final_error_norm",
        "bodies",
        "final_state_sha256",
        "idealised",
        "diverged",
        "wall_time_s",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}");
    }
    assert_eq!(s["scenario"], "ch4_pose");
    // The thesis scenario says what no real sensor does, also in the table.
    assert_eq!(
        s["idealised"],
        serde_json::json!(["unbounded_mirror", "observer_start_truth"])
    );
    assert!(stdout.contains("idealised: unbounded_mirror, observer_start_truth"));
    assert_eq!(s["law"], "pose");
    assert_eq!(s["steps"], 5000);
    assert_eq!(s["diverged"], false);
    assert_eq!(s["edges"].as_array().unwrap().len(), 4);
    let e0 = &s["edges"][0];
    assert_eq!(
        (e0["observer"].as_u64(), e0["target"].as_u64()),
        (Some(2), Some(1))
    );
    assert!(e0["final_position_error_m"].as_f64().unwrap() < 1e-6);
    assert_eq!(s["bodies"].as_array().unwrap().len(), 5);
    assert_eq!(s["bodies"][0]["position"].as_array().unwrap().len(), 3);
    assert_eq!(s["final_state_sha256"].as_str().unwrap().len(), 64);
    let topics = mcap_topics(&out.join("run.mcap"));
    for t in [
        "/tf",
        "/scene",
        "/metrics",
        "/edges/2_1",
        "/edges/3_2",
        "/edges/4_2",
        "/edges/5_3",
        "/visibility",
        "/camera/2_1",
        "/camera/2_1/image",
    ] {
        assert!(
            topics.get(t).copied().unwrap_or(0) > 0,
            "{t} missing in {topics:?}"
        );
    }
    for f in [
        "trajectories.png",
        "rotation_error.png",
        "position_error.png",
        "x_norm.png",
    ] {
        let bytes = std::fs::read(out.join(f)).unwrap();
        assert_eq!(&bytes[1..4], b"PNG", "{f}");
    }
}

#[test]
fn attitude_summaries_have_null_position_errors() {
    let out = tmp("att");
    let o = visync()
        .args([
            "run",
            models().join("ch3_experiment.toml").to_str().unwrap(),
            "--no-plots",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success());
    let s = summary(&out);
    assert_eq!(s["law"], "attitude");
    assert!(s["edges"][0]["final_position_error_m"].is_null());
    assert!(s["edges"][0]["position_settle_s"].is_null());
}

#[test]
fn two_runs_share_the_fingerprint() {
    let (a, b) = (tmp("det-a"), tmp("det-b"));
    for d in [&a, &b] {
        let o = visync()
            .args([
                "run",
                models().join("ch3_attitude_gain_a.toml").to_str().unwrap(),
                "--no-plots",
                "--out",
            ])
            .arg(d)
            .output()
            .unwrap();
        assert!(o.status.success());
    }
    assert_eq!(
        summary(&a)["final_state_sha256"],
        summary(&b)["final_state_sha256"]
    );
}

#[test]
fn a_bad_scenario_names_file_field_and_value() {
    let dir = tmp("bad");
    let text = std::fs::read_to_string(models().join("ch4_pose.toml"))
        .unwrap()
        .replace("k_c = 36.0", "k_c = -2.5");
    let path = dir.join("broken.toml");
    std::fs::write(&path, text).unwrap();
    let o = visync()
        .args(["run", path.to_str().unwrap(), "--out"])
        .arg(dir.join("o"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("broken.toml") && err.contains("bodies[2].gains.k_c") && err.contains("-2.5"),
        "{err}"
    );
    let o = visync()
        .args(["run", "/nonexistent/x.toml"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/x.toml"));
}

/// `--live` on a port another server holds: a clear error naming the
/// flags and the value, not a panic, and no run.
#[test]
fn live_on_a_taken_port_names_host_and_port() {
    let dir = tmp("live-taken");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port().to_string();
    let o = visync()
        .args(["run", models().join("ch4_pose.toml").to_str().unwrap()])
        .args(["--no-plots", "--live", "--live-port", &port, "--out"])
        .arg(dir.join("o"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--live-host 127.0.0.1") && err.contains(&format!("--live-port {port}")),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(!dir.join("o/summary.json").exists());
}

#[test]
fn a_diverging_run_fails_but_closes_its_recording() {
    let dir = tmp("div");
    let text = std::fs::read_to_string(models().join("ch4_pose.toml")).unwrap()
        + "\n[metrics]\ndivergence_bound = 12.0\n";
    let path = dir.join("div.toml");
    std::fs::write(&path, text).unwrap();
    let out = dir.join("o");
    let o = visync()
        .args(["run", path.to_str().unwrap(), "--no-plots", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("divergence bound"));
    let s = summary(&out);
    assert_eq!(s["diverged"], true);
    assert!(s["divergence"]
        .as_str()
        .unwrap()
        .contains("diverged at step"));
    assert!(mcap_topics(&out.join("run.mcap"))["/tf"] >= 1);
}

#[test]
fn schema_is_a_json_schema_of_the_format() {
    let o = visync().arg("schema").output().unwrap();
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["title"], "ScenarioFile");
    let props = v["properties"].as_object().unwrap();
    for k in [
        "name",
        "duration",
        "h",
        "law",
        "bodies",
        "edges",
        "leader",
        "simulation",
        "noise",
    ] {
        assert!(props.contains_key(k), "schema lacks {k}");
    }
    assert_eq!(
        v["additionalProperties"], false,
        "unknown keys are rejected"
    );
}

/// `visync gains --json` brackets: κ_lower ≤ κ ≤ κ_thesis where defined,
/// names why the thesis' form fails, and refuses a loop it cannot certify.
#[test]
fn gains_reports_the_bracket_and_refuses_a_target_velocity() {
    let json = |name: &str| -> serde_json::Value {
        let o = visync()
            .args(["gains", "--json"])
            .arg(models().join(name))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let a = json("ch3_attitude_gain_a.toml");
    let (lower, k, kt) = (
        a["kappa_lower"].as_f64().unwrap(),
        a["kappa"].as_f64().unwrap(),
        a["kappa_thesis"].as_f64().unwrap(),
    );
    assert!(lower <= k && k <= kt && kt <= 2.00, "{lower} {k} {kt}");
    let b = json("ch4_experiment_gain_b.toml");
    assert!(b["kappa_thesis"].is_null());
    let bodies: Vec<u64> = b["kappa_thesis_violations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["body"].as_u64().unwrap())
        .collect();
    assert!(bodies.contains(&3), "{bodies:?}");
    assert!(b["kappa_lower"].as_f64().unwrap() <= b["kappa"].as_f64().unwrap());
    let o = visync()
        .arg("gains")
        .arg(models().join("ch4_pose.toml"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("ch4_pose.toml") && err.contains("law.v_d = [0.707"),
        "{err}"
    );
}

#[test]
fn bench_refuses_a_tree_beyond_the_scenario_limit() {
    // Before, the generator's `expect` panicked after the last valid row.
    let o = visync()
        .args(["bench", "--max-bodies", "100001", "--seconds", "0.01"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("--max-bodies 100001: at most 100000") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn bench_refuses_a_measuring_time_that_is_not_a_positive_hour_or_less() {
    for bad in ["0", "-1", "NaN", "inf", "3601"] {
        let o = visync()
            .args(["bench", "--max-bodies", "100", &format!("--seconds={bad}")])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "--seconds {bad} ran");
        assert!(
            err.contains("--seconds") && err.contains("at most 3600"),
            "{bad}: {err}"
        );
    }
}

#[test]
fn bench_reports_every_tree_on_one_and_two_threads_with_the_machines_ceiling() {
    // One window of 2 steps per case: what callgrind runs (`--steps`).
    let o = visync()
        .args([
            "bench",
            "--steps",
            "2",
            "--max-bodies",
            "1000",
            "--threads",
            "2",
        ])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for n in ["100", "1000"] {
        let row = out
            .lines()
            .find(|l| {
                l.trim_start().starts_with(&format!("{n} bodies:")) && l.contains("ms per step,")
            })
            .unwrap_or_else(|| panic!("no scaling row of {n} bodies:\n{out}"));
        // The speedup and the ceiling: positive and finite.
        for (before, after) in [("(", "× speedup)"), ("one a thread: ", "× one alone")] {
            let v: f64 = row
                .split(after)
                .next()
                .and_then(|s| s.rsplit(before).next())
                .and_then(|s| s.parse().ok())
                .unwrap_or_else(|| panic!("no `{before}…{after}` in {row}"));
            assert!(v.is_finite() && v > 0.0, "{row}");
        }
        assert!(
            row.contains(&format!(
                "2 trees of {} bodies",
                n.parse::<usize>().unwrap() / 2
            )),
            "{row}"
        );
        // The same ratios in the turns of each placement: `--steps` runs
        // one turn, so at most one of each case, none where the readings
        // around it disagreed.
        let (_, tally) = row
            .split_once("; by the core-to-core reading around each turn: ")
            .unwrap_or_else(|| panic!("no tally by placement in {row}"));
        let parts: Vec<&str> = tally.split("; ").collect();
        assert!(
            parts.len() == 2
                && parts[0].starts_with("near: the split")
                && parts[1].starts_with("distant: the split"),
            "{tally}"
        );
        let counted: Vec<u32> = tally
            .split(" turn")
            .filter_map(|s| s.rsplit(" in ").next()?.parse().ok())
            .collect();
        let none = tally.matches(" in no turn").count();
        assert_eq!(counted.len() + none, 4, "{tally}");
        assert!(counted.iter().all(|&t| t == 1), "{tally}");
        assert!(counted.len() <= 2, "one turn, one placement: {tally}");
    }
    // No row of a renumbered tree: the simulator numbers every network
    // depth-first itself (design.md §5.1, "Numbering and the split").
    assert!(!out.contains("numbered depth-first"), "{out}");
    // Where the host ran the two threads: two readings and their placement
    // (this machine has two CPUs or more: CI's has two).
    let trip = out
        .lines()
        .find(|l| l.contains("core-to-core round trip of two threads:"))
        .unwrap_or_else(|| panic!("no round trip line:\n{out}"));
    let readings = trip.split('(').next().unwrap_or_default();
    let ns: Vec<f64> = readings
        .split(" ns ")
        .filter_map(|s| s.rsplit(' ').next()?.parse().ok())
        .collect();
    assert!(
        ns.len() == 2 && ns.iter().all(|&v| v.is_finite() && v > 1.0),
        "{trip}"
    );
    assert!(
        ["(near:", "(distant:", "(moved:"]
            .iter()
            .any(|p| trip.contains(p)),
        "{trip}"
    );
}

#[test]
fn bench_rounds_end_with_each_figures_median_and_range() {
    let o = visync()
        .args(["bench", "--steps", "1", "--max-bodies", "1000"])
        .args(["--threads", "2", "--rounds", "3"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for i in 1..=3 {
        assert_eq!(
            out.matches(&format!("  round {i} of 3:")).count(),
            1,
            "{out}"
        );
    }
    let (_, summary) = out
        .split_once("over 3 rounds, each figure's median [least – most]:")
        .unwrap_or_else(|| panic!("no summary:\n{out}"));
    let figures: Vec<&str> = summary.lines().filter(|l| !l.trim().is_empty()).collect();
    // Both edge-steps; each tree's speedup and ceiling, the 10³ tree
    // against the 10² one (its own base: no figure).
    assert_eq!(figures.len(), 7, "{summary}");
    for (line, name) in figures.iter().zip([
        "pinhole edge-step (ns)",
        "panoramic edge-step (ns)",
        "100 bodies, 2 threads (speedup)",
        "100 bodies, 2 trees at once (ceiling)",
        "1000 bodies, per edge-step (× the 10² tree)",
        "1000 bodies, 2 threads (speedup)",
        "1000 bodies, 2 trees at once (ceiling)",
    ]) {
        let rest = line
            .trim()
            .strip_prefix(&format!("{name}: "))
            .unwrap_or_else(|| panic!("not {name}: {line}"));
        let v: Vec<f64> = rest
            .split(['[', ']', '–', ' ', '('])
            .filter_map(|s| s.parse().ok())
            .collect();
        // median, least, most, rounds.
        assert_eq!(v.len(), 4, "{line}");
        assert!(v[1] <= v[0] && v[0] <= v[2] && v[1] > 0.0, "{line}");
        assert_eq!(v[3], 3.0, "{line}");
    }
    // The pinhole edge-step of each round's first line: the summary's
    // median (the middle of three) and range are theirs.
    let mut each: Vec<u64> = out
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pinhole")?.split(" ns per").next())
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    each.sort_unstable();
    assert_eq!(each.len(), 3, "{out}");
    let want = format!(
        "pinhole edge-step (ns): {} [{} – {}] (3 rounds)",
        each[1], each[0], each[2]
    );
    assert_eq!(figures[0].trim(), want, "{out}");
    // The summary does not replace a round's lines.
    let rows = out.matches("1000 bodies:").count();
    assert_eq!(
        rows,
        3 * 2,
        "a scaling row and a small-tree row a round:\n{out}"
    );
}

#[test]
fn bench_refuses_no_rounds_and_too_many() {
    for bad in ["0", "1001"] {
        let o = visync()
            .args(["bench", "--steps", "1", "--max-bodies", "100"])
            .args(["--rounds", bad])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "--rounds {bad} ran");
        assert!(
            err.contains(&format!("--rounds {bad}: at least 1 and at most 1000")),
            "{bad}: {err}"
        );
    }
}

#[test]
fn bench_peers_that_do_not_start_name_the_interpreter_and_fail() {
    let o = visync()
        .args([
            "bench",
            "--steps",
            "1",
            "--max-bodies",
            "100",
            "--threads",
            "1",
        ])
        .args(["--peers", "--python", "/bin/false"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("the peers did not run: /bin/false")
            && err.contains("stopped (exit status: 1)")
            && !err.contains("panicked"),
        "{err}"
    );
}
