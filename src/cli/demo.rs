//! `gazegate demo`

use std::process::ExitCode;

/// Arguments of `gazegate demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {}

/// Run the demo.
pub fn run(_args: DemoArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("the demo is being built")
}
