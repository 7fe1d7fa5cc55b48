//! `--live`: the recording's channels served over the Foxglove WebSocket
//! protocol (the SDK's server) while the run goes. The server is one more
//! sink on the recording's context: a client sees the same messages as
//! `run.mcap`, from the moment it subscribes.

use super::LiveOptions;
use anyhow::Context as _;
use foxglove::{Context, WebSocketServer, WebSocketServerHandle};
use std::sync::Arc;

pub struct Live {
    handle: WebSocketServerHandle,
}

impl Live {
    pub fn start(ctx: &Arc<Context>, opts: &LiveOptions, name: &str) -> anyhow::Result<Live> {
        let server = WebSocketServer::new()
            .name(format!("visync {name}"))
            .context(ctx)
            .bind(opts.host.clone(), opts.port);
        // The SDK serves from its own runtime, started from a thread outside
        // any (`visync spawn` runs inside one, where a blocking start panics).
        let handle = std::thread::spawn(move || server.start_blocking())
            .join()
            .map_err(|_| anyhow::anyhow!("--live: the server thread panicked"))?
            .with_context(|| {
                format!(
                    "--live-host {} --live-port {}: cannot serve there",
                    opts.host, opts.port
                )
            })?;
        // The port first (port 0 picks one): scripts and tests read it.
        eprintln!(
            "visync: live on ws://{}:{} (Foxglove: Open connection, Foxglove WebSocket; or {})",
            opts.host,
            handle.port(),
            handle.app_url()
        );
        Ok(Live { handle })
    }

    /// Stop serving; clients see the connection close.
    pub fn stop(self) {
        // Waiting blocks on the SDK's runtime: not from inside spawn's.
        let _ = std::thread::spawn(move || self.handle.stop().wait_blocking()).join();
    }
}
