//! `visync fmu` (not built yet: see the open issue).

#[derive(clap::Args)]
pub struct FmuArgs {
    /// Arguments (placeholder).
    #[arg(trailing_var_arg = true)]
    pub rest: Vec<String>,
}

pub fn main(_args: FmuArgs) -> anyhow::Result<std::process::ExitCode> {
    anyhow::bail!("`visync fmu` is not implemented yet")
}
