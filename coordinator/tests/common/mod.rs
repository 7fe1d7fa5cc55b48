//! Helpers shared by the end-to-end tests that start `visync` and its agents.
//! Each test file compiles its own copy and uses only some of them.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub const VISYNC: &str = env!("CARGO_BIN_EXE_visync");

/// The workspace root (scenarios are named relative to it).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

pub fn agent_exists() {
    let a = Path::new(VISYNC).with_file_name("visync-agent");
    assert!(
        a.exists(),
        "{} missing: run `cargo build --release --workspace` first",
        a.display()
    );
}

/// Wait for a child with a deadline (a hang must fail, not block CI).
pub fn wait_bounded(mut c: Child, limit: Duration) -> Output {
    let t = Instant::now();
    loop {
        if c.try_wait().unwrap().is_some() {
            return c.wait_with_output().unwrap();
        }
        if t.elapsed() > limit {
            let _ = c.kill();
            let out = c.wait_with_output().unwrap();
            panic!(
                "timed out after {limit:?}; stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Run `visync ARGS` from the workspace root, bounded by `limit`.
pub fn visync(args: &[&str], limit: Duration) -> Output {
    let c = Command::new(VISYNC)
        .args(args)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_bounded(c, limit)
}

/// Per-edge `unmeasured_steps` of a `summary.json`, in edge order.
pub fn unmeasured(s: &serde_json::Value) -> Vec<u64> {
    s["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["unmeasured_steps"].as_u64().unwrap())
        .collect()
}

/// A fresh scratch directory of this test file (`visync-<file>-<pid>-<name>`).
pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "visync-{}-{}-{name}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A JSON output file (`summary.json`, `agents.json`).
pub fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// A copy of ch4_pose (2 sees 1, 3 sees 2, 4 sees 2, 5 sees 3) lasting
/// `duration` seconds, written into `dir`.
pub fn short_ch4(dir: &Path, duration: f64) -> PathBuf {
    let text = std::fs::read_to_string(root().join("models/ch4_pose.toml")).unwrap();
    let text = text.replace("duration = 5.0", &format!("duration = {duration}"));
    let p = dir.join("short.toml");
    std::fs::write(&p, text).unwrap();
    p
}
