//! `visync campaign` (not built yet: see the open issue).

#[derive(clap::Args)]
pub struct CampaignArgs {
    /// Arguments (placeholder).
    #[arg(trailing_var_arg = true)]
    pub rest: Vec<String>,
}

pub fn main(_args: CampaignArgs) -> anyhow::Result<std::process::ExitCode> {
    anyhow::bail!("`visync campaign` is not implemented yet")
}
