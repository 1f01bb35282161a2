//! `gazegate dataset ...`

use std::process::ExitCode;

use clap::Subcommand;

/// Dataset subcommands.
#[derive(Debug, Subcommand)]
pub enum DatasetCommand {}

/// Run a dataset subcommand.
pub fn run(cmd: DatasetCommand) -> anyhow::Result<ExitCode> {
    match cmd {}
}
