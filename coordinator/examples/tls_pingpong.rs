//! Per-message cost of a Zenoh link in isolation (BENCHMARKS.md, "TLS per
//! message"): two processes on loopback, one puts a payload on
//! `bench/ping`, the other answers each with one on `bench/pong`; both
//! count their CPU time (user + system, all threads) over the exchange.
//!
//! ```sh
//! target/release/examples/tls_pingpong tls [ROUNDS] [BYTES] [KEY=JSON5 ...]
//! target/release/examples/tls_pingpong tcp [ROUNDS] [BYTES] [KEY=JSON5 ...]
//! ```
//!
//! `tls` uses the configuration `visync spawn` generates (secure.rs: the
//! run's CA, mutual TLS, the same `transport/link`), without the access
//! control (its cost was measured apart); `tcp` the `--insecure` one.
//! `KEY=JSON5` settings (e.g. `transport/unicast/lowlatency=true`) go into
//! both processes' configurations. One message = one put, sent once and
//! received once; a round trip is two.

use anyhow::{bail, Context};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::time::Instant;
use visync::secure::{peer_config, Credentials};

/// Messages before the measured ones: links up, caches warm.
const WARMUP: u32 = 500;

fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn config(path: &Path, sets: &[String]) -> anyhow::Result<zenoh::Config> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    let mut c = zenoh::Config::from_json5(&text).map_err(|e| anyhow::anyhow!("{e}"))?;
    for s in sets {
        let (k, v) = s
            .split_once('=')
            .with_context(|| format!("setting {s}: KEY=JSON5 expected"))?;
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("setting {k} = {v}: {e}"))?;
    }
    Ok(c)
}

/// The answering side: echo `rounds` pings, then print its CPU seconds.
async fn pong(cfg: PathBuf, rounds: u32, sets: Vec<String>) -> anyhow::Result<()> {
    let s = zenoh::open(config(&cfg, &sets)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sub = s
        .declare_subscriber("bench/ping")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let p = s
        .declare_publisher("bench/pong")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut start = 0.0;
    for n in 0..WARMUP + rounds {
        if n == WARMUP {
            start = cpu_seconds();
        }
        let m = sub.recv_async().await.map_err(|e| anyhow::anyhow!("{e}"))?;
        p.put(m.payload().clone())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    println!("{}", cpu_seconds() - start);
    // Let the last answer leave before the session closes.
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    Ok(())
}

async fn ping(
    cfg: PathBuf,
    rounds: u32,
    bytes: usize,
    sets: Vec<String>,
) -> anyhow::Result<(f64, f64)> {
    let s = zenoh::open(config(&cfg, &sets)?)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sub = s
        .declare_subscriber("bench/pong")
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let p = s
        .declare_publisher("bench/ping")
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // Wait (bounded) until the other side's subscriber is known.
    let t0 = Instant::now();
    while !p
        .matching_status()
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .matching()
    {
        if t0.elapsed().as_secs() > 20 {
            bail!("the pong process never subscribed");
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    let payload = vec![7u8; bytes];
    let (mut cpu, mut wall) = (0.0, Instant::now());
    for n in 0..WARMUP + rounds {
        if n == WARMUP {
            cpu = cpu_seconds();
            wall = Instant::now();
        }
        p.put(payload.clone())
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        sub.recv_async().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok((cpu_seconds() - cpu, wall.elapsed().as_secs_f64()))
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    if args.first().map(String::as_str) == Some("--pong") {
        let cfg = PathBuf::from(&args[1]);
        let rounds: u32 = args[2].parse()?;
        return rt.block_on(pong(cfg, rounds, args[3..].to_vec()));
    }
    let Some(proto) = args.first().filter(|p| *p == "tls" || *p == "tcp") else {
        bail!("usage: tls_pingpong tls|tcp [ROUNDS] [BYTES] [KEY=JSON5 ...]");
    };
    let rounds: u32 = args.get(1).map_or(Ok(20_000), |a| a.parse())?;
    let bytes: usize = args.get(2).map_or(Ok(300), |a| a.parse())?;
    let sets = args.get(3..).unwrap_or_default().to_vec();
    let dir = std::env::temp_dir().join(format!("tls_pingpong-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let ep = format!("{proto}/127.0.0.1:{port}");
    // One CA for both ends, as spawn issues one per run.
    let (link_a, link_b) = if proto == "tls" {
        let c = Credentials::issue(&dir, &["a".into(), "b".into()])?;
        (c.link("a")?, c.link("b")?)
    } else {
        (json!({"protocols": ["tcp"]}), json!({"protocols": ["tcp"]}))
    };
    let (ca, cb) = (dir.join("a-peer.json5"), dir.join("b-peer.json5"));
    let write = |p: &Path, v: &Value| std::fs::write(p, serde_json::to_string(v).unwrap());
    write(
        &cb,
        &peer_config(link_b, None, std::slice::from_ref(&ep), &[]),
    )?;
    write(
        &ca,
        &peer_config(link_a, None, &[], std::slice::from_ref(&ep)),
    )?;
    let child = std::process::Command::new(std::env::current_exe()?)
        .arg("--pong")
        .arg(&cb)
        .arg(rounds.to_string())
        .args(&sets)
        .stdout(std::process::Stdio::piped())
        .spawn()?;
    let (cpu_a, wall) = rt.block_on(ping(ca, rounds, bytes, sets))?;
    let out = child.wait_with_output()?;
    let _ = std::fs::remove_dir_all(&dir);
    if !out.status.success() {
        bail!("the pong process failed: {}", out.status);
    }
    let cpu_b: f64 = String::from_utf8_lossy(&out.stdout).trim().parse()?;
    let msgs = 2.0 * rounds as f64;
    println!(
        "{proto} {bytes} B x {rounds} round trips: {:.2} us CPU per message ({:.2} ping + {:.2} pong), {:.1} us per round trip (wall)",
        (cpu_a + cpu_b) / msgs * 1e6,
        cpu_a / msgs * 1e6,
        cpu_b / msgs * 1e6,
        wall / rounds as f64 * 1e6
    );
    Ok(())
}
