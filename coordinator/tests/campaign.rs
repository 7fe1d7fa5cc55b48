//! End-to-end tests of `visync campaign`, driving the binary on small
//! campaign files (ch4_pose cut to 0.1 s: 100 steps).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod recording;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_visync")
}

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

/// A fresh directory for one test.
fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("campaign")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Write `body` after a header naming the base scenario; returns the file.
fn campaign(d: &Path, scenario: &str, body: &str) -> PathBuf {
    let f = d.join("c.toml");
    let scen = models().join(scenario);
    std::fs::write(
        &f,
        format!(
            "name = \"t\"\nscenario = {:?}\n{body}",
            scen.display().to_string()
        ),
    )
    .unwrap();
    f
}

fn run(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(bin())
        .arg("campaign")
        .args(args)
        .output()
        .unwrap()
}

fn run_campaign(f: &Path, out: &Path) -> Output {
    run(&[f.as_os_str(), "--out".as_ref(), out.as_os_str()])
}

#[test]
fn a_failing_expectation_exits_non_zero_and_junit_names_it() {
    let d = dir("failing");
    let f = campaign(
        &d,
        "ch4_pose.toml",
        r#"
set = { duration = 0.1 }
[[cases]]
name = "holds"
[[cases.expect]]
kind = "no_divergence"
[[cases]]
name = "too_strict"
[[cases.expect]]
kind = "no_divergence"
[[cases.expect]]
kind = "final_position_error"
edge = [3, 2]
max = 1e-9
"#,
    );
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(!o.status.success(), "{o:?}");
    let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
    assert!(
        junit.contains(r#"tests="2" failures="1" errors="0""#),
        "{junit}"
    );
    // The passing case has no failure element; the failing one names the
    // expectation, the expected and the actual value.
    let (holds, strict) = junit.split_once(r#"name="too_strict""#).unwrap();
    assert!(!holds.contains("<failure"), "{junit}");
    let failure = strict.split("</failure>").next().unwrap();
    assert!(
        failure.contains("final_position_error (edge 3→2)"),
        "{failure}"
    );
    assert!(failure.contains("expected ≤ 1.0000e-9 m"), "{failure}");
    assert!(failure.contains("actual "), "{failure}");
    assert!(failure.contains("cases[1].expect[1]"), "{failure}");
    for case in ["holds", "too_strict"] {
        assert!(out.join(case).join("summary.json").is_file());
        assert!(out.join(case).join("run.mcap").is_file());
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("1 of 2 cases pass"), "{report}");

    // The same campaign without the strict expectation passes.
    let text = std::fs::read_to_string(&f).unwrap();
    let relaxed = text.replace("max = 1e-9", "max = 100.0");
    std::fs::write(&f, relaxed).unwrap();
    let o = run_campaign(&f, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
}

/// `l2_gain` without `kappa` takes the κ `visync gains` certifies for the
/// case's scenario, and judges the measured ratio against it.
#[test]
fn l2_gain_without_kappa_uses_the_certified_kappa_of_visync_gains() {
    let d = dir("kappa");
    let gains = Command::new(bin())
        .arg("gains")
        .arg(models().join(ATT))
        .arg("--json")
        .output()
        .unwrap();
    assert!(gains.status.success());
    let g: serde_json::Value = serde_json::from_slice(&gains.stdout).unwrap();
    let kappa = g["kappa"].as_f64().unwrap();
    let f = campaign(
        &d,
        ATT,
        "[[cases]]\nname = \"certified\"\n[[cases.expect]]\nkind = \"l2_gain\"\n\
         [[cases]]\nname = \"given\"\n[[cases.expect]]\nkind = \"l2_gain\"\nkappa = 100.0\n\
         [[cases]]\nname = \"in_formation\"\nset = { \"bodies.1.rotation\" = [0.0, 0.0, 0.0], \
         \"bodies.3.rotation\" = [0.0, 0.0, 0.0], \"bodies.4.rotation\" = [0.0, 0.0, 0.0] }\n\
         [[cases.expect]]\nkind = \"l2_gain\"\n",
    );
    let out = d.join("out");
    let _ = run_campaign(&f, &out);
    let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
    let (certified, rest) = junit.split_once(r#"name="given""#).unwrap();
    let (given, in_formation) = rest.split_once(r#"name="in_formation""#).unwrap();
    // From x(0) = 0 only the leader's disturbance drives the errors: the
    // certificate bounds the measured gain (Theorem 3, L2-gain performance).
    assert!(!in_formation.contains("<failure"), "{in_formation}");
    assert!(
        certified.contains(&format!("κ = {kappa:.6}")),
        "{kappa} {certified}"
    );
    assert!(
        certified.contains("certified by `visync gains`"),
        "{certified}"
    );
    // The verdict is the comparison of the measured ratio with that κ.
    let actual = certified.split("‖x‖_L2/‖w‖_L2 = ").nth(1).unwrap();
    let ratio: f64 = actual
        .split(['<', '"', '\n', ';'])
        .next()
        .unwrap()
        .rsplit(" = ")
        .next()
        .unwrap()
        .trim()
        .parse()
        .unwrap();
    assert_eq!(certified.contains("<failure"), ratio > kappa, "{certified}");
    assert!(!given.contains("<failure"), "{given}");
}

/// Pull the number after `prefix` out of a junit excerpt.
fn number_after(text: &str, prefix: &str) -> f64 {
    let rest = if prefix.is_empty() {
        text
    } else {
        text.split(prefix)
            .nth(1)
            .unwrap_or_else(|| panic!("no `{prefix}` in {text}"))
    };
    let end = rest
        .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == '-'))
        .unwrap_or(rest.len());
    rest[..end].parse().unwrap()
}

/// `l2_dissipation` from the thesis' initial attitudes, both ch. 3 gains:
/// `‖x‖_L2 ≤ √(κ²‖w‖²_L2 + U(0))` holds, and the storage term is what makes
/// it hold (κ‖w‖_L2 alone is below ‖x‖_L2). A V_d ≠ 0 scenario is refused.
#[test]
fn l2_dissipation_bounds_both_ch3_gains_from_the_thesis_initial_state() {
    let d = dir("dissipation");
    let gain_b = models().join("ch3_attitude_gain_b.toml");
    let pose = models().join(POSE);
    let f = campaign(
        &d,
        ATT,
        &format!(
            "[[cases]]\nname = \"gain_a\"\n[[cases.expect]]\nkind = \"l2_dissipation\"\n\
             [[cases]]\nname = \"gain_b\"\nscenario = {:?}\n[[cases.expect]]\nkind = \"l2_dissipation\"\n\
             [[cases]]\nname = \"pose\"\nscenario = {:?}\nset = {{ duration = 0.01 }}\n\
             [[cases.expect]]\nkind = \"l2_dissipation\"\n",
            gain_b.display().to_string(),
            pose.display().to_string()
        ),
    );
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(!o.status.success(), "the refused pose case must not pass");
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let verdict = |n: &str| {
        results["cases"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == n)
            .unwrap()["verdicts"]
            .as_array()
            .unwrap()
            .iter()
            .find(|v| v["expectation"] == "l2_dissipation")
            .unwrap()
            .clone()
    };
    for name in ["gain_a", "gain_b"] {
        let v = verdict(name);
        assert_eq!(v["status"], "pass", "{name}: {v}");
        let expected = v["expected"].as_str().unwrap();
        // "≤ √(κ²‖w‖²_L2 + U(0)) = √(K² · W² + U) = B (…)", "‖x‖_L2 = X"
        let k = number_after(expected, "= √(");
        let w = number_after(expected, "² · ");
        let u = number_after(expected, "² + ");
        let bound = number_after(expected.rsplit(") = ").next().map_or("", |t| t), "");
        let x = number_after(v["actual"].as_str().unwrap(), "‖x‖_L2 = ");
        assert!(
            ((k * k * w * w + u).sqrt() - bound).abs() < 1e-5 * bound,
            "{expected}"
        );
        assert!(
            x <= bound && x > k * w && u > 0.0,
            "{name}: {expected}, ‖x‖ = {x}"
        );
    }
    let v = verdict("pose");
    assert_eq!(v["status"], "not_available", "{v}");
    assert!(v["actual"].as_str().unwrap().contains("law.v_d"), "{v}");
}

/// The messages of one topic: time (ns) → JSON view of the decoded message.
fn topic(mcap: &Path, name: &str) -> BTreeMap<u64, serde_json::Value> {
    recording::topic(mcap, name)
}

fn leader_position(v: &serde_json::Value) -> [f64; 3] {
    let t = &v["transforms"][0];
    assert_eq!(t["child_frame_id"], "body1");
    let p = &t["translation"];
    [
        p["x"].as_f64().unwrap(),
        p["y"].as_f64().unwrap(),
        p["z"].as_f64().unwrap(),
    ]
}

/// ns of step k (h = 1 ms).
fn at(k: u64) -> u64 {
    k * 1_000_000
}

/// The first time two recordings of a topic differ in `field`.
fn first_difference(
    a: &BTreeMap<u64, serde_json::Value>,
    b: &BTreeMap<u64, serde_json::Value>,
    field: &dyn Fn(&serde_json::Value) -> serde_json::Value,
) -> Option<u64> {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .find(|((ta, va), (tb, vb))| {
            assert_eq!(ta, tb);
            field(va) != field(vb)
        })
        .map(|((t, _), _)| *t)
}

#[test]
fn every_event_type_acts_at_its_scheduled_step() {
    // Every step recorded. A message at t = (k+1) h carries the poses of
    // step k+1 and the signals (e_e, measured) computed in step k, so an
    // event at step k first shows at t = (k+1) h.
    let d = dir("events");
    let f = campaign(
        &d,
        "ch4_pose.toml",
        r#"
record_every_step = true
set = { duration = 0.1 }
[[cases]]
name = "baseline"
[[cases]]
name = "leader"
[[cases.events]]
kind = "leader_velocity"
step = 20
velocity = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
[[cases.events]]
kind = "leader_profile"
at = 0.04
[[cases]]
name = "drop"
[[cases.events]]
kind = "drop_edge"
at = 0.05
edge = [3, 2]
[[cases.events]]
kind = "restore_edge"
step = 60
edge = [3, 2]
[[cases]]
name = "noise"
[[cases.events]]
kind = "pixel_noise"
at = 0.07
std = 0.01
"#,
    );
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = |case: &str| out.join(case).join("run.mcap");

    // Leader velocity: zero from step 20 (pose of 21 = pose of 20, still
    // moving before), its profile again from step 40.
    let base = topic(&rec("baseline"), "/tf");
    let lead = topic(&rec("leader"), "/tf");
    assert_eq!(lead.len(), 101);
    let p = |k: u64| leader_position(&lead[&at(k)]);
    assert_ne!(p(20), p(19));
    for k in 21..=40 {
        assert_eq!(p(k), p(20), "leader moved at step {k}");
    }
    assert_ne!(p(41), p(40));
    assert_eq!(
        first_difference(&base, &lead, &|v| serde_json::json!(leader_position(v))),
        Some(at(21))
    );

    // Edge dropout: `measured` false in exactly the signals of steps 50..59.
    let edge = topic(&rec("drop"), "/edges/3_2");
    let unmeasured: Vec<u64> = edge
        .iter()
        .filter(|(_, v)| v["measured"] == false)
        .map(|(t, _)| *t)
        .collect();
    assert_eq!(unmeasured, (51..=60).map(at).collect::<Vec<_>>());
    for other in ["/edges/2_1", "/edges/4_2", "/edges/5_3"] {
        assert!(topic(&rec("drop"), other)
            .values()
            .all(|v| v["measured"] == true));
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("drop/summary.json")).unwrap()).unwrap();
    let unm: Vec<u64> = summary["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["unmeasured_steps"].as_u64().unwrap())
        .collect();
    assert_eq!(unm, [0, 10, 0, 0]);

    // Pixel noise: e_e first differs from the noise-free run in step 70's signals.
    let e_e = |v: &serde_json::Value| v["e_e_norm"].clone();
    for name in ["/edges/2_1", "/edges/3_2", "/edges/4_2", "/edges/5_3"] {
        let a = topic(&rec("baseline"), name);
        let b = topic(&rec("noise"), name);
        assert_eq!(first_difference(&a, &b, &e_e), Some(at(71)), "{name}");
    }
}

#[test]
fn the_same_event_script_gives_the_same_fingerprint_in_every_backend() {
    // The inproc twin runs twice (two cases, two jobs); the agents twin
    // (five processes over Zenoh, events delivered in `ctl/start`) must end
    // bit for bit in the same state, and a grouped partition too.
    let d = dir("fingerprint");
    let script = r#"
[[cases.events]]
kind = "drop_edge"
at = 0.02
edge = [2, 1]
[[cases.events]]
kind = "pixel_noise"
step = 30
std = 0.001
[[cases.events]]
kind = "restore_edge"
at = 0.05
edge = [2, 1]
[[cases.events]]
kind = "leader_velocity"
step = 60
velocity = [0.1, 0.0, 0.0, 0.0, 0.0, 0.2]
[[cases.events]]
kind = "leader_profile"
step = 80
"#;
    let body = format!(
        "set = {{ duration = 0.1 }}\n\
         [[cases]]\nname = \"inproc_a\"\nbackend = \"inproc\"\n{script}\n\
         [[cases]]\nname = \"inproc_b\"\nbackend = \"inproc\"\n{script}\n\
         [[cases]]\nname = \"agents\"\nbackend = \"agents\"\nprocesses = 5\n{script}\n\
         [[cases]]\nname = \"agents_grouped\"\nbackend = \"agents\"\nprocesses = [[1, 4], [2, 3, 5]]\n{script}\n\
         [[cases]]\nname = \"plain\"\n\
         [[compare]]\nleft = \"inproc_a\"\nop = \"==\"\nright = \"inproc_b\"\nmetric = \"final_state_sha256\"\n\
         [[compare]]\nleft = \"inproc_a\"\nop = \"!=\"\nright = \"plain\"\nmetric = \"final_state_sha256\"\n"
    );
    let f = campaign(&d, "ch4_pose.toml", &body);
    let out = d.join("out");
    let o = Command::new(bin())
        .args(["campaign".as_ref(), f.as_os_str()])
        .args([
            "--out".as_ref(),
            out.as_os_str(),
            "--jobs".as_ref(),
            "2".as_ref(),
        ])
        .output()
        .unwrap();
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let case = |n: &str| {
        results["cases"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == n)
            .unwrap()
            .clone()
    };
    let sha = |n: &str| case(n)["summary"]["final_state_sha256"].clone();
    assert!(sha("inproc_a").is_string());
    assert_eq!(sha("inproc_a"), sha("inproc_b"));
    assert_ne!(sha("inproc_a"), sha("plain"));
    for c in results["compare"].as_array().unwrap() {
        assert_eq!(c["verdict"]["status"], "pass", "{c}");
    }
    for n in ["agents", "agents_grouped"] {
        let c = case(n);
        assert!(c["error"].is_null(), "{n}: {c}");
        assert_eq!(c["summary"]["final_state_sha256"], sha("inproc_a"), "{n}");
        assert_eq!(
            c["summary"]["steps"],
            case("inproc_a")["summary"]["steps"],
            "{n}"
        );
    }
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The agents case ran from the overridden scenario and the event script.
    let written = std::fs::read_to_string(out.join("agents/scenario.toml")).unwrap();
    assert!(written.contains("duration = 0.1"), "{written}");
    let script: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("agents/events.json")).unwrap()).unwrap();
    assert_eq!(script.as_array().unwrap().len(), 5, "{script}");
}

#[test]
fn an_agent_crash_aborts_the_case_and_the_aborted_expectation_judges_it() {
    let d = dir("agent_events");
    let f = campaign(
        &d,
        "ch4_pose.toml",
        "set = { duration = 0.01 }\nbackend = \"agents\"\n\
         [[cases]]\nname = \"kill\"\n[[cases.events]]\nkind = \"kill_agent\"\nstep = 5\nbody = 3\n\
         [[cases.expect]]\nkind = \"aborted\"\nvalue = true\n",
    );
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("kill").join("summary.json")).unwrap())
            .unwrap();
    let reason = s["aborted"].as_str().expect("aborted");
    assert!(reason.contains("body 3"), "{reason}");
    assert_eq!(s["steps"], 4, "killed at the start of step 5");
}

