//! `visync`: the coordinator's command line. It only parses arguments; each
//! subcommand lives in its own module of the `visync` library.

use clap::{Parser, Subcommand};
use visync::{bench, campaign, fmu, gains, router, run, secure, spawn};

#[derive(Parser)]
#[command(
    name = "visync",
    version,
    about = "Visual feedback pose synchronisation of rigid bodies (Ibuki 2013), runnable"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate a scenario in-process (the embedded default front end).
    Run(run::RunArgs),
    /// Print the JSON Schema of the scenario format.
    Schema,
    /// Measure the cost of an edge-step and the scaling with network size.
    Bench(bench::BenchArgs),
    /// Run a scenario as distributed agents (Zenoh peers: one per body, or one per process).
    Spawn(spawn::SpawnArgs),
    /// Build FMI 2.0 Co-Simulation FMUs of the control core.
    Fmu(fmu::FmuArgs),
    /// Run a test campaign: sweeps, timed events, expectations, reports.
    Campaign(campaign::CampaignArgs),
    /// Gain analysis: gain conditions, margins and the certified L2 gain κ.
    Gains(gains::GainsArgs),
    /// Print the access-control rules `visync spawn` generates from the
    /// visibility graph (who may put and read which keys).
    Acl(secure::AclArgs),
    /// A Zenoh router for `visync spawn --router` (loads its router.json5).
    Router(router::RouterArgs),
    /// Region of attraction of one edge's observer: a grid of initial estimation errors.
    Roa(campaign::roa::RoaArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    if matches!(cli.command, Command::Spawn(_)) {
        // For the coordinator's session and, inherited, the agent processes.
        // SAFETY: no other thread exists yet (parsing starts none).
        unsafe { visync_agents::net::default_zenoh_runtime() };
    }
    let result = match cli.command {
        Command::Run(a) => run::main(a),
        Command::Schema => {
            println!(
                "{}",
                serde_json::to_string_pretty(&visync_core::scenario::json_schema())
                    .expect("schema serialises")
            );
            Ok(std::process::ExitCode::SUCCESS)
        }
        Command::Bench(a) => bench::main(a),
        Command::Spawn(a) => spawn::main(a),
        Command::Fmu(a) => fmu::main(a),
        Command::Campaign(a) => campaign::main(a),
        Command::Gains(a) => gains::main(a),
        Command::Acl(a) => secure::acl_main(a),
        Command::Router(a) => router::main(a),
        Command::Roa(a) => campaign::roa::main(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
