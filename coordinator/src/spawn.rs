//! `visync spawn` (not built yet: see the open issue).

#[derive(clap::Args)]
pub struct SpawnArgs {
    /// Arguments (placeholder).
    #[arg(trailing_var_arg = true)]
    pub rest: Vec<String>,
}

pub fn main(_args: SpawnArgs) -> anyhow::Result<std::process::ExitCode> {
    anyhow::bail!("`visync spawn` is not implemented yet")
}
