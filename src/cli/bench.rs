//! `gazegate bench`

use std::process::ExitCode;

/// Arguments of `gazegate bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {}

/// Run benchmarks.
pub fn run(_args: BenchArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("benchmarks are being built")
}
