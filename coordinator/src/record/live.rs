//! `--live`: not in this build (the SDK's `websocket` feature is off).

use super::LiveOptions;
use foxglove::Context;
use std::sync::Arc;

pub struct Live;

impl Live {
    pub fn start(_ctx: &Arc<Context>, opts: &LiveOptions, _name: &str) -> anyhow::Result<Live> {
        anyhow::bail!(
            "--live ({}:{}): this build has no WebSocket server",
            opts.host,
            opts.port
        )
    }

    pub fn stop(self) {}
}
