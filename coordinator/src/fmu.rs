//! `visync fmu`: write FMI 2.0 Co-Simulation FMUs of the control core.
//!
//! `visync fmu agent` packs `VisyncAgent` (one body's observer and law);
//! `visync fmu network <scenario>` packs a scenario's whole closed loop with
//! the scenario embedded in `resources/`; `visync fmu body <scenario> --body
//! I` packs one body of it, `visync fmu ssp <scenario>` every body as an SSP
//! wired by the visibility graph. All use the one shared library
//! `libvisync_fmu.so` (crate `visync-fmu`), found next to this executable.

use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use visync_core::Model;
use visync_fmu::network::{model_identifier, SCENARIO_RESOURCE};
use visync_fmu::package::{write_fmu, FmuFiles};

#[derive(clap::Args)]
pub struct FmuArgs {
    #[command(subcommand)]
    pub kind: FmuKind,
}

#[derive(clap::Subcommand)]
pub enum FmuKind {
    /// The generic VisyncAgent FMU (everything set through parameters).
    Agent {
        /// Output file.
        #[arg(long, default_value = "dist/VisyncAgent.fmu")]
        out: PathBuf,
        /// The visync-fmu shared library (default: next to this executable).
        #[arg(long)]
        library: Option<PathBuf>,
    },
    /// The closed loop of one scenario as a single FMU.
    Network {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Output file (default `dist/<scenario name>.fmu`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The visync-fmu shared library (default: next to this executable).
        #[arg(long)]
        library: Option<PathBuf>,
    },
    /// One body of a scenario (plant, cameras, observers, law) as an FMU.
    Body {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// The body's id in the scenario.
        #[arg(long)]
        body: u32,
        /// Output file (default `dist/<scenario name>_body<id>.fmu`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The visync-fmu shared library (default: next to this executable).
        #[arg(long)]
        library: Option<PathBuf>,
    },
    /// The scenario as an SSP 1.0 archive: one body FMU per body, wired by
    /// the visibility graph.
    Ssp {
        /// Scenario file (TOML).
        scenario: PathBuf,
        /// Output file (default `dist/<scenario name>.ssp`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The visync-fmu shared library (default: next to this executable).
        #[arg(long)]
        library: Option<PathBuf>,
    },
}

const LIB_NAME: &str = "libvisync_fmu.so";

/// The shared library: `--library`, else next to the running `visync`.
pub(crate) fn library(arg: Option<PathBuf>) -> anyhow::Result<(PathBuf, Vec<u8>)> {
    let path = match arg {
        Some(p) => p,
        None => std::env::current_exe()
            .context("cannot locate the running executable")?
            .parent()
            .map(|d| d.join(LIB_NAME))
            .unwrap_or_else(|| PathBuf::from(LIB_NAME)),
    };
    if !path.is_file() {
        bail!(
            "the FMU shared library {} does not exist: run `cargo build --release -p visync-fmu` (or pass --library PATH)",
            path.display()
        );
    }
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok((path, bytes))
}

/// Write the network FMU of `model` (validated from `scenario_text`, which
/// is embedded as its resource) to `out`; returns its GUID. `library`:
/// `--library`, else next to the running `visync`.
pub fn write_network(
    model: &Model,
    scenario_text: &[u8],
    library_path: Option<PathBuf>,
    out: &Path,
) -> anyhow::Result<String> {
    let (_, bytes) = library(library_path)?;
    let (xml, guid) = visync_fmu::network_description(model);
    write_fmu(
        out,
        &FmuFiles {
            model_identifier: &model_identifier(model),
            model_description: &xml,
            library: &bytes,
            resources: vec![(SCENARIO_RESOURCE.to_string(), scenario_text.to_vec())],
        },
    )
    .with_context(|| format!("cannot write {}", out.display()))?;
    Ok(guid)
}

fn report(out: &Path, guid: &str) {
    println!("wrote {} (GUID {guid})", out.display());
}

pub fn main(args: FmuArgs) -> anyhow::Result<std::process::ExitCode> {
    match args.kind {
        FmuKind::Agent { out, library: lib } => {
            let (_, bytes) = library(lib)?;
            let (xml, guid) = visync_fmu::agent_description();
            write_fmu(
                &out,
                &FmuFiles {
                    model_identifier: visync_fmu::agent::MODEL_NAME,
                    model_description: &xml,
                    library: &bytes,
                    resources: vec![],
                },
            )
            .with_context(|| format!("cannot write {}", out.display()))?;
            report(&out, &guid);
        }
        FmuKind::Network {
            scenario,
            out,
            library: lib,
        } => {
            let (model, text) = crate::run::load_model_text(&scenario)?;
            let text = text.into_bytes();
            let out =
                out.unwrap_or_else(|| PathBuf::from("dist").join(format!("{}.fmu", model.name)));
            let guid = write_network(&model, &text, lib, &out)?;
            report(&out, &guid);
        }
        FmuKind::Body {
            scenario,
            body,
            out,
            library: lib,
        } => {
            let model = crate::run::load_model(&scenario)?;
            let text = std::fs::read(&scenario)?;
            let i = visync_fmu::body::body_index(&model, body)
                .map_err(|m| anyhow::anyhow!("{}: --body {body}: {m}", scenario.display()))?;
            let (_, bytes) = library(lib)?;
            let out = out.unwrap_or_else(|| {
                PathBuf::from("dist").join(format!(
                    "{}.fmu",
                    visync_fmu::body::body_identifier(&model, i)
                ))
            });
            let fmu = visync_fmu::ssp::body_fmu(&model, i, &text, &bytes)?;
            visync_fmu::package::create_parent(&out)
                .and_then(|_| std::fs::write(&out, fmu))
                .with_context(|| format!("cannot write {}", out.display()))?;
            report(&out, &visync_fmu::body::description(&model, i).1);
        }
        FmuKind::Ssp {
            scenario,
            out,
            library: lib,
        } => {
            let model = crate::run::load_model(&scenario)?;
            let text = std::fs::read(&scenario)?;
            let (_, bytes) = library(lib)?;
            let out =
                out.unwrap_or_else(|| PathBuf::from("dist").join(format!("{}.ssp", model.name)));
            visync_fmu::ssp::write_ssp(&out, &model, &text, &bytes)
                .with_context(|| format!("cannot write {}", out.display()))?;
            println!(
                "wrote {} ({} body FMUs, {} connections)",
                out.display(),
                model.bodies.len(),
                12 * model.edges.len()
            );
        }
    }
    Ok(std::process::ExitCode::SUCCESS)
}
