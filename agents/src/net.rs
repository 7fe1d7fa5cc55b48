//! Zenoh session configuration shared by agents and the coordinator.
//!
//! Default topology: every session is a peer; the coordinator listens on a
//! loopback endpoint, each agent session listens on its own loopback port
//! and connects to the coordinator. Multicast scouting is off; unicast
//! gossip over the established links tells the peers about each other, so
//! they connect directly and a camera frame takes one TCP hop.

use anyhow::Context;
use std::path::Path;
use zenoh::Config;

/// The Zenoh runtimes (`ZENOH_RUNTIME`, read by Zenoh once at first use)
/// of agents and of `visync spawn` when the user set none: Zenoh's rx, net
/// and acceptor runtimes handed over to its `app` runtime of one worker,
/// its tx runtime (one worker) kept apart. By default Zenoh starts six
/// worker threads in each process (rx has two), and ch4_pose runs six
/// processes on two cores: fewer threads cut the system time by a third and
/// gave ≈ 30% more steps/s (the 1 000-body tree ≈ 15%). tx is kept apart
/// because handing it over too made the tree slower (its large batches
/// then wait behind the reads), and because a put with
/// `CongestionControl::Block` waits synchronously for a full queue, which
/// only tx drains (BENCHMARKS.md, "Session 7: the agents' threads").
pub const ZENOH_RUNTIME: &str =
    "(rx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))";

/// The `ZENOH_RUNTIME` to set given the current one: visync's
/// [`ZENOH_RUNTIME`] if there is none, nothing if the user set one (theirs is
/// kept, even empty).
pub fn zenoh_runtime_to_set(current: Option<&std::ffi::OsStr>) -> Option<&'static str> {
    match current {
        None => Some(ZENOH_RUNTIME),
        Some(_) => None,
    }
}

/// Set `ZENOH_RUNTIME` to visync's [`ZENOH_RUNTIME`] unless the user set
/// one.
///
/// # Safety
///
/// It changes the process environment: call it at the start of `main`,
/// while the process has one thread (`std::env::set_var`).
pub unsafe fn default_zenoh_runtime() {
    if let Some(v) = zenoh_runtime_to_set(std::env::var_os("ZENOH_RUNTIME").as_deref()) {
        // SAFETY: the caller guarantees no other thread exists.
        unsafe { std::env::set_var("ZENOH_RUNTIME", v) };
    }
}

fn json_list(items: &[String]) -> String {
    serde_json::to_string(items).expect("strings serialise")
}

/// Peer-mode configuration. `file` (a Zenoh JSON5 configuration) replaces
/// the defaults; `listen` and `connect` endpoints are set on top of it.
pub fn peer_config(
    file: Option<&Path>,
    listen: &[String],
    connect: &[String],
) -> anyhow::Result<Config> {
    let mut c = match file {
        Some(f) => config_from_file(f)?,
        None => {
            let mut c = Config::default();
            set(&mut c, "mode", "\"peer\"")?;
            set(&mut c, "scouting/multicast/enabled", "false")?;
            c
        }
    };
    if !listen.is_empty() {
        set(&mut c, "listen/endpoints", &json_list(listen))?;
    }
    if !connect.is_empty() {
        set(&mut c, "connect/endpoints", &json_list(connect))?;
    }
    Ok(c)
}

/// Reads a Zenoh configuration file: [`config_from_text`] for JSON and
/// JSON5, Zenoh's own reader for anything else (YAML).
pub fn config_from_file(path: &Path) -> anyhow::Result<Config> {
    let what = || format!("cannot read Zenoh configuration {}", path.display());
    match path.extension().and_then(|e| e.to_str()) {
        Some("json" | "json5") => {
            let text = std::fs::read_to_string(path).with_context(what)?;
            config_from_text(&text).with_context(what)
        }
        _ => Config::from_file(path)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(what),
    }
}

/// A Zenoh configuration from JSON5 text, as `Config::from_json5`, but fast
/// for the configurations of a secure run: plain JSON whose
/// `access_control` lists every key of the visibility graph (≈ 0.5 MB per
/// process for a 1 000-body tree). Zenoh's JSON5 reader (pest) spent
/// ≈ 0.1 s of CPU on each such file, serde_json takes milliseconds
/// (BENCHMARKS.md, "Session 7"). The derived deserialiser that serde_json
/// drives is the one Zenoh's reader drives, minus the validation Zenoh runs
/// afterwards; that validation only concerns fields outside
/// `access_control` (queue sizes, sequence-number resolution,
/// user/password), so the rest of the file still goes through Zenoh's
/// reader, and its error is the error. Text that is not strict JSON (a
/// hand-written JSON5 file with comments) goes to Zenoh's reader whole.
pub fn config_from_text(text: &str) -> anyhow::Result<Config> {
    let json5 = |t: &str| Config::from_json5(t).map_err(|e| anyhow::anyhow!("{e}"));
    let Ok(serde_json::Value::Object(mut rest)) = serde_json::from_str(text) else {
        return json5(text);
    };
    let Some(acl) = rest.remove("access_control") else {
        return json5(text);
    };
    json5(&serde_json::to_string(&rest)?)?;
    // The text is parsed once: the configuration comes from the value.
    rest.insert("access_control".to_string(), acl);
    serde_json::from_value(serde_json::Value::Object(rest)).map_err(|e| anyhow::anyhow!("{e}"))
}

fn set(c: &mut Config, key: &str, value: &str) -> anyhow::Result<()> {
    c.insert_json5(key, value)
        .map_err(|e| anyhow::anyhow!("Zenoh configuration {key} = {value}: {e}"))
}

pub async fn open(config: Config) -> anyhow::Result<zenoh::Session> {
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}"))
}

/// A free TCP port on the loopback interface (bound then released).
pub fn free_loopback_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("no free loopback port")?;
    Ok(l.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_user_zenoh_runtime_is_kept() {
        assert_eq!(zenoh_runtime_to_set(None), Some(ZENOH_RUNTIME));
        let theirs = std::ffi::OsStr::new("(app: (worker_threads: 3))");
        assert_eq!(zenoh_runtime_to_set(Some(theirs)), None);
        assert_eq!(zenoh_runtime_to_set(Some(std::ffi::OsStr::new(""))), None);
    }
}
