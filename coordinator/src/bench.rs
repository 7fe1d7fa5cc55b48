//! `visync bench`: cost per edge-step and scaling with the number of bodies.

#[derive(clap::Args)]
pub struct BenchArgs {}

pub fn main(_args: BenchArgs) -> anyhow::Result<std::process::ExitCode> {
    anyhow::bail!("not yet")
}
