//! `warpfit info` (INTERFACE.md). Being written.

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("'info' is not available in this build yet")
}
