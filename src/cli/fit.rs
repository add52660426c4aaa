//! `warpfit fit` (INTERFACE.md). Being written.

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("'fit' is not available in this build yet")
}
