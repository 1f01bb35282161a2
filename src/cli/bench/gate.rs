//! `gazegate bench gate`: the gate per recording over recordings no test and no training set
//! uses (seeds from [`MAIN_SEED`] and [`HELD_OUT_SEED`], varied tasks: the hands by a carton that
//! is not held, the gaze leaving before the release, a carton put down in view, two cartons,
//! other timings and looks), each detector run through the gate service in process at each
//! input size, scored per recording (`gazegate_replay::score`).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use gazegate_replay::StreamOptions;
use gazegate_replay::score::{self, CleanRule, RecordingScore};
use gazegate_synth::randomize::Style;
use gazegate_synth::recording::{Task, benchmark_tasks};
use serde_json::json;

use crate::cli::gate_eval::{Case, score_all, served_timelines};
use crate::cli::replay::GateFlags;

/// The first seed of the main set's recordings (reserved for this benchmark: no test, demo or
/// training set records from 1000 to 1999).
pub const MAIN_SEED: u64 = 1000;
/// The first seed of the held-out look's recordings (reserved: 2000 to 2999).
pub const HELD_OUT_SEED: u64 = 2000;

/// Settings of `gazegate bench gate`.
#[derive(Debug, Clone, Args)]
pub struct GateBenchArgs {
    // Explicit ids: clap names an argument by its field, and `bench serve`'s own `imgsz` would
    // otherwise take these values.
    /// gate: a detector to score, `NAME=PATH` (an ONNX export, a checkpoint, or the name of one
    /// the binary carries); repeatable. Default: the recommended checkpoint the binary carries.
    #[arg(id = "gate_models", long = "gate-model", value_name = "NAME=PATH")]
    pub models: Vec<String>,
    /// gate: input sizes at which each checkpoint is exported and served (default: 320, the
    /// recommended checkpoint's serving size).
    #[arg(
        id = "gate_imgsz",
        long = "gate-imgsz",
        value_delimiter = ',',
        default_value = "320"
    )]
    pub imgsz: Vec<usize>,
    /// gate: recordings per set (the main set, and as many of the held-out look).
    #[arg(id = "gate_recordings", long = "gate-recordings", default_value_t = 20)]
    pub recordings: usize,
    /// gate: keep the recordings in this folder (reused when already there) instead of a
    /// temporary one.
    #[arg(id = "gate_data", long = "gate-data", value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// gate: write each recording's timeline (CSV and figure) under this folder.
    #[arg(id = "gate_out", long = "gate-out", value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// gate: the session's gate parameters.
    #[command(flatten)]
    pub gate: GateFlags,
}