#[test]
fn sweeps_expand_to_the_cartesian_product_and_report_plots() {
    let d = dir("sweep");
    let f = campaign(
        &d,
        "ch4_pose.toml",
        r#"
set = { duration = 0.05 }
[[cases]]
name = "grid"
seeds = 2
[cases.matrix]
"noise.pixel_std" = [0.0, 0.001]
[cases.zip]
"bodies.2.gains.k_c" = [10.0, 15.0, 20.0]
"bodies.3.gains.k_c" = [30.0, 36.0, 40.0]
"#,
    );
    let o = run(&[f.as_os_str(), "--list".as_ref()]);
    assert!(o.status.success());
    let listing = String::from_utf8_lossy(&o.stdout);
    assert!(listing.contains("12 cases"), "{listing}");
    assert!(
        listing.contains("grid[pixel_std=0.001,k_c=20.0,seed=1]"),
        "{listing}"
    );
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("plots/grid_l2_error_norm_vs_k_c.png"),
        "{report}"
    );
    assert!(out
        .join("plots/grid_l2_error_norm_vs_pixel_std.png")
        .is_file());
    // The override reached the model: body 2's k_c changes the run.
    let s = |dir: &str| -> serde_json::Value {
        serde_json::from_slice(
            &std::fs::read(out.join("grid").join(dir).join("summary.json")).unwrap(),
        )
        .unwrap()
    };
    assert_ne!(
        s("pixel_std=0.0,k_c=10.0,seed=0")["l2_error_norm"],
        s("pixel_std=0.0,k_c=20.0,seed=0")["l2_error_norm"]
    );
    // Seeds matter only with noise.
    assert_eq!(
        s("pixel_std=0.0,k_c=10.0,seed=0")["final_state_sha256"],
        s("pixel_std=0.0,k_c=10.0,seed=1")["final_state_sha256"]
    );
    assert_ne!(
        s("pixel_std=0.001,k_c=10.0,seed=0")["final_state_sha256"],
        s("pixel_std=0.001,k_c=10.0,seed=1")["final_state_sha256"]
    );
}

