//! `visync gains` (not built yet: see the open issue).

#[derive(clap::Args)]
pub struct GainsArgs {
    /// Arguments (placeholder).
    #[arg(trailing_var_arg = true)]
    pub rest: Vec<String>,
}

pub fn main(_args: GainsArgs) -> anyhow::Result<std::process::ExitCode> {
    anyhow::bail!("`visync gains` is not implemented yet")
}
