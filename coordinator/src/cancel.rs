//! Ctrl-C as a cancellation flag. `visync run` polls it before every step,
//! the campaign engine before every case and its backends before every
//! step, so whatever runs on the engine (campaigns, and later sweeps such
//! as `visync roa`) stops within one step and still closes its recordings.
//! `visync spawn` polls it in its join wait and its run loop (every
//! 100 ms), stops the agents and writes its outputs. It is the process's
//! only Ctrl-C handler.
//! A second Ctrl-C, or a first one left unanswered for `GRACE`, ends the
//! process with status 130.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

/// How long a Ctrl-C may stay unanswered before the process exits anyway
/// (a safety net: every loop polls the flag far more often).
pub const GRACE: Duration = Duration::from_secs(10);

/// Exit status of an interrupted command (128 + SIGINT).
pub const INTERRUPTED: u8 = 130;

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

/// The process's cancellation flag, set by Ctrl-C (the handler is
/// installed on the first call).
pub fn on_ctrl_c() -> Arc<AtomicBool> {
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let f = flag.clone();
        let _ = ctrlc::set_handler(move || {
            if f.swap(true, Ordering::Relaxed) {
                std::process::exit(INTERRUPTED.into());
            }
            std::thread::spawn(|| {
                std::thread::sleep(GRACE);
                eprintln!("error: interrupted, and still busy after {GRACE:?}: exiting");
                std::process::exit(INTERRUPTED.into());
            });
        });
        flag
    })
    .clone()
}
