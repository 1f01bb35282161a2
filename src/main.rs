//! `gazegate`: one binary, one subcommand per part of the system (SPEC "Layout").
//!
//! Each subcommand lives in `src/cli/<name>.rs` with its clap arguments and a `run` function
//! returning the process exit code; libraries never print, this binary does.

mod cli;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Gaze-gated vision for an active back-support exoskeleton.
#[derive(Debug, Parser)]
#[command(name = "gazegate", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Dataset tooling: check, stats, synthetic scenes, COCO import, loader preview.
    #[command(subcommand)]
    Dataset(cli::dataset::DatasetCommand),
    /// The main job: run the whole chain on built-in synthetic data and write a report.
    Demo(cli::demo::DemoArgs),
    /// YOLOv9 networks and checkpoints: layer table, parameters, GFLOPs, load report.
    #[command(subcommand)]
    Model(cli::model::ModelCommand),
    /// The project's benchmarks, with min / median / max over repeats.
    Bench(cli::bench::BenchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let outcome = match cli.command {
        Command::Dataset(cmd) => cli::dataset::run(cmd),
        Command::Demo(args) => cli::demo::run(args),
        Command::Model(cmd) => cli::model::run(cmd),
        Command::Bench(args) => cli::bench::run(args),
    };
    match outcome {
        Ok(code) => code,
        Err(err) => {
            if is_broken_pipe(&err) {
                return ExitCode::SUCCESS;
            }
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}

/// A closed stdout (`gazegate dataset check --json | head`) is not a failure.
fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}