/// Run the gate benchmark; writes its JSON (own shape: a summary row per detector, set and size,
/// and a row per recording) to `json` when given.
pub fn run(args: &GateBenchArgs, json_out: Option<&Path>) -> anyhow::Result<()> {
    let machine = gazegate_report::bench::Machine::detect();
    let scratch = tempfile::tempdir()?;
    let data = args
        .data
        .clone()
        .unwrap_or_else(|| scratch.path().join("recordings"));
    let sets = [
        ("main", benchmark_tasks(args.recordings, MAIN_SEED, None)),
        (
            "held-out",
            benchmark_tasks(args.recordings, HELD_OUT_SEED, Some(Style::HeldOut)),
        ),
    ];
    for (_, tasks) in &sets {
        record_missing(tasks, &data)?;
    }
    let models = models(&args.models)?;
    let rule = CleanRule::default();
    let options = StreamOptions {
        params: args.gate.params(),
        ..Default::default()
    };
    let (mut summary, mut rows) = (Vec::new(), Vec::new());
    for (name, path) in &models {
        for &imgsz in &args.imgsz {
            let onnx = crate::cli::served::onnx_model(path, imgsz, scratch.path())?;
            for (set, tasks) in &sets {
                let cases = cases(tasks, &data)?;
                let timelines = served_timelines(&onnx, &cases, &options, 2)?;
                let out = args.out.as_ref().map_or_else(
                    || scratch.path().join("out"),
                    |o| o.join(format!("{name}-{imgsz}-{set}")),
                );
                let scores = score_all(&cases, &timelines, rule, &out, true)?;
                let latency: Vec<f64> = timelines
                    .iter()
                    .flat_map(|t| t.rows.iter().map(|r| r.decision.latency_ms))
                    .collect();
                println!("gate/{name}/{imgsz}/{set}:");
                print!("{}", score::table(&scores));
                summary.push(summary_row(name, imgsz, set, &scores, &latency));
                rows.extend(
                    scores
                        .iter()
                        .zip(tasks)
                        .map(|(s, t)| recording_row(name, imgsz, set, t, s)),
                );
            }
        }
    }
    if let Some(path) = json_out {
        let doc = json!({
            "machine": machine,
            "settings": {
                "rule": rule,
                "gate": format!("{:?}", options.params),
                "recordings_per_set": args.recordings,
                "main": format!("seeds {MAIN_SEED}.. (reserved), tasks in turn, every third in the wide randomised look"),
                "held-out": format!("seeds {HELD_OUT_SEED}.. (reserved), the held-out look (colours and casts no training set shows)"),
                "streaming": "replay --fast through the service in process, 2 model instances, 2 recordings at a time",
            },
            "summary": summary,
            "recordings": rows,
        });
        gazegate_report::write_atomic(path, serde_json::to_string_pretty(&doc)? + "\n")?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

/// Record each task into `dir/<task name>` unless it is there already.
pub(crate) fn record_missing(tasks: &[Task], dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    for task in tasks {
        let out = dir.join(task.name());
        if !out.join(gazegate_recording::format::FRAMES_CSV).is_file() {
            gazegate_synth::recording::record(&task.recording(), &out, &|_| {})
                .with_context(|| format!("recording {}", task.name()))?;
        }
    }
    Ok(())
}

pub(crate) fn cases(tasks: &[Task], dir: &Path) -> anyhow::Result<Vec<Case>> {
    tasks
        .iter()
        .map(|t| {
            let path = dir.join(t.name());
            let recording = gazegate_recording::open(&path)?;
            let truth = gazegate_recording::truth::find(&recording, None)?
                .context("a recorded task has its phases")?;
            Ok(Case {
                name: t.name(),
                recording,
                truth,
            })
        })
        .collect()
}

/// `NAME=PATH` pairs (PATH a file or the name of a checkpoint the binary carries), or the
/// recommended checkpoint.
fn models(specs: &[String]) -> anyhow::Result<Vec<(String, PathBuf)>> {
    use crate::cli::pretrained::{RECOMMENDED, resolve};
    if specs.is_empty() {
        return Ok(vec![(RECOMMENDED.into(), resolve(Path::new(RECOMMENDED))?)]);
    }
    specs
        .iter()
        .map(|s| {
            let (name, path) = s
                .split_once('=')
                .filter(|(n, _)| !n.is_empty())
                .with_context(|| format!("--gate-model {s}: expected NAME=PATH"))?;
            let path = resolve(Path::new(path)).with_context(|| format!("--gate-model {s}"))?;
            Ok((name.to_string(), path))
        })
        .collect()
}

fn summary_row(
    model: &str,
    imgsz: usize,
    set: &str,
    scores: &[RecordingScore],
    latency: &[f64],
) -> serde_json::Value {
    let a = score::aggregate(scores);
    let mut lat = latency.to_vec();
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| {
        lat.get(((lat.len() as f64 - 1.0) * p).round() as usize)
            .copied()
    };
    json!({
        "model": model, "imgsz": imgsz, "set": set,
        "clean": a.clean, "recordings": a.recordings,
        "with_premature": a.with_premature, "premature_s": a.premature_s,
        "never_off": a.never_off, "missed": a.missed,
        "onset_median_s": a.onset_median_s, "onset_max_s": a.onset_max_s,
        "late_median_s": a.late_median_s, "late_max_s": a.late_max_s,
        "dropout_s": a.dropout_s,
        "latency_p50_ms": q(0.5), "latency_p99_ms": q(0.99),
    })
}

fn recording_row(
    model: &str,
    imgsz: usize,
    set: &str,
    task: &Task,
    s: &RecordingScore,
) -> serde_json::Value {
    let onset = s
        .holds
        .iter()
        .map(|h| h.onset_s)
        .reduce(|a, b| a.zip(b).map(|(a, b)| a.max(b)));
    json!({
        "model": model, "imgsz": imgsz, "set": set,
        "recording": s.name, "task": task.kind.name(),
        "clean": s.clean,
        "onset_s": onset.flatten(),
        "premature_s": s.holds.iter().map(|h| h.premature_s).sum::<f64>() + s.on_without_hold_s,
        "late_s": (!s.never_off).then(|| s.holds.iter().map(|h| h.late_s).fold(0.0, f64::max)),
        "never_off": s.never_off,
        "failures": s.failures.join("; "),
    })
}