#[test]
fn the_shipped_campaigns_are_valid() {
    let dir = models().join("campaigns");
    for f in ["thesis", "literal_vs_feedforward", "robustness", "faults"] {
        let path = dir.join(format!("{f}.toml"));
        let o = run(&[path.as_os_str(), "--list".as_ref()]);
        assert!(
            o.status.success(),
            "{f}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

// ------------------------------------------------ malformed campaign files

/// `body` must be rejected before anything runs, with an error naming the
/// campaign file, the field and the value.
fn rejects(name: &str, scenario: &str, body: &str, field: &str, value: &str, reason: &str) {
    let d = dir(&format!("bad_{name}"));
    let f = campaign(&d, scenario, body);
    let o = run(&[f.as_os_str(), "--out".as_ref(), d.join("out").as_os_str()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{name}: accepted");
    let head = format!("{}: {field} = {value}: ", f.display());
    assert!(err.contains(&head), "{name}: expected `{head}` in {err}");
    assert!(err.contains(reason), "{name}: expected `{reason}` in {err}");
    assert!(!d.join("out").exists(), "{name}: something ran");
}

macro_rules! malformed {
    ($($test:ident: $scen:expr, $body:expr, $field:expr, $value:expr, $reason:expr;)*) => {$(
        #[test]
        fn $test() {
            rejects(stringify!($test), $scen, $body, $field, $value, $reason);
        }
    )*};
}

const POSE: &str = "ch4_pose.toml";
const ATT: &str = "ch3_attitude_gain_a.toml";

malformed! {
    rule_unknown_field: POSE, "[[cases]]\nname = \"a\"\nbogus = 1\n",
        "cases[0].bogus", "bogus", "unknown field";
    rule_wrong_type: POSE, "[[cases]]\nname = \"a\"\nbackend = 3\n",
        "cases[0].backend", "3", "wanted string";
    rule_unknown_backend: POSE, "[[cases]]\nname = \"a\"\nbackend = \"cloud\"\n",
        "cases[0].backend", "cloud", "unknown variant";
    rule_no_cases: POSE, "cases = []\n", "cases", "[]", "at least one";
    rule_bad_case_name: POSE, "[[cases]]\nname = \"a b\"\n",
        "cases[0].name", "\"a b\"", "letters, digits";
    rule_duplicate_case_name: POSE, "[[cases]]\nname = \"a\"\n[[cases]]\nname = \"a\"\n",
        "cases[1].name", "a", "duplicate case name";
    rule_override_unknown_body: POSE, "[[cases]]\nname = \"a\"\nset = { \"bodies.9.gains.k_c\" = 1.0 }\n",
        "cases[0].set.\"bodies.9.gains.k_c\"", "1.0", "no body with id 9";
    rule_override_bad_index: POSE, "[[cases]]\nname = \"a\"\nset = { \"edges.7.d\" = [0.0, 0.0, 0.0] }\n",
        "cases[0].set.\"edges.7.d\"", "[0.0, 0.0, 0.0]", "no index 7";
    rule_override_invalid_value: POSE, "[[cases]]\nname = \"a\"\nset = { \"bodies.3.gains.k_c\" = -20.0 }\n",
        "cases[0].set.\"bodies.3.gains.k_c\"", "-20.0", "bodies[2].gains.k_c = -20: must be positive";
    rule_override_unknown_scenario_field: POSE, "[[cases]]\nname = \"a\"\nset = { \"noise.colour\" = 1 }\n",
        "cases[0].set.\"noise.colour\"", "1", "unknown field";
    rule_sweep_not_a_list: POSE, "[[cases]]\nname = \"a\"\nmatrix = { h = 0.001 }\n",
        "cases[0].matrix.\"h\"", "0.001", "non-empty list";
    rule_sweep_value_invalid: POSE, "[[cases]]\nname = \"a\"\nmatrix = { h = [0.001, -1.0] }\n",
        "cases[0].matrix.\"h\"", "-1.0", "h = -1: must be positive";
    rule_zip_lengths_differ: POSE, "[[cases]]\nname = \"a\"\nzip = { \"bodies.2.gains.k_c\" = [1.0, 2.0], \"bodies.3.gains.k_c\" = [1.0] }\n",
        "cases[0].zip.\"bodies.3.gains.k_c\"", "1 values", "advance together";
    rule_swept_and_set: POSE, "[[cases]]\nname = \"a\"\nset = { h = 0.001 }\nmatrix = { h = [0.001] }\n",
        "cases[0].matrix.\"h\"", "h", "sweep it or set it";
    rule_zero_seeds: POSE, "[[cases]]\nname = \"a\"\nseeds = 0\n",
        "cases[0].seeds", "0", "at least one seed";
    rule_event_time_not_a_multiple_of_h: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"pixel_noise\"\nat = 0.0015\nstd = 0.1\n",
        "cases[0].events[0].at", "0.0015", "not a multiple of the scenario's h = 0.001 s (between steps 1 and 2)";
    rule_event_after_the_end: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"pixel_noise\"\nstep = 5000\nstd = 0.1\n",
        "cases[0].events[0].step", "5000", "not before the end of the run (5000 steps)";
    rule_event_at_and_step: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"leader_profile\"\nat = 1.0\nstep = 3\n",
        "cases[0].events[0].at", "1", "not both";
    rule_event_without_time: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"leader_profile\"\n",
        "cases[0].events[0].at", "(missing)", "`at` (s) or `step`";
    rule_event_missing_payload: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"drop_edge\"\nstep = 1\n",
        "cases[0].events[0].edge", "(missing)", "a `drop_edge` event needs `edge`";
    rule_event_extra_payload: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"pixel_noise\"\nstep = 1\nstd = 0.1\nbody = 2\n",
        "cases[0].events[0].body", "(given)", "takes no `body`";
    rule_event_unknown_edge: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"drop_edge\"\nstep = 1\nedge = [1, 2]\n",
        "cases[0].events[0].edge", "[1, 2]", "no edge where 1 sees 2";
    rule_event_negative_noise: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"pixel_noise\"\nstep = 1\nstd = -1.0\n",
        "cases[0].events[0].std", "-1", "≥ 0";
    rule_crash_needs_agents_backend: POSE, "[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"kill_agent\"\nstep = 1\nbody = 2\n",
        "cases[0].events[0].kind", "kill_agent", "unannounced crash (the run aborts): `agents` backend only";
    rule_pause_needs_resume: POSE, "backend = \"agents\"\n[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"pause_agent\"\nstep = 1\nbody = 2\n",
        "cases[0].events[0].kind", "pause_agent", "without a later resume_agent";
    rule_agent_event_on_the_fmu_backend: POSE, "backend = \"fmu\"\n[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"kill_agent\"\nstep = 1\nbody = 2\n",
        "cases[0].events[0].kind", "kill_agent", "the `fmu` backend injects faults through FMU inputs";
    rule_estimate_error_is_inproc_only: POSE, "backend = \"agents\"\n[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"estimate_error\"\nstep = 0\nedge = [2, 1]\noffset = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]\n",
        "cases[0].events[0].kind", "estimate_error", "`backend = \"inproc\"` only";
    rule_diverged_takes_no_bound: POSE, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"diverged\"\nmax = 1.0\n",
        "cases[0].expect[0].max", "(given)", "takes no `max`";
    rule_agent_event_unknown_body: POSE, "backend = \"agents\"\n[[cases]]\nname = \"a\"\n[[cases.events]]\nkind = \"pause_agent\"\nstep = 1\nbody = 9\n",
        "cases[0].events[0].body", "9", "unknown body id";
    rule_processes_need_agents: POSE, "[[cases]]\nname = \"a\"\nbackend = \"fmu\"\nprocesses = 2\n",
        "cases[0].processes", "fmu", "`agents` and `inproc` backends only";
    rule_processes_count: POSE, "backend = \"agents\"\nprocesses = 9\n[[cases]]\nname = \"a\"\n",
        "processes", "9", "between 1 and the number of bodies (5)";
    rule_process_groups_partition_bodies: POSE, "backend = \"agents\"\n[[cases]]\nname = \"a\"\nprocesses = [[1, 2], [2, 3, 4, 5]]\n",
        "cases[0].processes", "2", "exactly one group";
    rule_expectation_needs_a_bound: POSE, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"l2_norm\"\n",
        "cases[0].expect[0].max", "(missing)", "needs `min`, `max` or `approx`";
    rule_expectation_approx_and_max: POSE, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"l2_norm\"\napprox = 1.0\nmax = 2.0\n",
        "cases[0].expect[0].approx", "1", "not both";
    rule_expectation_min_above_max: POSE, "[[expect]]\nkind = \"min_distance\"\nmin = 3.0\nmax = 2.0\n[[cases]]\nname = \"a\"\n",
        "expect[0].min", "3", "is above max = 2";
    rule_expectation_position_on_attitude_law: ATT, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"position_settle\"\nmax = 1.0\n",
        "cases[0].expect[0].kind", "position_settle", "pose laws only";
    rule_expectation_unknown_edge: POSE, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"rotation_settle\"\nedge = [5, 1]\nmax = 1.0\n",
        "cases[0].expect[0].edge", "[5, 1]", "no edge where 5 sees 1";
    rule_expectation_foreign_parameter: POSE, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"l2_gain\"\nmax = 1.0\n",
        "cases[0].expect[0].max", "(given)", "a `l2_gain` expectation takes no `max`";
    rule_expectation_edge_on_global_metric: POSE, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"l2_norm\"\nedge = [2, 1]\nmax = 1.0\n",
        "cases[0].expect[0].edge", "(given)", "takes no `edge`";
    rule_expectation_bad_sha: POSE, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"final_state_sha256\"\nsha256 = \"abc\"\n",
        "cases[0].expect[0].sha256", "abc", "64 hex digits";
    rule_expectation_bad_kappa: POSE, "[[cases]]\nname = \"a\"\n[[cases.expect]]\nkind = \"l2_gain\"\nkappa = -2.0\n",
        "cases[0].expect[0].kappa", "-2", "positive";
    rule_compare_unknown_case: POSE, "[[cases]]\nname = \"a\"\n[[compare]]\nleft = \"a\"\nop = \"<\"\nright = \"b\"\nmetric = \"l2_error_norm\"\n",
        "compare[0].right", "b", "names no case";
    rule_compare_swept_case_needs_expanded_name: POSE, "[[cases]]\nname = \"a\"\nseeds = 2\n[[compare]]\nleft = \"a\"\nop = \"<\"\nright = \"a\"\nmetric = \"l2_error_norm\"\n",
        "compare[0].left", "a", "expanded name";
    rule_compare_fingerprint_order: POSE, "[[cases]]\nname = \"a\"\n[[compare]]\nleft = \"a\"\nop = \"<\"\nright = \"a\"\nmetric = \"final_state_sha256\"\n",
        "compare[0].op", "<", "`==` or `!=` only";
    rule_samples_zero: POSE, "samples = 0\n[[cases]]\nname = \"a\"\n",
        "samples", "0", "at least 1";
}

#[test]
fn rule_missing_scenario_file() {
    let missing = models().join("nope.toml").display().to_string();
    rejects(
        "missing_scenario_file",
        "nope.toml",
        "[[cases]]\nname = \"a\"\n",
        "scenario",
        &missing,
        "cannot read",
    );
}

#[test]
fn rule_unreadable_campaign_file() {
    let o = run(&["/nonexistent/c.toml".as_ref()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("/nonexistent/c.toml: (file) = /nonexistent/c.toml: cannot read"),
        "{err}"
    );
}

#[test]
fn rule_not_toml() {
    let d = dir("bad_not_toml");
    let f = d.join("c.toml");
    std::fs::write(&f, "name = \"t\"\n[[cases]\n").unwrap();
    let o = run(&[f.as_os_str()]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&format!("{}: ", f.display())), "{err}");
    assert!(err.contains("line 2"), "{err}");
}

// ------------------------------------------------------------- fmu backend

/// The FMU library `visync` packs (next to the binary): built by
/// `cargo build --release -p visync-fmu`, which `scripts/test` runs first.
fn require_fmu_library() {
    let lib = Path::new(bin()).with_file_name("libvisync_fmu.so");
    assert!(
        lib.is_file(),
        "{} is missing: run `cargo build --release -p visync-fmu` before these tests",
        lib.display()
    );
}

fn summary(out: &Path, case: &str) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join(case).join("summary.json")).unwrap()).unwrap()
}

#[test]
fn the_fmu_backend_equals_its_inproc_twin_with_every_fault_input() {
    require_fmu_library();
    let d = dir("fmu_twin");
    // Every step recorded, so the recordings can be compared message by message.
    let script = r#"
[[cases.events]]
kind = "drop_edge"
at = 0.05
edge = [3, 2]
[[cases.events]]
kind = "leader_velocity"
step = 100
velocity = [0.2, 0.0, 0.1, 0.0, 0.0, 0.3]
[[cases.events]]
kind = "pixel_noise"
step = 150
std = 0.002
[[cases.events]]
kind = "restore_edge"
step = 200
edge = [3, 2]
[[cases.events]]
kind = "leader_profile"
at = 0.3
"#;
    let body = format!(
        "record_every_step = true\nset = {{ duration = 0.5 }}\n\
         [[cases]]\nname = \"fmu\"\nbackend = \"fmu\"\n{script}\n\
         [[cases]]\nname = \"inproc\"\nbackend = \"inproc\"\n{script}\n\
         [[cases]]\nname = \"plain_fmu\"\nbackend = \"fmu\"\n\
         [[compare]]\nleft = \"fmu\"\nop = \"==\"\nright = \"inproc\"\nmetric = \"final_state_sha256\"\n\
         [[compare]]\nleft = \"fmu\"\nop = \"!=\"\nright = \"plain_fmu\"\nmetric = \"final_state_sha256\"\n"
    );
    let f = campaign(&d, "ch4_pose.toml", &body);
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let (fmu, inproc) = (summary(&out, "fmu"), summary(&out, "inproc"));
    assert_eq!(fmu["front"], "fmu");
    assert_eq!(inproc["front"], "inproc");
    assert_eq!(fmu["steps"], 500);
    assert!(fmu["final_state_sha256"].is_string());
    assert_eq!(fmu["final_state_sha256"], inproc["final_state_sha256"]);
    assert_ne!(
        fmu["final_state_sha256"],
        summary(&out, "plain_fmu")["final_state_sha256"]
    );
    // Not only the fingerprint: every metric, bit for bit (wall time aside).
    for key in [
        "edges",
        "l2_error_norm",
        "final_error_norm",
        "min_edge_distance_m",
        "bodies",
        "diverged",
    ] {
        assert_eq!(fmu[key], inproc[key], "{key}");
    }
    // The dropout (steps 50..199 of edge 3→2) reached the FMU.
    assert_eq!(fmu["edges"][1]["unmeasured_steps"], 150);
    // The recordings follow the same convention: identical messages.
    let rec = |case: &str| out.join(case).join("run.mcap");
    for name in ["/tf", "/metrics", "/edges/2_1", "/edges/3_2"] {
        let (a, b) = (topic(&rec("fmu"), name), topic(&rec("inproc"), name));
        assert_eq!(a.len(), 501, "{name}");
        assert!(a == b, "{name}: the fmu recording differs from inproc");
    }
    // The case directory holds the FMU it ran.
    assert!(out.join("fmu/ch4_pose.fmu").is_file());
    assert!(out.join("fmu/fmu/modelDescription.xml").is_file());
}

#[test]
fn a_failing_expectation_on_the_fmu_backend_is_named_in_junit() {
    require_fmu_library();
    let d = dir("fmu_failing");
    let f = campaign(
        &d,
        "ch4_pose.toml",
        r#"
set = { duration = 0.05 }
backend = "fmu"
[[cases]]
name = "fmu_strict"
[[cases.expect]]
kind = "no_divergence"
[[cases.expect]]
kind = "final_rotation_error"
edge = [2, 1]
max = 1e-12
"#,
    );
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(!o.status.success(), "{o:?}");
    let junit = std::fs::read_to_string(out.join("junit.xml")).unwrap();
    assert!(
        junit.contains(r#"tests="1" failures="1" errors="0""#),
        "{junit}"
    );
    let failure = junit
        .split_once(r#"name="fmu_strict""#)
        .unwrap()
        .1
        .split("</failure>")
        .next()
        .unwrap();
    assert!(
        failure.contains("final_rotation_error (edge 2→1)"),
        "{failure}"
    );
    assert!(failure.contains("cases[0].expect[1]"), "{failure}");
    assert_eq!(summary(&out, "fmu_strict")["front"], "fmu");
}

#[test]
fn pose_fit_is_bit_identical_in_run_campaign_agents_and_fmu() {
    // The pose-fit reconstruction (a fixed-cap Gauss–Newton per edge-step)
    // under pixel noise large enough that some fits are rejected: the
    // fallbacks to first order must be the same steps in every front.
    require_fmu_library();
    let d = dir("pose_fit_fronts");
    let set = "set = { duration = 0.1, simulation.reconstruction = \"pose_fit\", \
               noise.pixel_std = 3.0, noise.seed = 5 }\n";
    let body = format!(
        "{set}\
         [[cases]]\nname = \"inproc\"\nbackend = \"inproc\"\n\
         [[cases]]\nname = \"agents\"\nbackend = \"agents\"\nprocesses = 2\n\
         [[cases]]\nname = \"fmu\"\nbackend = \"fmu\"\n\
         [[cases]]\nname = \"image\"\nbackend = \"inproc\"\nset = {{ simulation.reconstruction = \"image\" }}\n\
         [[compare]]\nleft = \"inproc\"\nop = \"==\"\nright = \"agents\"\nmetric = \"final_state_sha256\"\n\
         [[compare]]\nleft = \"inproc\"\nop = \"==\"\nright = \"fmu\"\nmetric = \"final_state_sha256\"\n\
         [[compare]]\nleft = \"inproc\"\nop = \"!=\"\nright = \"image\"\nmetric = \"final_state_sha256\"\n"
    );
    let f = campaign(&d, "ch4_pose.toml", &body);
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let inproc = summary(&out, "inproc");
    let fallbacks: u64 = inproc["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["fit_fallbacks"].as_u64().unwrap())
        .sum();
    assert!(fallbacks > 0, "the noise is meant to reject some fits");
    for front in ["agents", "fmu"] {
        let s = summary(&out, front);
        assert_eq!(s["front"], front);
        for key in ["final_state_sha256", "edges", "l2_error_norm", "diverged"] {
            assert_eq!(s[key], inproc[key], "{front}: {key}");
        }
    }
    // `visync run` of the case's scenario: the same fingerprint again.
    let scen = out.join("agents/scenario.toml");
    let run_out = d.join("run");
    let o = Command::new(bin())
        .args(["run".as_ref(), scen.as_os_str(), "--no-plots".as_ref()])
        .args(["--out".as_ref(), run_out.as_os_str()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = summary(&run_out, "");
    assert_eq!(s["final_state_sha256"], inproc["final_state_sha256"]);
    assert_eq!(s["edges"], inproc["edges"]);
}

#[test]
fn the_diverged_expectation_pins_a_divergence_and_estimate_errors_act() {
    let d = dir("diverged_pin");
    // h = 10 ms with the first-order reconstruction diverges (measured);
    // pose_fit from the same start does not.
    let body = "set = { h = 0.01, duration = 0.5 }\n\
         [[cases]]\nname = \"image\"\n\
         [[cases.expect]]\nkind = \"diverged\"\n\
         [[cases]]\nname = \"pose_fit\"\nset = { simulation.reconstruction = \"pose_fit\" }\n\
         [[cases.expect]]\nkind = \"diverged\"\nvalue = false\n\
         [[cases.expect]]\nkind = \"fit_fallbacks\"\nmax = 0\n\
         [[cases]]\nname = \"offset\"\nset = { simulation.reconstruction = \"pose_fit\" }\n\
         [[cases.events]]\nkind = \"estimate_error\"\nstep = 0\nedge = [2, 1]\noffset = [0.5, 0.0, 0.0, 0.0, 0.0, 0.3]\n\
         [[cases.expect]]\nkind = \"no_divergence\"\n";
    let f = campaign(&d, "ch4_pose.toml", body);
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(summary(&out, "image")["diverged"], true);
    // The offset reached the observer: its run differs from the plain one.
    assert_ne!(
        summary(&out, "offset")["l2_error_norm"],
        summary(&out, "pose_fit")["l2_error_norm"]
    );
}

// ------------------------------------------------------------- ssp backend

/// Every metric of `summary.json` but the wall time and the front.
const SAME_METRICS: [&str; 9] = [
    "final_state_sha256",
    "steps",
    "edges",
    "l2_error_norm",
    "final_error_norm",
    "min_edge_distance_m",
    "bodies",
    "diverged",
    "divergence",
];

#[test]
fn the_ssp_backend_equals_inproc_on_ch4_pose_and_ch3_gain_a() {
    // The exported SSP (one body FMU per body, wired by its SSD's
    // connections) under the Jacobi master is `visync run`'s lockstep:
    // the same fingerprint and metrics, bit for bit, on both thesis runs.
    require_fmu_library();
    let d = dir("ssp_thesis");
    let ch3 = models().join("ch3_attitude_gain_a.toml");
    let ch3 = format!("scenario = {:?}", ch3.display().to_string());
    let body = format!(
        "[[cases]]\nname = \"ch4_ssp\"\nbackend = \"ssp\"\n\
         [[cases]]\nname = \"ch4_inproc\"\nbackend = \"inproc\"\n\
         [[cases]]\nname = \"ch3a_ssp\"\nbackend = \"ssp\"\n{ch3}\n\
         [[cases]]\nname = \"ch3a_inproc\"\nbackend = \"inproc\"\n{ch3}\n\
         [[compare]]\nleft = \"ch4_ssp\"\nop = \"==\"\nright = \"ch4_inproc\"\nmetric = \"final_state_sha256\"\n\
         [[compare]]\nleft = \"ch3a_ssp\"\nop = \"==\"\nright = \"ch3a_inproc\"\nmetric = \"final_state_sha256\"\n"
    );
    let f = campaign(&d, "ch4_pose.toml", &body);
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    for (case, steps) in [("ch4", 5000), ("ch3a", 30000)] {
        let ssp = summary(&out, &format!("{case}_ssp"));
        let inproc = summary(&out, &format!("{case}_inproc"));
        assert_eq!(ssp["front"], "ssp");
        assert_eq!(ssp["steps"], steps, "{case}");
        assert!(ssp["final_state_sha256"].is_string());
        for key in SAME_METRICS {
            assert_eq!(ssp[key], inproc[key], "{case}: {key}");
        }
        // The same samples recorded, message for message.
        let rec = |c: &str| out.join(format!("{case}_{c}")).join("run.mcap");
        for name in ["/tf", "/metrics"] {
            let (a, b) = (topic(&rec("ssp"), name), topic(&rec("inproc"), name));
            assert!(a.len() > 1000, "{case} {name}");
            assert!(
                a == b,
                "{case} {name}: the ssp recording differs from inproc"
            );
        }
    }
    // The case directory holds the SSP it ran and its unpacked FMUs.
    assert!(out.join("ch4_ssp/ch4_pose.ssp").is_file());
    assert!(out.join("ch4_ssp/ssp/body3/modelDescription.xml").is_file());
}

#[test]
fn the_ssp_backend_takes_edge_events_as_body_fmu_inputs() {
    require_fmu_library();
    let d = dir("ssp_events");
    let script = "[[cases.events]]\nkind = \"drop_edge\"\nat = 0.05\nedge = [3, 2]\n\
                  [[cases.events]]\nkind = \"restore_edge\"\nstep = 200\nedge = [3, 2]\n";
    let body = format!(
        "record_every_step = true\nset = {{ duration = 0.5 }}\n\
         [[cases]]\nname = \"ssp\"\nbackend = \"ssp\"\n{script}\
         [[cases]]\nname = \"inproc\"\nbackend = \"inproc\"\n{script}\
         [[cases]]\nname = \"plain_ssp\"\nbackend = \"ssp\"\n"
    );
    let f = campaign(&d, "ch4_pose.toml", &body);
    let out = d.join("out");
    let o = run_campaign(&f, &out);
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    let (ssp, inproc) = (summary(&out, "ssp"), summary(&out, "inproc"));
    for key in SAME_METRICS {
        assert_eq!(ssp[key], inproc[key], "{key}");
    }
    // The dropout (steps 50..199 of edge 3→2) reached body 3's FMU.
    assert_eq!(ssp["edges"][1]["unmeasured_steps"], 150);
    // Observer 3 coasted 150 steps: back on the image, the first-order
    // reconstruction runs away (design.md §3) and both fronts diverge at
    // the same step in the same state.
    assert_eq!(ssp["diverged"], true);
    assert_eq!(ssp["steps"], 313);
    let plain = summary(&out, "plain_ssp");
    assert_eq!(
        (&plain["diverged"], &plain["steps"]),
        (&false.into(), &500.into())
    );
    assert_ne!(ssp["final_state_sha256"], plain["final_state_sha256"]);
    // Every recorded instant 0..=313 the same (by time: `inproc` writes the
    // diverged instant twice, first with the held signals).
    let rec = |case: &str| out.join(case).join("run.mcap");
    for name in ["/tf", "/metrics", "/edges/2_1", "/edges/3_2"] {
        let (a, b) = (topic(&rec("ssp"), name), topic(&rec("inproc"), name));
        assert_eq!(a.len(), 314, "{name}");
        assert!(a == b, "{name}: the ssp recording differs from inproc");
    }
}

#[test]
fn the_ssp_backend_refuses_events_no_body_fmu_input_carries() {
    require_fmu_library();
    let d = dir("ssp_refused");
    for (kind, extra, why) in [
        (
            "leader_velocity",
            "velocity = [0.2, 0.0, 0.1, 0.0, 0.0, 0.3]",
            "leader_velocity/leader_profile: a body FMU has no leader velocity input",
        ),
        (
            "pixel_noise",
            "std = 0.002",
            "pixel_noise: a body FMU has no pixel noise input",
        ),
    ] {
        let body = format!(
            "set = {{ duration = 0.1 }}\n[[cases]]\nname = \"a\"\nbackend = \"ssp\"\n\
             [[cases.events]]\nkind = \"drop_edge\"\nstep = 2\nedge = [3, 2]\n\
             [[cases.events]]\nkind = \"{kind}\"\nstep = 10\n{extra}\n"
        );
        let f = campaign(&d, "ch4_pose.toml", &body);
        let out = d.join(kind);
        let o = run_campaign(&f, &out);
        assert!(!o.status.success(), "{kind}");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        let want =
            format!("case a: event 2 (step 10, t = 0.01 s) cannot run on the `ssp` backend: {why}");
        assert!(text.contains(&want), "{kind}: {text}");
        // Refused before anything ran.
        assert!(!out.join("a/ch4_pose.ssp").exists(), "{kind}");
    }
}
