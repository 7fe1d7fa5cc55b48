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
    if rest.remove("access_control").is_none() {
        return json5(text);
    }
    json5(&serde_json::Value::Object(rest).to_string())?;
    serde_json::from_str(text).map_err(|e| anyhow::anyhow!("{e}"))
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
