//! `visync router CONFIG`: a Zenoh router built from this workspace's zenoh
//! (with the patched TLS link, vendor/README.md), for the across-machines
//! recipe of `visync spawn --router` (docs/protocol.md): it loads the
//! `router.json5` that spawn wrote, as `zenohd -c` would, and routes until
//! Ctrl-C. A stock `zenohd` of the same version loads the same file.

use crate::cancel;
use anyhow::Context;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

#[derive(clap::Args, Debug, Clone)]
pub struct RouterArgs {
    /// Zenoh JSON5 configuration (`<credentials>/router.json5`).
    pub config: PathBuf,
}

pub fn main(args: RouterArgs) -> anyhow::Result<ExitCode> {
    let config = visync_agents::net::config_from_file(&args.config)?;
    let stop = cancel::on_ctrl_c();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async {
        let session = zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!("cannot open the router: {e}"))?;
        eprintln!(
            "visync router: {} routing ({}); Ctrl-C stops",
            session.zid(),
            args.config.display()
        );
        while !stop.load(Ordering::Relaxed) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
        Ok(ExitCode::SUCCESS)
    })
}
