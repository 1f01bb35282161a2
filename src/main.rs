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
    /// Datasets: check, stats, synth, record, extract, split, merge, import-coco, preview.
    #[command(subcommand)]
    Dataset(cli::dataset::DatasetCommand),
    /// The main job: run the whole chain on built-in synthetic data and write a report.
    Demo(cli::demo::DemoArgs),
    /// Questionnaire statistics of a user study: descriptives, Friedman + Kendall's W, Wilcoxon
    /// signed-rank with Holm correction and rank-biserial r, a means plot.
    Study(cli::study::StudyArgs),
    /// YOLOv9 networks and checkpoints: layer table, parameters, GFLOPs, load report.
    #[command(subcommand)]
    Model(cli::model::ModelCommand),
    /// The project's benchmarks, with min / median / max over repeats.
    Bench(Box<cli::bench::BenchArgs>),
    /// Score a detector on a labelled split: per-class P, R, F1 at the best-F1 confidence,
    /// mAP50, mAP50-95, confusion matrix, PR and F1 curves.
    Eval(cli::eval::EvalArgs),
    /// Run the exoskeleton control loop against a simulated or UDP-connected device.
    Control(cli::control::ControlArgs),
    /// Simulate the stooping task: posture-only (EC2) vs vision-gated (EC3) assistance.
    Sim(cli::sim::SimArgs),
    /// Compute posture thresholds from an encoder log and store them in a user profile.
    Calibrate(cli::calibrate::CalibrateArgs),
    /// Serve a simulated motor board over UDP on loopback (for `control --device udp://...`).
    BoardSim(cli::board_sim::BoardSimArgs),
    /// Export a checkpoint as ONNX (fused, opset 17, decoding inside, Ultralytics metadata).
    Export(cli::export::ExportArgs),
    /// Detect objects in images with an ONNX model (or a checkpoint): JSON lines, annotated copies.
    Predict(cli::predict::PredictArgs),
    /// Train or fine-tune YOLOv9 (Ultralytics recipe) into runs/train/<name>; resumable.
    Train(cli::train::TrainArgs),
    /// The gaze-gate service: HTTP, WebSocket and gRPC over an ONNX model.
    Serve(cli::serve::ServeArgs),
    /// Stream a recording (Tobii Glasses 3, Pupil Labs, dataset record/synth) through the service's
    /// gRPC API at its own rates; gate timeline CSV and PNG, optional annotated frames or video.
    Replay(cli::replay::ReplayArgs),
    /// The gate per recording: score gate timelines (from a model run through the service in
    /// process, or from `replay`) against when a carton was really held: onset, premature
    /// assistance, late release, never off, missed grasps.
    GateEval(cli::gate_eval::GateEvalArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let outcome = match cli.command {
        Command::Dataset(cmd) => cli::dataset::run(cmd),
        Command::Demo(args) => cli::demo::run(args),
        Command::Study(args) => cli::study::run(args),
        Command::Model(cmd) => cli::model::run(cmd),
        Command::Bench(args) => cli::bench::run(*args),
        Command::Eval(args) => cli::eval::run(args),
        Command::Control(args) => cli::control::run(args),
        Command::Sim(args) => cli::sim::run(args),
        Command::Calibrate(args) => cli::calibrate::run(args),
        Command::BoardSim(args) => cli::board_sim::run(args),
        Command::Export(args) => cli::export::run(args),
        Command::Predict(args) => cli::predict::run(args),
        Command::Train(args) => cli::train::run(args),
        Command::Serve(args) => cli::serve::run(args),
        Command::Replay(args) => cli::replay::run(args),
        Command::GateEval(args) => cli::gate_eval::run(args),
    };
    match outcome {
        Ok(code) => code,
        Err(err) => {
            if is_broken_pipe(&err) {
                return ExitCode::SUCCESS;
            }
            eprintln!("error: {}", error_chain(&err));
            ExitCode::from(2)
        }
    }
}

/// The error and its causes joined with `: `, leaving out a cause whose text the message already
/// carries (library errors print their source inline, so `{:#}` would say it twice).
fn error_chain(err: &anyhow::Error) -> String {
    let mut message = String::new();
    for cause in err.chain() {
        let text = cause.to_string();
        if message.contains(&text) {
            continue;
        }
        if !message.is_empty() {
            message.push_str(": ");
        }
        message.push_str(&text);
    }
    message
}

/// A closed stdout (`gazegate dataset check --json | head`) is not a failure.
fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// clap's own consistency checks: two flattened option groups naming an argument alike (say
    /// `bench serve`'s `imgsz` and `bench gate`'s) would silently share its values.
    #[test]
    fn the_command_line_is_consistent() {
        super::Cli::command().debug_assert();
    }
}
