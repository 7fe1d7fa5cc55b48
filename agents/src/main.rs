//! `visync-agent`: hosts bodies of a scenario as Zenoh peers. Usually
//! started by `visync spawn`; can be started by hand on another machine:
//! `visync-agent --scenario X --bodies 2,3 --run RUN --connect tcp/HOST:PORT`.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use visync_agents::agent::{run, AgentOptions};

#[derive(Parser)]
#[command(
    name = "visync-agent",
    version,
    about = "visync distributed agent: bodies of a scenario as Zenoh peers"
)]
struct Cli {
    /// Scenario file (TOML); must be the coordinator's (its SHA-256 is checked).
    #[arg(long)]
    scenario: PathBuf,
    /// Scenario ids of the bodies hosted here, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    bodies: Option<Vec<u32>>,
    /// Run id (the coordinator prints it; `visync spawn --run-id`).
    #[arg(long, default_value = "visync")]
    run: String,
    /// Zenoh endpoint to connect to (the coordinator or a router), repeatable.
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh endpoint to listen on, repeatable (default tcp/127.0.0.1:0).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh JSON5 configuration file (replaces the loopback defaults).
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Index of this process in the run (names its ping/pong keys).
    #[arg(long, default_value_t = 0)]
    process: u32,
    /// One Zenoh session and one task for all hosted bodies instead of one
    /// per body: poses and frames between them are handed over in memory.
    #[arg(long)]
    shared_session: bool,
    /// Longest wait (s) for the inputs of one step, or for the start.
    #[arg(long, default_value_t = 10.0)]
    timeout: f64,
    /// Worker threads of the async runtime.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// A restarted process (process faults): the resume file `visync spawn`
    /// wrote (the run's events and the bodies' plant states); the bodies
    /// go on at its step, with cold controllers.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Halt at this step and wait (an unannounced crash: `visync spawn`
    /// kills the process there).
    #[arg(long)]
    halt_at: Option<u64>,
}

fn main() -> ExitCode {
    // Before Zenoh reads it: agents started by hand get the same default as
    // those `visync spawn` starts (which inherit the coordinator's).
    // SAFETY: first thing in main, no other thread exists yet.
    unsafe { visync_agents::net::default_zenoh_runtime() };
    let cli = Cli::parse();
    if !(cli.timeout > 0.0 && cli.timeout.is_finite()) {
        eprintln!(
            "error: --timeout = {}: must be a positive number of seconds",
            cli.timeout
        );
        return ExitCode::FAILURE;
    }
    let opts = AgentOptions {
        scenario: cli.scenario,
        bodies: cli.bodies,
        run: cli.run,
        connect: cli.connect,
        listen: cli.listen,
        zenoh_config: cli.zenoh_config,
        process: cli.process,
        shared_session: cli.shared_session,
        timeout: Duration::from_secs_f64(cli.timeout),
        resume: cli.resume,
        halt_at: cli.halt_at,
    };
    // Zenoh's blocking calls need a multi-thread runtime, even with one worker.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cli.threads.max(1))
        .enable_all()
        .build();
    let rt = match rt {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    match rt.block_on(run(opts)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
