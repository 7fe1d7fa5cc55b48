//! Attacks on a running `visync spawn` (mutual TLS and the access control
//! generated from the visibility graph; `--insecure` for the availability
//! test). Needs `visync-agent` next to `visync`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};
use visync_agents::protocol::{
    encode, AgentToCoordinator, BodyDone, CameraFrame, CoordinatorToAgent, Counters, WireFrame,
};

mod common;
mod relay;
use common::{agent_exists, json, root, short_ch4, tmp, visync, VISYNC};

/// The two tests that bound how long a faulted run takes run alone: the
/// other tests of this file start six processes each, and a starved run
/// cannot keep its realtime pace after the fault (the bound assumes it can).
static LOAD: std::sync::RwLock<()> = std::sync::RwLock::new(());

fn alone() -> std::sync::RwLockWriteGuard<'static, ()> {
    LOAD.write()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn shared() -> std::sync::RwLockReadGuard<'static, ()> {
    LOAD.read()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// `final_state_sha256` of `visync run`.
fn run_digest(scenario: &Path, dir: &Path) -> serde_json::Value {
    let r = dir.join("run");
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
    json(&r.join("summary.json"))["final_state_sha256"].clone()
}

/// `visync spawn scenario --processes 5 --realtime --listen EP --run-id RUN ...`.
fn spawn(scenario: &Path, out: &Path, endpoint: &str, run: &str, extra: &[&str]) -> Child {
    Command::new(VISYNC)
        .args(["spawn", scenario.to_str().unwrap(), "--processes", "5"])
        .args(["--realtime", "--listen", endpoint, "--run-id", run])
        .args(["--out", out.to_str().unwrap()])
        .args(extra)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn free_port() -> u16 {
    visync_agents::net::free_loopback_port().unwrap()
}

/// Wait until something accepts TCP connections on the port (the
/// coordinator's listener), bounded.
fn wait_listening(port: u16) {
    let t = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "nobody listens on {port}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Finished child's output; kill it after `limit`.
fn finish(c: Option<Child>) -> Output {
    common::wait_bounded(c.expect("child"), Duration::from_secs(60))
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A subscriber to samples from other sessions only (not our own puts).
async fn remote_sub(s: &zenoh::Session, key: &str) -> Sub {
    s.declare_subscriber(key.to_string())
        .allowed_origin(zenoh::sample::Locality::Remote)
        .await
        .unwrap()
}

/// While `child` runs (at most 60 s): every 10 ms put what `attack` returns
/// (key, payload) on every session, and collect the keys of every sample
/// the subscribers receive. Returns those keys (per subscriber) and the output.
async fn attack_during(
    mut child: Child,
    subs: &[&Sub],
    sessions: &[&zenoh::Session],
    mut attack: impl FnMut() -> Vec<(String, Vec<u8>)>,
) -> (Vec<Vec<String>>, Output) {
    let mut keys = vec![vec![]; subs.len()];
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(60) {
        for (k, b) in attack() {
            for s in sessions {
                let _ = s.put(k.clone(), b.clone()).await;
            }
        }
        for (n, sub) in subs.iter().enumerate() {
            while let Ok(Some(s)) = sub.try_recv() {
                keys[n].push(s.key_expr().as_str().to_string());
            }
        }
        if child.try_wait().unwrap().is_some() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    (keys, finish(Some(child)))
}

/// A Zenoh config of a TLS peer with a certificate of its own CA (not the run's).
fn foreign_tls_config(dir: &Path, endpoint: &str) -> zenoh::Config {
    let key = rcgen::KeyPair::generate().unwrap();
    let mut p = rcgen::CertificateParams::new(vec!["localhost".to_string()]).unwrap();
    // The coordinator's name: a self-signed impostor.
    p.distinguished_name
        .push(rcgen::DnType::CommonName, "coordinator");
    let cert = p.self_signed(&key).unwrap();
    let (c, k) = (dir.join("impostor.pem"), dir.join("impostor.key"));
    std::fs::write(&c, cert.pem()).unwrap();
    std::fs::write(&k, key.serialize_pem()).unwrap();
    let conf = serde_json::json!({
        "mode": "peer",
        "connect": {"endpoints": [endpoint]},
        "listen": {"endpoints": ["tls/127.0.0.1:0"]},
        "scouting": {"multicast": {"enabled": false}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": c, "listen_certificate": c, "listen_private_key": k,
            "connect_certificate": c, "connect_private_key": k, "enable_mtls": true,
            "verify_name_on_connect": false,
        }}},
    });
    zenoh::Config::from_json5(&conf.to_string()).unwrap()
}

/// Every key of run `run` a forger would try (ch4: bodies 1..5).
fn every_key(run: &str) -> Vec<String> {
    let mut k = vec![];
    for i in 1..=5 {
        k.push(format!("visync/{run}/world/{i}"));
        k.push(format!("visync/{run}/telemetry/{i}"));
        k.push(format!("visync/{run}/ctl/report/{i}"));
        for j in 1..=5 {
            k.push(format!("visync/{run}/camera/{i}/{j}"));
        }
    }
    for p in 0..5 {
        k.push(format!("visync/{run}/telemetry/batch/{p}"));
        k.push(format!("visync/{run}/ctl/done/{p}"));
        k.push(format!("visync/{run}/ctl/ping/{p}"));
        k.push(format!("visync/{run}/ctl/pong/{p}"));
    }
    for c in ["start", "stop", "event", "resume", "resend"] {
        k.push(format!("visync/{run}/ctl/{c}"));
    }
    k
}

#[test]
fn an_unauthenticated_peer_receives_nothing_and_changes_nothing() {
    let _shared = shared();
    agent_exists();
    let d = tmp("outsider");
    let scenario = short_ch4(&d, 1.5);
    let digest = run_digest(&scenario, &d);
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let child = spawn(&scenario, &d.join("spawn"), &endpoint, "outsider", &[]);
    wait_listening(port);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (seen, out, puts) = rt.block_on(async {
        // A plain TCP peer on the TLS port, and a TLS peer whose
        // certificate the run's CA did not sign.
        let plain =
            visync_agents::net::peer_config(None, &[], &[format!("tcp/127.0.0.1:{port}")]).unwrap();
        let plain = zenoh::open(plain).await.unwrap();
        let foreign = zenoh::open(foreign_tls_config(&d, &endpoint))
            .await
            .unwrap();
        let sub_plain = remote_sub(&plain, "visync/**").await;
        let sub_foreign = remote_sub(&foreign, "visync/**").await;
        let keys = every_key("outsider");
        // A well-formed stop on every key (an abort if it landed on ctl/stop).
        let stop = encode(
            "outsider",
            0,
            &CoordinatorToAgent::Stop {
                reason: "forged".into(),
            },
        );
        let mut puts = 0u64;
        let (seen, out) = attack_during(
            child,
            &[&sub_plain, &sub_foreign],
            &[&plain, &foreign],
            || {
                puts += 2 * keys.len() as u64;
                keys.iter().map(|k| (k.clone(), stop.clone())).collect()
            },
        )
        .await;
        (seen.concat(), out, puts)
    });
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(puts > 0);
    assert!(seen.is_empty(), "an outsider received {seen:?}");
    let s = json(&d.join("spawn/summary.json"));
    assert_eq!(s["final_state_sha256"], digest);
    let a = json(&d.join("spawn/agents.json"));
    assert_eq!(a["insecure"], false);
    let _ = std::fs::remove_dir_all(&d);
}

/// The process hosting `body` in `visync acl ... --processes 5`.
fn principal_of(scenario: &Path, run: &str, body: u64) -> String {
    let out = visync(
        &[
            "acl",
            scenario.to_str().unwrap(),
            "--processes",
            "5",
            "--run-id",
            run,
        ],
        Duration::from_secs(30),
    );
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let p = v["principals"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["bodies"].as_array().unwrap().contains(&body.into()))
        .unwrap();
    p["name"].as_str().unwrap().to_string()
}

/// An insider: a peer with the certificate of body 4's process (4 sees 2),
/// without the access control in its own configuration.
#[test]
fn an_agent_certificate_opens_only_its_own_keys() {
    let _shared = shared();
    agent_exists();
    let d = tmp("insider");
    let scenario = short_ch4(&d, 1.5);
    let digest = run_digest(&scenario, &d);
    let name = principal_of(&scenario, "insider", 4);
    let p: u32 = name.trim_start_matches("agent-p").parse().unwrap();
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let out_dir = d.join("spawn");
    let child = spawn(&scenario, &out_dir, &endpoint, "insider", &[]);
    wait_listening(port);
    let mut conf = json(&out_dir.join(format!("credentials/{name}.json5")));
    conf.as_object_mut().unwrap().remove("access_control");
    let rt = tokio::runtime::Runtime::new().unwrap();
    let (seen, out) = rt.block_on(async {
        let s = zenoh::open(zenoh::Config::from_json5(&conf.to_string()).unwrap())
            .await
            .unwrap();
        // Its own input (allowed: proves the link works), another edge's
        // image, and everything.
        let own = remote_sub(&s, "visync/insider/camera/4/2").await;
        let other = remote_sub(&s, "visync/insider/camera/2/1").await;
        let all = remote_sub(&s, "visync/**").await;
        // Forgeries that change the run if they land: 3's image of 2 for
        // the coming steps (invalid: 3 would coast), a stop.
        let mut k = 0u64;
        let frame = CameraFrame {
            observer: 3,
            target: 2,
            frame: WireFrame::Invalid,
        };
        let stop = CoordinatorToAgent::Stop {
            reason: "forged".into(),
        };
        // On its own process's key (allowed), the end of a body it does
        // not host, with counters of its making.
        let done_key = format!("visync/insider/ctl/done/{p}");
        let forged_done = AgentToCoordinator::Done {
            bodies: vec![BodyDone {
                body: 2,
                counters: Counters {
                    resends: 777,
                    ..Counters::default()
                },
            }],
        };
        let (seen, out) = attack_during(child, &[&own, &other, &all], &[&s], || {
            k += 1;
            let mut v: Vec<(String, Vec<u8>)> = (k..k + 20)
                .map(|step| {
                    let b = encode("insider", step, &frame);
                    ("visync/insider/camera/3/2".to_string(), b)
                })
                .collect();
            v.push((
                "visync/insider/ctl/stop".into(),
                encode("insider", 0, &stop),
            ));
            v.push((done_key.clone(), encode("insider", 0, &forged_done)));
            v
        })
        .await;
        (seen, out)
    });
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!seen[0].is_empty(), "the insider's own input never arrived");
    assert!(seen[1].is_empty(), "the insider read camera/2/1");
    // What reaches it at all is body 4's input and the coordinator's
    // commands (the `visync/**` declaration itself is refused; the
    // samples it sees are those of the exact-key subscriber above).
    for k in &seen[2] {
        assert!(
            k == "visync/insider/camera/4/2" || k.starts_with("visync/insider/ctl/"),
            "the insider received {k}"
        );
    }
    let s = json(&out_dir.join("summary.json"));
    assert_eq!(s["final_state_sha256"], digest);
    assert_eq!(s["aborted"], serde_json::Value::Null);
    // Body 2's counters are its own process's, and the forgery is counted
    // on the key it came on.
    let a = json(&out_dir.join("agents.json"));
    assert_ne!(
        a["counters"]["2"]["resends"], 777,
        "the forged end was taken"
    );
    let dropped = a["coordinator"]["dropped"].as_array().unwrap();
    assert!(
        dropped.iter().any(|d| d["key"] == format!("ctl/done/{p}")
            && d["cause"] == "unexpected_key"
            && d["count"].as_u64().unwrap() > 0),
        "the forged end was not counted: {dropped:?}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// `--monitor-config`: a read-only observer that any Zenoh client loads.
#[test]
fn the_monitor_config_sees_exactly_the_visibility_edges() {
    let _shared = shared();
    agent_exists();
    let d = tmp("monitor");
    let scenario = short_ch4(&d, 1.5);
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let m = d.join("monitor.json5");
    let m_arg = m.to_str().unwrap().to_string();
    let child = spawn(
        &scenario,
        &d.join("spawn"),
        &endpoint,
        "mon",
        &["--monitor-config", &m_arg],
    );
    wait_listening(port);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let t = Instant::now();
    while !m.exists() {
        assert!(t.elapsed() < Duration::from_secs(30), "no monitor config");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (keys, out) = rt.block_on(async {
        let s = zenoh::open(zenoh::Config::from_file(&m).unwrap())
            .await
            .unwrap();
        let sub = remote_sub(&s, "visync/mon/**").await;
        let stop = encode(
            "mon",
            0,
            &CoordinatorToAgent::Stop {
                reason: "monitor".into(),
            },
        );
        // Read-only: its puts reach nobody (the run must finish).
        let (keys, out) = attack_during(child, &[&sub], &[&s], || {
            vec![("visync/mon/ctl/stop".into(), stop.clone())]
        })
        .await;
        (keys.concat(), out)
    });
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let set: BTreeSet<&str> = keys.iter().map(String::as_str).collect();
    let under = |p: &str| -> BTreeSet<&str> {
        set.iter()
            .filter_map(|k| k.strip_prefix(p))
            .collect::<BTreeSet<_>>()
    };
    assert_eq!(
        under("visync/mon/camera/"),
        BTreeSet::from(["2/1", "3/2", "4/2", "5/3"])
    );
    assert_eq!(
        under("visync/mon/world/"),
        BTreeSet::from(["2", "3", "4", "5"])
    );
    assert_eq!(
        under("visync/mon/telemetry/"),
        BTreeSet::from(["1", "2", "3", "4", "5"])
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// With `--insecure` garbage reaches everyone: it must be dropped and
/// counted where it lands, never abort the run or change it.
#[test]
fn garbage_on_every_key_is_counted_and_changes_nothing() {
    let _shared = shared();
    agent_exists();
    let d = tmp("garbage");
    let scenario = short_ch4(&d, 1.5);
    let digest = run_digest(&scenario, &d);
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let out_dir = d.join("spawn");
    let child = spawn(&scenario, &out_dir, &endpoint, "junk", &["--insecure"]);
    wait_listening(port);
    let rt = tokio::runtime::Runtime::new().unwrap();
    let keys = every_key("junk");
    let (sent, out) = rt.block_on(async {
        let cfg = visync_agents::net::peer_config(
            None,
            &["tcp/127.0.0.1:0".to_string()],
            std::slice::from_ref(&endpoint),
        )
        .unwrap();
        let s = zenoh::open(cfg).await.unwrap();
        // An overlong varint, a bare version byte, 9 bytes of noise.
        let junk: [&[u8]; 3] = [&[0xff; 4], &[3], b"\x03\x04junkjunk"];
        let mut sent: BTreeMap<String, u64> = BTreeMap::new();
        let (_, out) = attack_during(child, &[], &[&s], || {
            let mut v = vec![];
            for k in &keys {
                for j in junk {
                    v.push((k.clone(), j.to_vec()));
                    *sent.entry(k.clone()).or_default() += 1;
                }
            }
            v
        })
        .await;
        (sent, out)
    });
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("--insecure"), "no warning: {stderr}");
    let s = json(&out_dir.join("summary.json"));
    assert_eq!(s["final_state_sha256"], digest);
    let a = json(&out_dir.join("agents.json"));
    assert_eq!(a["insecure"], true);
    // Every counted drop is on an attacked key, as malformed; the genuine
    // re-sent copies (duplicates) are the only other cause.
    let mut malformed: BTreeMap<String, u64> = BTreeMap::new();
    let mut reports = vec![a["coordinator"].clone()];
    reports.extend(a["counters"].as_object().unwrap().values().cloned());
    for c in &reports {
        let mut total = 0;
        for e in c["dropped"].as_array().unwrap() {
            let (key, cause, n) = (
                e["key"].as_str().unwrap(),
                e["cause"].as_str().unwrap(),
                e["count"].as_u64().unwrap(),
            );
            total += n;
            match cause {
                "malformed" => *malformed.entry(format!("visync/junk/{key}")).or_default() += n,
                "duplicate" => {}
                other => panic!("{key}: a genuine message blamed as {other}: {c}"),
            }
        }
        // The per-key list accounts for every counted drop.
        let counted: u64 = [
            "unexpected_key",
            "stale_step",
            "future_step",
            "malformed",
            "duplicates",
        ]
        .iter()
        .map(|f| c[f].as_u64().unwrap())
        .sum();
        assert_eq!(total, counted, "{c}");
    }
    // Each key a process subscribes to got garbage and counted it, never
    // more than was sent times its (at most 5) receivers.
    for (k, n) in &malformed {
        let s = sent.get(k).unwrap_or_else(|| panic!("{k}: not attacked"));
        assert!(*n <= 5 * s, "{k}: {n} counted, {s} sent");
    }
    let expect = |k: &str| {
        assert!(
            malformed.contains_key(&format!("visync/junk/{k}")),
            "{k} not counted: {malformed:?}"
        )
    };
    for k in [
        "telemetry/1",
        "ctl/report/3",
        "ctl/done/2",
        "ctl/stop",
        "ctl/start",
        "camera/2/1",
        "world/2",
    ] {
        expect(k);
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// A child process killed when the test ends, passed or failed.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The body blocks of the processes `visync acl` names (agent-p0, ...).
fn hand_layout(scenario: &Path, run: &str) -> Vec<(String, Vec<u64>)> {
    let out = visync(
        &[
            "acl",
            scenario.to_str().unwrap(),
            "--processes",
            "0",
            "--run-id",
            run,
        ],
        Duration::from_secs(30),
    );
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["principals"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["name"].as_str().unwrap().starts_with("agent-p"))
        .map(|p| {
            let ids = p["bodies"].as_array().unwrap();
            let ids = ids.iter().map(|b| b.as_u64().unwrap()).collect();
            (p["name"].as_str().unwrap().to_string(), ids)
        })
        .collect()
}

/// The README recipe across machines, on loopback: `visync spawn
/// --processes 0 --router EP` writes the router's configuration (TLS and
/// the access control) and one per agent process; the router (`visync
/// router`, loading that file as `zenohd -c` does) and the agents started
/// by hand then run the scenario bit-identical to `visync run`. Every session is a client of the router, so the router alone
/// enforces the rules: a client holding body 4's certificate gets its own
/// input but not another edge's image, and its forged image and stop
/// change nothing.
#[test]
fn agents_by_hand_through_a_tls_router_enforcing_the_rules() {
    let _shared = shared();
    agent_exists();
    let d = tmp("router");
    let scenario = short_ch4(&d, 1.0);
    let digest = run_digest(&scenario, &d);
    let run = "viarouter";
    let layout = hand_layout(&scenario, run);
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let (cred, out_dir) = (d.join("cred"), d.join("spawn"));
    let coordinator = Command::new(VISYNC)
        .args(["spawn", scenario.to_str().unwrap(), "--processes", "0"])
        .args(["--router", &endpoint, "--run-id", run])
        .args(["--credentials", cred.to_str().unwrap()])
        .args(["--out", out_dir.to_str().unwrap()])
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let router_conf = cred.join("router.json5");
    let t = Instant::now();
    while !(router_conf.exists() && cred.join("monitor.json5").exists()) {
        assert!(t.elapsed() < Duration::from_secs(30), "no router.json5");
        std::thread::sleep(Duration::from_millis(20));
    }
    // The router as its own process: `visync router router.json5`, or a
    // stock `zenohd -c router.json5` when VISYNC_ZENOHD names one
    // (scripts/install-zenohd puts it in .tools/bin).
    let mut cmd = match std::env::var_os("VISYNC_ZENOHD") {
        Some(z) => {
            let mut c = Command::new(z);
            c.arg("-c");
            c
        }
        None => {
            let mut c = Command::new(VISYNC);
            c.arg("router");
            c
        }
    };
    let mut router = KillOnDrop(
        cmd.arg(&router_conf)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let rt = tokio::runtime::Runtime::new().unwrap();
    let agent = Path::new(VISYNC).with_file_name("visync-agent");
    let agents: Vec<Child> = layout
        .iter()
        .enumerate()
        .map(|(p, (name, ids))| {
            let ids: Vec<String> = ids.iter().map(u64::to_string).collect();
            Command::new(&agent)
                .args(["--scenario", scenario.to_str().unwrap(), "--run", run])
                .args(["--process", &p.to_string(), "--bodies", &ids.join(",")])
                .arg("--zenoh-config")
                .arg(cred.join(format!("{name}.json5")))
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let insider = &layout.iter().find(|(_, ids)| ids == &[4]).unwrap().0;
    let conf = cred.join(format!("{insider}.json5"));
    let (seen, out) = rt.block_on(async {
        let s = zenoh::open(zenoh::Config::from_file(&conf).unwrap())
            .await
            .unwrap();
        let own = remote_sub(&s, "visync/viarouter/camera/4/2").await;
        let other = remote_sub(&s, "visync/viarouter/camera/2/1").await;
        let frame = CameraFrame {
            observer: 3,
            target: 2,
            frame: WireFrame::Invalid,
        };
        let stop = CoordinatorToAgent::Stop {
            reason: "forged".into(),
        };
        let mut k = 0u64;
        attack_during(coordinator, &[&own, &other], &[&s], || {
            k += 1;
            let mut v: Vec<(String, Vec<u8>)> = (k..k + 20)
                .map(|step| {
                    let b = encode(run, step, &frame);
                    ("visync/viarouter/camera/3/2".to_string(), b)
                })
                .collect();
            v.push(("visync/viarouter/ctl/stop".into(), encode(run, 0, &stop)));
            v
        })
        .await
    });
    for a in agents {
        let o = common::wait_bounded(a, Duration::from_secs(20));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!seen[0].is_empty(), "the insider's own input never arrived");
    assert!(
        seen[1].is_empty(),
        "the router let camera/2/1 out to body 4"
    );
    let s = json(&out_dir.join("summary.json"));
    assert_eq!(s["final_state_sha256"], digest);
    assert_eq!(s["aborted"], serde_json::Value::Null);
    // The router's configuration is what `zenohd -c` loads: TLS only,
    // the rules enforced with everything else denied.
    let rc = json(&router_conf);
    assert_eq!(rc["mode"], "router");
    assert_eq!(rc["access_control"]["default_permission"], "deny");
    assert_eq!(rc["transport"]["link"]["protocols"][0], "tls");
    assert!(router.0.try_wait().unwrap().is_none(), "the router exited");
    drop(router);
    let _ = std::fs::remove_dir_all(&d);
}

/// A run through `visync router` with agents started by hand, one per
/// process of the default layout, each agent's link to the router through
/// a relay injecting `faults` (none: direct).
struct HandRun {
    coordinator: Child,
    router: KillOnDrop,
    agents: Vec<Child>,
    out: PathBuf,
    /// Accepts the agents' connections while the run lasts.
    relay: Option<relay::Relay>,
    /// Accepts the coordinator's connection, if asked ([`hand_run_via`]).
    coordinator_relay: Option<relay::Relay>,
    /// The router's configuration (to start it again).
    router_conf: PathBuf,
}

fn hand_run(
    d: &Path,
    run: &str,
    scenario: &Path,
    extra: &[&str],
    faults: Option<relay::Faults>,
) -> HandRun {
    hand_run_via(d, run, scenario, extra, faults, false)
}

/// [`hand_run`], and with `coordinator_relay` the coordinator's own link
/// through a relay too (no faults until asked).
fn hand_run_via(
    d: &Path,
    run: &str,
    scenario: &Path,
    extra: &[&str],
    faults: Option<relay::Faults>,
    coordinator_relay: bool,
) -> HandRun {
    let layout = hand_layout(scenario, run);
    let port = free_port();
    // The router listens on `port`; the coordinator connects to `endpoint`
    // (a relay in front of the router if asked).
    let coordinator_relay = coordinator_relay
        .then(|| relay::start(([127, 0, 0, 1], port).into(), relay::Faults::default()));
    let endpoint = format!(
        "tls/127.0.0.1:{}",
        coordinator_relay.as_ref().map_or(port, |r| r.port)
    );
    let direct = format!("tls/127.0.0.1:{port}");
    let (cred, out) = (
        d.join(format!("cred-{run}")),
        d.join(format!("spawn-{run}")),
    );
    let coordinator = Command::new(VISYNC)
        .args(["spawn", scenario.to_str().unwrap(), "--processes", "0"])
        .args(["--router", &endpoint, "--run-id", run])
        .args(["--credentials", cred.to_str().unwrap()])
        .args(["--out", out.to_str().unwrap()])
        .args(extra)
        .current_dir(root())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !cred.join("monitor.json5").exists() {
        assert!(t.elapsed() < Duration::from_secs(30), "no configurations");
        std::thread::sleep(Duration::from_millis(20));
    }
    let router_conf = cred.join("router.json5");
    if coordinator_relay.is_some() {
        let mut c = json(&router_conf);
        c["listen"]["endpoints"] = serde_json::json!([direct]);
        std::fs::write(&router_conf, c.to_string()).unwrap();
    }
    let router = start_router(&router_conf);
    let relay = faults.map(|f| relay::start(([127, 0, 0, 1], port).into(), f));
    let agent = Path::new(VISYNC).with_file_name("visync-agent");
    let agents = layout
        .iter()
        .enumerate()
        .map(|(p, (name, ids))| {
            let f = cred.join(format!("{name}.json5"));
            // The agent's configuration, connecting through its relay or
            // to the router itself.
            let to = relay
                .as_ref()
                .map(|r| format!("tls/127.0.0.1:{}", r.port))
                .or(coordinator_relay.is_some().then(|| direct.clone()));
            if let Some(to) = to {
                let mut c = json(&f);
                c["connect"]["endpoints"] = serde_json::json!([to]);
                std::fs::write(&f, c.to_string()).unwrap();
            }
            let ids: Vec<String> = ids.iter().map(u64::to_string).collect();
            Command::new(&agent)
                .args(["--scenario", scenario.to_str().unwrap(), "--run", run])
                .args(["--process", &p.to_string(), "--bodies", &ids.join(",")])
                .arg("--zenoh-config")
                .arg(&f)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    HandRun {
        coordinator,
        router,
        agents,
        out,
        relay,
        coordinator_relay,
        router_conf,
    }
}

/// `visync router FILE` as its own process, its stderr appended to
/// [`router_log`] (a run that fails shows it: a router that could not
/// listen, or started late).
fn start_router(conf: &Path) -> KillOnDrop {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(router_log(conf))
        .unwrap();
    KillOnDrop(
        Command::new(VISYNC)
            .arg("router")
            .arg(conf)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap(),
    )
}

/// Where [`start_router`] keeps the router's stderr.
fn router_log(conf: &Path) -> PathBuf {
    conf.with_extension("stderr")
}

impl HandRun {
    /// Wait for everyone (bounded); the run's summary and agents.json.
    fn finish(self) -> (serde_json::Value, serde_json::Value) {
        let out = common::wait_bounded(self.coordinator, Duration::from_secs(90));
        let agents: Vec<Output> = self
            .agents
            .into_iter()
            .map(|a| common::wait_bounded(a, Duration::from_secs(20)))
            .collect();
        // The router's own words, for a failure below.
        let router = || std::fs::read_to_string(router_log(&self.router_conf)).unwrap_or_default();
        assert!(
            out.status.success(),
            "{}\nthe router's stderr:\n{}",
            String::from_utf8_lossy(&out.stderr),
            router()
        );
        for o in agents {
            assert!(
                o.status.success(),
                "{}\nthe router's stderr:\n{}",
                String::from_utf8_lossy(&o.stderr),
                router()
            );
        }
        drop(self.router);
        (
            json(&self.out.join("summary.json")),
            json(&self.out.join("agents.json")),
        )
    }
}

/// Issue 11's network faults, first part: a one-way delay of 0.1, 1 and
/// 5 ms on every agent's link to the router (a relay in front of it) leaves
/// the run bit-identical to `visync run`: the lockstep waits, it never
/// guesses (design.md §5). And the lockstep bound holds: body 2's step k
/// needs 1's image of 2 at step k, which 1 renders from 2's pose after
/// step k − 1 (bodies in separate processes): two messages in a row per
/// step, each through the relay twice (agent → router → agent), so a step
/// takes at least 4 d (docs/protocol.md "Speed bound under network latency").
#[test]
fn delayed_links_to_the_router_change_nothing() {
    let _shared = shared();
    agent_exists();
    let d = tmp("delay");
    let scenario = short_ch4(&d, 0.2);
    let digest = run_digest(&scenario, &d);
    for us in [100u64, 1000, 5000] {
        let delay = Duration::from_micros(us);
        let ms = us as f64 / 1000.0;
        let faults = relay::Faults {
            delay,
            ..Default::default()
        };
        let (s, a) = hand_run(&d, &format!("delay{us}"), &scenario, &[], Some(faults)).finish();
        assert_eq!(s["final_state_sha256"], digest, "{ms} ms");
        assert_eq!(s["aborted"], serde_json::Value::Null);
        let sps = a["steps_per_second"].as_f64().unwrap();
        assert!(
            sps < 1.0 / (4.0 * delay.as_secs_f64()),
            "{ms} ms: {sps} steps/s above the lockstep bound"
        );
        eprintln!("one-way delay {ms} ms: {sps:.0} steps/s");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// A partition shorter than `--timeout`: the router SIGSTOPped for 2 s in
/// the middle of a realtime run. Every link stalls, nothing is lost
/// (reliable links, blocking puts), the bodies re-send while they wait, and
/// the run resumes and ends bit-identical to `visync run`.
#[test]
fn a_router_stopped_for_2_s_mid_run_changes_nothing() {
    let _shared = shared();
    agent_exists();
    let d = tmp("partition");
    let scenario = short_ch4(&d, 3.0);
    let digest = run_digest(&scenario, &d);
    let run = hand_run(&d, "partition", &scenario, &["--realtime"], None);
    // Mid-run (it lasts 3 s): the recording seen, some steps in. A fixed
    // 1.5 s from the spawn missed a start that took longer on a loaded
    // fresh machine (no body waited).
    wait_running(&run);
    let pid = run.router.0.id().to_string();
    let stop = Command::new("kill").args(["-STOP", &pid]).status().unwrap();
    assert!(stop.success());
    std::thread::sleep(Duration::from_secs(2));
    let cont = Command::new("kill").args(["-CONT", &pid]).status().unwrap();
    assert!(cont.success());
    let (s, a) = run.finish();
    assert_eq!(s["final_state_sha256"], digest);
    assert_eq!(s["aborted"], serde_json::Value::Null);
    // The stall happened during the run: the bodies re-sent while waiting.
    let resends = total_resends(&a);
    assert!(resends > 0, "no body waited: the pause missed the run");
    let _ = std::fs::remove_dir_all(&d);
}

/// Jitter on top of the delay (0.5 ms + up to 2 ms per chunk, seeded,
/// order kept as TCP keeps it): message timing changes, the run does not.
#[test]
fn jittered_links_to_the_router_change_nothing() {
    let _shared = shared();
    agent_exists();
    let d = tmp("jitter");
    let scenario = short_ch4(&d, 0.2);
    let digest = run_digest(&scenario, &d);
    let faults = relay::Faults {
        delay: Duration::from_micros(500),
        jitter: Duration::from_millis(2),
        seed: 11,
    };
    let (s, _) = hand_run(&d, "jitter", &scenario, &[], Some(faults)).finish();
    assert_eq!(s["final_state_sha256"], digest);
    assert_eq!(s["aborted"], serde_json::Value::Null);
    let _ = std::fs::remove_dir_all(&d);
}

/// A partition of every agent link shorter than `--timeout`: the relay
/// holds all bytes for 2 s mid-run. Nothing is lost (the links stay up,
/// the bytes arrive late), the bodies re-send while they wait, and the run
/// resumes bit-identical to `visync run`.
#[test]
fn a_relay_stalled_for_2_s_mid_run_changes_nothing() {
    let _shared = shared();
    agent_exists();
    let d = tmp("stall");
    let scenario = short_ch4(&d, 3.0);
    let digest = run_digest(&scenario, &d);
    let run = hand_run(
        &d,
        "stall",
        &scenario,
        &["--realtime"],
        Some(relay::Faults::default()),
    );
    wait_running(&run);
    run.relay.as_ref().unwrap().stall(Duration::from_secs(2));
    let (s, a) = run.finish();
    assert_eq!(s["final_state_sha256"], digest);
    assert_eq!(s["aborted"], serde_json::Value::Null);
    let resends = total_resends(&a);
    assert!(resends > 0, "no body waited: the stall missed the run");
    let _ = std::fs::remove_dir_all(&d);
}

/// Re-sends of every body in `agents.json` (a body re-sends while it waits).
fn total_resends(agents: &serde_json::Value) -> u64 {
    agents["counters"]
        .as_object()
        .unwrap()
        .values()
        .map(|c| c["resends"].as_u64().unwrap())
        .sum()
}

/// Wait (bounded) until the run records: every body joined, the steps go.
/// Returns when the recording was seen (the run began at most then).
fn wait_running(run: &HandRun) -> Instant {
    let t = Instant::now();
    while !run.out.join("run.mcap").exists() {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "the run never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let seen = Instant::now();
    // Some steps in (realtime: about 500).
    std::thread::sleep(Duration::from_millis(500));
    seen
}

/// `--timeout` of the fault tests: the bound on how long a lost run may
/// take to say so is this + 1 s.
const FAULT_TIMEOUT: f64 = 3.0;

impl HandRun {
    /// After a fault at `fault`: the coordinator's output, the summary and
    /// agents.json, and how long after the fault the coordinator ended.
    /// Every agent is waited for (bounded); their outcome is not asserted.
    fn end_after(self, fault: Instant) -> Ended {
        let out = common::wait_bounded(self.coordinator, Duration::from_secs(60));
        let took = fault.elapsed();
        for a in self.agents {
            let o = common::wait_bounded(a, Duration::from_secs(20));
            // Shown with --nocapture: what each agent saw of the fault.
            eprint!("{}", String::from_utf8_lossy(&o.stderr));
        }
        drop(self.router);
        Ended {
            out,
            summary: json(&self.out.join("summary.json")),
            agents: json(&self.out.join("agents.json")),
            took,
        }
    }
}

struct Ended {
    out: Output,
    summary: serde_json::Value,
    agents: serde_json::Value,
    took: Duration,
}

/// A run after a fault (`rest`: the realtime run time left then) either
/// reconnects and finishes bit-identical, or aborts naming `lost` within
/// `--timeout` + 1 s of the fault.
fn identical_or_named(
    e: Ended,
    rest: Duration,
    digest: &serde_json::Value,
    lost: impl Fn(&str) -> bool,
) {
    let err = String::from_utf8_lossy(&e.out.stderr);
    let bound = Duration::from_secs_f64(FAULT_TIMEOUT + 1.0);
    if e.out.status.success() {
        assert_eq!(&e.summary["final_state_sha256"], digest, "{err}");
        // The links broke and came back (not a fault that missed).
        assert!(e.agents["links_recovered"].as_u64().unwrap() >= 1, "{err}");
        assert!(err.contains("every lost liveliness token is back"), "{err}");
        // Back within the wait the coordinator allows, then the rest.
        assert!(
            e.took <= bound + rest,
            "the run ended {:?} after the fault: {err}",
            e.took
        );
    } else {
        let reason = e.summary["aborted"].as_str().expect("an abort reason");
        assert!(lost(reason), "{reason}");
        assert!(err.contains(reason), "{err}");
        assert!(
            e.took <= bound,
            "the run ended {:?} after the fault: {err}",
            e.took
        );
    }
    eprintln!(
        "ended {:?} after the fault: {}",
        e.took, e.summary["aborted"]
    );
}

/// Every agent link reset (TCP RST) once mid-run by the relay: the
/// clients reconnect to their endpoint (through the relay again), the
/// coordinator waits up to `--timeout` for their tokens, the bodies re-send
/// what the broken links swallowed (telemetry too), and the run ends
/// bit-identical; or it aborts naming every body whose link went, within
/// `--timeout` + 1 s.
#[test]
fn every_link_reset_mid_run_is_survived_or_named_in_time() {
    let _alone = alone();
    agent_exists();
    let d = tmp("reset");
    let scenario = short_ch4(&d, 3.0);
    let digest = run_digest(&scenario, &d);
    let timeout = FAULT_TIMEOUT.to_string();
    let run = hand_run(
        &d,
        "reset",
        &scenario,
        &["--realtime", "--timeout", &timeout],
        Some(relay::Faults::default()),
    );
    let started = wait_running(&run);
    let fault = Instant::now();
    let n = run.relay.as_ref().unwrap().reset_all();
    // One session per body (ch4: five processes of one body each).
    assert!(n >= 5, "only {n} links reset");
    // Realtime, 3 s: what is left of the run after the fault, at most.
    let rest = Duration::from_secs(3).saturating_sub(fault - started);
    identical_or_named(run.end_after(fault), rest, &digest, |r| {
        r.contains("the agents hosting bodies 1, 2, 3, 4, 5 disappeared")
    });
    let _ = std::fs::remove_dir_all(&d);
}

/// The router killed mid-run and started again at once with the same
/// configuration and port: every client (coordinator, agents) reconnects
/// and the run ends bit-identical, or it aborts naming the router (not the
/// agent whose liveliness token happened to go first) within `--timeout`
/// + 1 s of the kill; every agent exits.
#[test]
fn a_killed_and_restarted_router_is_survived_or_named_in_time() {
    let _alone = alone();
    agent_exists();
    let d = tmp("killed");
    let scenario = short_ch4(&d, 3.0);
    let digest = run_digest(&scenario, &d);
    let timeout = FAULT_TIMEOUT.to_string();
    let mut run = hand_run(
        &d,
        "killed",
        &scenario,
        &["--realtime", "--timeout", &timeout],
        None,
    );
    let started = wait_running(&run);
    let fault = Instant::now();
    run.router.0.kill().unwrap();
    run.router.0.wait().unwrap();
    run.router = start_router(&run.router_conf);
    let rest = Duration::from_secs(3).saturating_sub(fault - started);
    let ended = run.end_after(fault);
    identical_or_named(ended, rest, &digest, |r| {
        r.contains("lost the router at tls/127.0.0.1:")
    });
    let _ = std::fs::remove_dir_all(&d);
}

/// The coordinator's own link to the router reset mid-run and kept down
/// for 1 s (a relay in front of the coordinator only): the agents' links
/// stay, so the bodies run on while nobody subscribes to their telemetry
/// and the router drops it. Nothing but the coordinator knows which steps
/// it lacks: it asks (`ctl/resend`), the bodies re-send what they kept,
/// and the run ends bit-identical; the copies count as duplicates, never
/// as stale or forged. (Before `ctl/resend` the bodies re-sent only their
/// last 4 telemetry messages when the coordinator's token came back: run
/// on main's binaries this test aborted "no telemetry for 8 s; step 488
/// still lacks bodies [3]".)
#[test]
fn a_coordinator_link_down_for_a_second_loses_no_telemetry() {
    let _alone = alone();
    agent_exists();
    let d = tmp("coordlink");
    let scenario = short_ch4(&d, 3.0);
    let digest = run_digest(&scenario, &d);
    let timeout = FAULT_TIMEOUT.to_string();
    let run = hand_run_via(
        &d,
        "coordlink",
        &scenario,
        &["--realtime", "--timeout", &timeout],
        None,
        true,
    );
    wait_running(&run);
    let fault = Instant::now();
    let relay = run.coordinator_relay.as_ref().unwrap();
    relay.refuse_for(Duration::from_secs(1));
    assert!(
        relay.reset_all() >= 1,
        "the coordinator's link was not reset"
    );
    let e = run.end_after(fault);
    let err = String::from_utf8_lossy(&e.out.stderr);
    assert!(e.out.status.success(), "{err}");
    assert_eq!(e.summary["final_state_sha256"], digest, "{err}");
    assert!(e.agents["links_recovered"].as_u64().unwrap() >= 1, "{err}");
    let c = &e.agents["coordinator"];
    for cause in ["unexpected_key", "stale_step", "future_step", "malformed"] {
        assert_eq!(c[cause], 0, "{cause}: {c}");
    }
    for dropped in c["dropped"].as_array().unwrap() {
        assert_eq!(dropped["cause"], "duplicate", "{c}");
        let key = dropped["key"].as_str().unwrap();
        assert!(key.starts_with("telemetry/"), "{c}");
    }
    eprintln!("{err}\nended {:?} after the fault: {c}", e.took);
    let _ = std::fs::remove_dir_all(&d);
}
