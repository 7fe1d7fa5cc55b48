//! End-to-end tests of `visync spawn` (real agent processes on loopback).
//! Needs `visync-agent` next to `visync` (`cargo build --release --workspace`).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
mod recording;
use common::{agent_exists, json, root, short_ch4, tmp, unmeasured, visync, wait_bounded, VISYNC};

fn summary(dir: &Path) -> serde_json::Value {
    json(&dir.join("summary.json"))
}

/// Everything but the front name and the wall time must agree.
fn assert_same_run(a: &serde_json::Value, b: &serde_json::Value) {
    let strip = |v: &serde_json::Value| {
        let mut v = v.clone();
        let o = v.as_object_mut().unwrap();
        o.remove("front");
        o.remove("wall_time_s");
        v
    };
    assert_eq!(strip(a), strip(b));
}

fn compare_with_run(scenario: &str, processes: &str, name: &str) {
    compare_with_run_args(scenario, &["--processes", processes], name)
}

fn compare_with_run_args(scenario: &str, spawn_args: &[&str], name: &str) {
    agent_exists();
    let d = tmp(name);
    let (r, s) = (d.join("run"), d.join("spawn"));
    let out = visync(
        &["run", scenario, "--out", r.to_str().unwrap()],
        Duration::from_secs(120),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut args = vec!["spawn", scenario, "--out", s.to_str().unwrap()];
    args.extend_from_slice(spawn_args);
    let out = visync(&args, Duration::from_secs(120));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (a, b) = (summary(&r), summary(&s));
    assert_eq!(a["final_state_sha256"], b["final_state_sha256"]);
    assert_eq!(b["front"], "agents");
    assert_eq!(b["aborted"], serde_json::Value::Null);
    assert_same_run(&a, &b);
    assert_mcap_readable(&s.join("run.mcap"));
    let _ = std::fs::remove_dir_all(&d);
}

fn assert_mcap_readable(path: &Path) -> usize {
    let n = recording::topics(path).values().sum();
    assert!(n > 0, "empty MCAP");
    n
}

#[test]
fn spawn_ch4_pose_in_5_processes_is_bit_identical_to_run() {
    compare_with_run("models/ch4_pose.toml", "5", "ch4");
}

#[test]
fn spawn_ch3_gain_a_is_bit_identical_to_run() {
    compare_with_run("models/ch3_attitude_gain_a.toml", "3", "ch3");
}

/// The ids of the agent processes started by `parent`, with their command lines.
/// Groups of bodies on one session: in-memory frames inside a process,
/// Zenoh between them, telemetry in per-process batches.
#[test]
fn shared_session_groups_are_bit_identical_to_run() {
    compare_with_run_args(
        "models/ch4_pose.toml",
        &["--processes", "2", "--shared-session"],
        "shared2",
    );
    compare_with_run_args(
        "models/ch3_attitude_gain_a.toml",
        &["--partition", "1,3;2,4,5", "--shared-session"],
        "shared_partition",
    );
    // Every body in one process: nothing crosses processes, so the group
    // never waits for the network (its telemetry must still leave during
    // the run: tests/python/test_live.py watches that live).
    compare_with_run_args(
        "models/ch4_pose.toml",
        &["--processes", "1", "--shared-session"],
        "shared1",
    );
}

/// Agents started by hand, as on other machines, meeting the coordinator
/// through a Zenoh router (the README's `zenohd` recipe, with the router
/// opened by this test: `zenohd` is a Zenoh session in router mode).
#[test]
fn agents_started_by_hand_join_through_a_router() {
    agent_exists();
    let d = tmp("router");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let rt = tokio::runtime::Runtime::new().unwrap();
    let mut cfg = zenoh::Config::default();
    cfg.insert_json5("mode", "\"router\"").unwrap();
    cfg.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    cfg.insert_json5("listen/endpoints", &format!("[\"{endpoint}\"]"))
        .unwrap();
    let router = rt.block_on(async { zenoh::open(cfg).await }).unwrap();
    let z = d.join("z.json5");
    std::fs::write(
        &z,
        format!(
            "{{mode:\"peer\",connect:{{endpoints:[\"{endpoint}\"]}},scouting:{{multicast:{{enabled:false}}}}}}"
        ),
    )
    .unwrap();
    let scenario = short_ch4(&d, 0.5);
    let (r, s) = (d.join("run"), d.join("spawn"));
    let out = visync(
        &[
            "run",
            scenario.to_str().unwrap(),
            "--out",
            r.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert!(out.status.success());
    let coordinator = Command::new(VISYNC)
        .args(["spawn", scenario.to_str().unwrap(), "--processes", "0"])
        .args([
            "--run-id",
            "byhand",
            "--insecure",
            "--zenoh-config",
            z.to_str().unwrap(),
        ])
        .args(["--out", s.to_str().unwrap()])
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let agent = Path::new(VISYNC).with_file_name("visync-agent");
    let hand = |bodies: &str, p: &str| {
        Command::new(&agent)
            .args(["--scenario", scenario.to_str().unwrap(), "--run", "byhand"])
            .args(["--bodies", bodies, "--process", p])
            .args(["--zenoh-config", z.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let agents = [hand("1,2", "0"), hand("3,4,5", "1")];
    let out = wait_bounded(coordinator, Duration::from_secs(90));
    for a in agents {
        let o = wait_bounded(a, Duration::from_secs(20));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_same_run(&summary(&r), &summary(&s));
    drop(router);
    let _ = std::fs::remove_dir_all(&d);
}

fn agents_of(parent: u32) -> Vec<(u32, String)> {
    let mut v = vec![];
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // pid (comm) state ppid ...
        let after = &stat[stat.rfind(')').unwrap() + 2..];
        let ppid: u32 = after.split(' ').nth(1).unwrap().parse().unwrap();
        if ppid == parent {
            let cmd = std::fs::read_to_string(format!("/proc/{pid}/cmdline"))
                .unwrap_or_default()
                .replace('\0', " ");
            if cmd.contains("visync-agent") {
                v.push((pid, cmd));
            }
        }
    }
    v
}

/// Start a realtime ch4_pose spawn and wait until its five agents run.
// The caller owns the returned child and waits for it.
#[allow(clippy::zombie_processes)]
fn realtime_ch4(d: &Path, extra: &[&str]) -> (Child, Vec<(u32, String)>) {
    let mut child = Command::new(VISYNC)
        .args([
            "spawn",
            "models/ch4_pose.toml",
            "--processes",
            "5",
            "--realtime",
        ])
        .args(["--out", d.to_str().unwrap()])
        .args(extra)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    loop {
        let a = agents_of(child.id());
        // run.mcap is created once every body joined (TLS handshakes on a
        // loaded machine can take longer than the 3 s margin).
        if a.len() == 5 && t.elapsed() > Duration::from_secs(3) && d.join("run.mcap").exists() {
            return (child, a);
        }
        if t.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("agents did not start");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn signal(pid: u32, sig: &str) {
    // The process may be gone already (reaped by `visync spawn`).
    Command::new("kill")
        .args([sig, &pid.to_string()])
        .stderr(Stdio::null())
        .status()
        .unwrap();
}

fn alive(pid: u32) -> bool {
    // A zombie (exited, not yet reaped by its dead parent's init) counts as gone.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map(|s| !s[s.rfind(')').unwrap() + 2..].starts_with('Z'))
        .unwrap_or(false)
}

#[test]
fn agents_exit_when_the_coordinator_disappears() {
    agent_exists();
    let d = tmp("orphans");
    let (mut child, agents) = realtime_ch4(&d, &[]);
    signal(child.id(), "-9");
    let _ = child.wait();
    let t = Instant::now();
    while agents.iter().any(|(p, _)| alive(*p)) {
        assert!(
            t.elapsed() < Duration::from_secs(15),
            "agents still running 15 s after the coordinator died: {:?}",
            agents.iter().filter(|(p, _)| alive(*p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// A frozen agent (SIGSTOP): its neighbours wait longer than `--timeout`
/// and the run ends naming the inputs they miss.
#[test]
fn a_wait_longer_than_the_timeout_names_the_missing_inputs() {
    agent_exists();
    let d = tmp("stall");
    let (child, agents) = realtime_ch4(&d, &["--timeout", "1", "--run-id", "stall"]);
    let frozen = agents
        .iter()
        .find(|(_, c)| c.contains("--bodies 2 "))
        .unwrap()
        .0;
    signal(frozen, "-STOP");
    let out = wait_bounded(child, Duration::from_secs(60));
    signal(frozen, "-KILL");
    assert!(!out.status.success());
    let s = summary(&d);
    let reason = s["aborted"].as_str().expect("aborted reason");
    // The first body to give up names itself and the keys it waited for:
    // body 1 needs world/2, 3 and 4 need camera/3/2 and camera/4/2 (2 sees
    // 1 and is seen by 3 and 4), and 5 then needs camera/5/3.
    assert!(reason.contains("failed: waited"), "{reason}");
    assert!(
        [
            "visync/stall/world/2 (step",
            "visync/stall/camera/3/2 (step",
            "visync/stall/camera/4/2 (step",
            "visync/stall/camera/5/3 (step"
        ]
        .iter()
        .any(|k| reason.contains(k)),
        "{reason}"
    );
    assert_mcap_readable(&d.join("run.mcap"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn killing_an_agent_aborts_the_run_naming_the_body() {
    agent_exists();
    let d = tmp("kill");
    let child = Command::new(VISYNC)
        .args([
            "spawn",
            "models/ch3_attitude_gain_a.toml",
            "--processes",
            "5",
            "--realtime",
            "--out",
            d.to_str().unwrap(),
        ])
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let parent = child.id();
    // Wait until the run is under way (all five agents up, telemetry flowing).
    let t = Instant::now();
    let victim = loop {
        let a = agents_of(parent);
        if a.len() == 5 && t.elapsed() > Duration::from_secs(3) {
            break a
                .into_iter()
                .find(|(_, c)| c.contains("--bodies 3 "))
                .unwrap();
        }
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "agents did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let killed_at = Instant::now();
    Command::new("kill")
        .args(["-9", &victim.0.to_string()])
        .status()
        .unwrap();
    let out = wait_bounded(child, Duration::from_secs(30));
    let took = killed_at.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("body 3"), "stderr does not name body 3: {err}");
    assert!(took < Duration::from_secs(6), "took {took:?} to stop");
    let s = summary(&d);
    let reason = s["aborted"].as_str().expect("aborted reason");
    assert!(reason.contains("body 3"), "{reason}");
    assert!(s["steps"].as_u64().unwrap() > 0);
    assert_mcap_readable(&d.join("run.mcap"));
    // Every agent was reaped.
    assert!(agents_of(parent).is_empty());
    let _ = std::fs::remove_dir_all(&d);
}

/// A process hosting several bodies SIGKILLed mid-run: the abort names
/// every body it hosted (not only the first liveliness token to go), in
/// the summary, on stderr and in agents.json, within `--timeout` + 1 s.
#[test]
fn a_killed_process_is_reported_with_all_its_bodies() {
    agent_exists();
    let d = tmp("killmany");
    let child = Command::new(VISYNC)
        .args(["spawn", "models/ch4_pose.toml", "--processes", "2"])
        .args(["--realtime", "--timeout", "3", "--out", d.to_str().unwrap()])
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let parent = child.id();
    let t = Instant::now();
    let (pid, bodies) = loop {
        let a = agents_of(parent);
        if a.len() == 2 && d.join("run.mcap").exists() && t.elapsed() > Duration::from_secs(1) {
            // `--bodies 1,2,3`: the process with the most bodies.
            let with_ids = a.into_iter().map(|(pid, cmd)| {
                let list = cmd.split("--bodies ").nth(1).unwrap();
                let ids: Vec<String> = list
                    .split(' ')
                    .next()
                    .unwrap()
                    .split(',')
                    .map(String::from)
                    .collect();
                (pid, ids)
            });
            break with_ids.max_by_key(|(_, ids)| ids.len()).unwrap();
        }
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "agents did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(bodies.len() >= 2, "{bodies:?}");
    let killed_at = Instant::now();
    signal(pid, "-9");
    let out = wait_bounded(child, Duration::from_secs(30));
    let took = killed_at.elapsed();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let named = format!("bodies {}", bodies.join(", "));
    let s = summary(&d);
    let reason = s["aborted"].as_str().expect("aborted reason");
    assert!(reason.contains(&named), "{reason} does not name {named}");
    assert!(err.contains(&named), "{err}");
    let a: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("agents.json")).unwrap()).unwrap();
    let lost: Vec<String> = a["lost_bodies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b.to_string())
        .collect();
    assert_eq!(lost, bodies, "agents.json lost_bodies");
    assert!(took < Duration::from_secs(4), "took {took:?} to stop");
    assert!(agents_of(parent).is_empty());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn wildcard_subscriber_sees_camera_keys_exactly_on_the_visibility_edges() {
    use std::collections::BTreeSet;
    use visync_agents::protocol::{encode, CameraFrame, StepTelemetry, Telemetry, WireFrame};
    agent_exists();
    let d = tmp("monitor");
    let scenario = short_ch4(&d, 2.0);
    let port = visync_agents::net::free_loopback_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let rt = tokio::runtime::Runtime::new().unwrap();
    let keys = rt.block_on(async {
        let cfg =
            visync_agents::net::peer_config(None, &[], std::slice::from_ref(&endpoint)).unwrap();
        let session = zenoh::open(cfg).await.unwrap();
        let sub = session.declare_subscriber("visync/**").await.unwrap();
        let child = Command::new(VISYNC)
            .args([
                "spawn",
                scenario.to_str().unwrap(),
                "--processes",
                "5",
                "--run-id",
                "mon",
                "--listen",
                &endpoint,
                // A plain peer: the secure default would refuse it
                // (tests/secure.rs watches a secure run with the monitor).
                "--insecure",
                // Paced (2 s of wall clock): the bodies are still running
                // when the injected frames arrive. Unpaced, a fast machine
                // finished the run before they reached body 2, which then
                // counted nothing.
                "--realtime",
                "--out",
                d.join("out").to_str().unwrap(),
            ])
            .current_dir(root())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut keys = BTreeSet::new();
        // Injected a few times, spread over the run: the first puts can race
        // the routes to body 2 (the monitor's direct link to it comes by
        // gossip), and telemetry arrives so often that 20 puts in a row took
        // under 0.1 s and all missed that link on a loaded machine.
        let mut injected = 0;
        let mut last_injection: Option<Instant> = None;
        let t = Instant::now();
        let mut child = Some(child);
        let mut out = None;
        while t.elapsed() < Duration::from_secs(60) {
            match tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await {
                Ok(Ok(s)) => {
                    let k = s.key_expr().as_str().to_string();
                    let due =
                        last_injection.is_none_or(|t| t.elapsed() >= Duration::from_millis(50));
                    if injected < 30 && due && k.contains("/telemetry/") {
                        last_injection = Some(Instant::now());
                        // Frames a body must reject: 2 does not see 5; a wrong version.
                        let bogus = CameraFrame {
                            observer: 2,
                            target: 5,
                            frame: WireFrame::Invalid,
                        };
                        session
                            .put("visync/mon/camera/2/5", encode("mon", 1, &bogus))
                            .await
                            .unwrap();
                        let mut old = encode("mon", 1, &bogus);
                        old[0] = 0;
                        session.put("visync/mon/camera/2/1", old).await.unwrap();
                        // A telemetry batch on body 1's key with a record of
                        // body 2 (another body's) and body 1's record of a
                        // step beyond the run, twice: each record is judged
                        // on its own, none costs the genuine messages.
                        let rec = |body| Telemetry {
                            body,
                            pose: [0.0; 12],
                            command_finite: true,
                            edges: vec![],
                        };
                        let far = 1_000_000;
                        let batch = vec![
                            StepTelemetry {
                                step: 3,
                                bodies: vec![rec(2)],
                            },
                            StepTelemetry {
                                step: far,
                                bodies: vec![rec(1)],
                            },
                            StepTelemetry {
                                step: far,
                                bodies: vec![rec(1)],
                            },
                        ];
                        session
                            .put("visync/mon/telemetry/1", encode("mon", 3, &batch))
                            .await
                            .unwrap();
                        injected += 1;
                    }
                    keys.insert(k);
                }
                Ok(Err(_)) => break,
                Err(_) => {}
            }
            if let Some(c) = child.as_mut() {
                if c.try_wait().unwrap().is_some() {
                    out = Some(child.take().unwrap().wait_with_output().unwrap());
                    break;
                }
            }
        }
        if let Some(mut c) = child {
            let _ = c.kill();
            panic!("spawn did not finish");
        }
        let out = out.unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        keys
    });
    // Our own injected keys are excluded by name.
    let camera: BTreeSet<&str> = keys
        .iter()
        .filter_map(|k| k.strip_prefix("visync/mon/camera/"))
        .filter(|k| *k != "2/5")
        .collect();
    // ch4: 2 sees 1, 3 sees 2, 4 sees 2, 5 sees 3.
    assert_eq!(camera, BTreeSet::from(["2/1", "3/2", "4/2", "5/3"]));
    let world: BTreeSet<&str> = keys
        .iter()
        .filter_map(|k| k.strip_prefix("visync/mon/world/"))
        .collect();
    // Only observers send their pose (to the bodies they see); the leader 1
    // and body 4, 5 ... : 4 and 5 see someone, 1 sees nobody.
    assert_eq!(world, BTreeSet::from(["2", "3", "4", "5"]));
    let telemetry: BTreeSet<&str> = keys
        .iter()
        .filter_map(|k| k.strip_prefix("visync/mon/telemetry/"))
        .collect();
    assert_eq!(telemetry, BTreeSet::from(["1", "2", "3", "4", "5"]));
    // The bogus frames were rejected and counted by body 2.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/agents.json")).unwrap()).unwrap();
    let c = &report["counters"]["2"];
    assert!(c["unexpected_key"].as_u64().unwrap() >= 1, "{c}");
    assert!(c["malformed"].as_u64().unwrap() >= 1, "{c}");
    // The forged telemetry records, by cause, on their key; nothing else on
    // it (the genuine batches were all taken: the run completed).
    let dropped = report["coordinator"]["dropped"].as_array().unwrap();
    let on_1 = |cause: &str| {
        dropped
            .iter()
            .filter(|x| x["key"] == "telemetry/1" && x["cause"] == cause)
            .map(|x| x["count"].as_u64().unwrap())
            .sum::<u64>()
    };
    let forged = on_1("unexpected_key");
    assert!(forged >= 1, "{dropped:?}");
    assert_eq!(on_1("future_step"), 2 * forged, "{dropped:?}");
    let all_on_1: u64 = dropped
        .iter()
        .filter(|x| x["key"] == "telemetry/1")
        .map(|x| x["count"].as_u64().unwrap())
        .sum();
    assert_eq!(all_on_1, 3 * forged, "{dropped:?}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn bad_event_scripts_and_partitions_are_rejected_naming_the_value() {
    let d = tmp("bad_events");
    let scen = short_ch4(&d, 0.01);
    let ev = d.join("events.json");
    let s = d.join("out");
    for (script, partition, want) in [
        (
            r#"[{"step": 3, "action": {"edge_dropped": {"edge": 9, "dropped": true}}}]"#,
            None,
            "edge = 9: the scenario has 4 edges",
        ),
        (
            r#"[{"step": 10, "action": {"pixel_std": 0.1}}]"#,
            None,
            "step = 10: not before the end of the run (10 steps)",
        ),
        (
            r#"[{"step": 1, "action": {"pixel_std": -1.0}}]"#,
            None,
            "pixel_std = -1e0: must be finite, in [0, 1e6]",
        ),
        (
            r#"[{"step": 1, "action": {"teleport": 1}}]"#,
            None,
            "not an event script",
        ),
        ("[]", Some("1,2;3,4"), "body 5 is in no group"),
        ("[]", Some("1,2;2,3,4,5"), "body 2 is in two groups"),
        ("[]", Some("1,2,3,4,5,6"), "`6` is not a body id"),
    ] {
        std::fs::write(&ev, script).unwrap();
        let mut args = vec![
            "spawn",
            scen.to_str().unwrap(),
            "--events",
            ev.to_str().unwrap(),
            "--out",
            s.to_str().unwrap(),
        ];
        if let Some(p) = partition {
            args.extend(["--partition", p]);
        }
        let out = visync(&args, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{script}");
        assert!(err.contains(want), "{script}: {err}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn an_event_script_changes_the_run_and_a_partition_is_honoured() {
    agent_exists();
    let d = tmp("events");
    let scen = short_ch4(&d, 0.05);
    let ev = d.join("events.json");
    std::fs::write(
        &ev,
        r#"[{"step": 10, "action": {"edge_dropped": {"edge": 0, "dropped": true}}},
            {"step": 20, "action": {"leader_velocity": [0, 0, 0, 0, 0, 0.5]}},
            {"step": 30, "action": {"leader_velocity": null}}]"#,
    )
    .unwrap();
    let (a, b) = (d.join("plain"), d.join("events"));
    for (out, extra) in [(&a, None), (&b, Some(&ev))] {
        let mut args = vec![
            "spawn",
            scen.to_str().unwrap(),
            "--partition",
            "1,5;2,3,4",
            "--out",
            out.to_str().unwrap(),
        ];
        if let Some(e) = extra {
            args.extend(["--events", e.to_str().unwrap()]);
        }
        let o = visync(&args, Duration::from_secs(60));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (sa, sb) = (summary(&a), summary(&b));
    assert_ne!(sa["final_state_sha256"], sb["final_state_sha256"]);
    // Edge 0 (2 sees 1) dropped from step 10 on: steps 10..49 of 50 unmeasured.
    assert_eq!(unmeasured(&sb), [40, 0, 0, 0]);
    assert_eq!(unmeasured(&sa), [0, 0, 0, 0]);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("agents.json")).unwrap()).unwrap();
    assert_eq!(report["processes"], serde_json::json!([[1, 5], [2, 3, 4]]));
    let _ = std::fs::remove_dir_all(&d);
}
