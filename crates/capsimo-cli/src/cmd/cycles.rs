//! `capsimo cycles`: list the built-in drive cycles.

/// Arguments of `capsimo cycles`.
#[derive(clap::Args)]
pub struct Args {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("the cycle library is being written")
}
