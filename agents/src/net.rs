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
        Some(f) => Config::from_file(f)
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("cannot read Zenoh configuration {}", f.display()))?,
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
