//! `visync run`: the in-process simulator front end.

use anyhow::Context;
use std::path::PathBuf;
use visync_core::{Model, Simulation, Summary};

#[derive(clap::Args)]
pub struct RunArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Output directory (default `out/<scenario name>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Read and validate a scenario file.
pub fn load_model(path: &std::path::Path) -> anyhow::Result<Model> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read scenario {}", path.display()))?;
    Ok(Model::from_toml(&text, &path.display().to_string())?)
}

pub fn main(args: RunArgs) -> anyhow::Result<std::process::ExitCode> {
    let model = load_model(&args.scenario)?;
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("out").join(&model.name));
    std::fs::create_dir_all(&out)?;
    let t0 = std::time::Instant::now();
    let mut sim = Simulation::new(model)?;
    let _ = sim.run();
    let summary = Summary::of(&sim, "inproc", t0.elapsed().as_secs_f64());
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?,
    )?;
    Ok(std::process::ExitCode::SUCCESS)
}
