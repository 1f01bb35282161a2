//! `gazegate gate-eval RECORDING...`: the gate per recording (SPEC section 5), what the wearer
//! feels: each recording's gate timeline, from a model run through the service in process or
//! from timelines `replay` wrote, scored against when a carton was really held (onset,
//! premature, late release, never off, missed), with a table, `scores.json` and a timeline
//! figure per recording with the holds marked. Exit code 1 when any recording is not clean.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use gazegate_recording::Recording;
use gazegate_recording::truth::GraspTruth;
use gazegate_replay::score::{self, CleanRule, RecordingScore};
use gazegate_replay::{StreamOptions, Timeline};

use crate::cli::replay::GateFlags;

/// Arguments of `gazegate gate-eval`.
#[derive(Debug, clap::Args)]
pub struct GateEvalArgs {
    /// Recording folders (any layout `replay` reads), or folders holding recording folders.
    #[arg(required = true)]
    pub recordings: Vec<PathBuf>,
    /// Run this detector through the gate service in process: an ONNX export, or a checkpoint
    /// (exported here at --imgsz).
    #[arg(
        long,
        required_unless_present = "timelines",
        conflicts_with = "timelines"
    )]
    pub model: Option<PathBuf>,
    /// Score timelines `gazegate replay` already wrote instead: `DIR/<recording folder>.csv`.
    #[arg(long)]
    pub timelines: Option<PathBuf>,
    /// The truth of a single recording: a `grasp_s,release_s` CSV, one row per hold (default:
    /// the recording's own, from Pupil Labs `events.csv` or `dataset record`'s phases).
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Input size at which a checkpoint --model is exported (320: the recommended checkpoint,
    /// trained at 256, is served best there).
    #[arg(long, default_value_t = 320)]
    pub imgsz: usize,
    /// Model instances (and recordings streamed at once).
    #[arg(long, default_value_t = 2)]
    pub instances: usize,
    /// Output folder (default: runs/gate/eval, numbered when it exists).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The latest clean onset after the grasp, seconds.
    #[arg(long, default_value_t = CleanRule::default().max_onset_s)]
    pub max_onset_s: f64,
    /// The latest clean end after the release, seconds.
    #[arg(long, default_value_t = CleanRule::default().max_late_s)]
    pub max_late_s: f64,
    /// The gate's parameters.
    #[command(flatten)]
    pub gate: GateFlags,
}

/// One recording to score.
pub(crate) struct Case {
    pub(crate) name: String,
    pub(crate) recording: Recording,
    pub(crate) truth: GraspTruth,
}

/// Run `gazegate gate-eval`.
pub fn run(args: GateEvalArgs) -> anyhow::Result<ExitCode> {
    let rule = CleanRule {
        max_onset_s: args.max_onset_s,
        max_late_s: args.max_late_s,
    };
    anyhow::ensure!(
        rule.max_onset_s > 0.0 && rule.max_late_s > 0.0,
        "--max-onset-s and --max-late-s must be positive"
    );
    let cases = cases(&args.recordings, args.truth.as_deref())?;
    let sources: Vec<String> = cases
        .iter()
        .map(|c| format!("{}: {}", c.name, c.truth.source))
        .collect();
    println!("truth: {}", sources.join("; "));
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| gazegate_train::next_run_dir(Path::new("runs/gate"), "eval"));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let timelines = match (&args.model, &args.timelines) {
        (Some(model), _) => {
            let scratch = tempfile::tempdir()?;
            let onnx = crate::cli::served::onnx_model(model, args.imgsz, scratch.path())?;
            let options = StreamOptions {
                params: args.gate.params(),
                ..Default::default()
            };
            println!(
                "streaming {} recordings through the gate service ({}) in process",
                cases.len(),
                onnx.display()
            );
            served_timelines(&onnx, &cases, &options, args.instances)?
        }
        (None, Some(dir)) => cases
            .iter()
            .map(|c| {
                let path = dir.join(format!("{}.csv", c.name));
                gazegate_replay::timeline::read_csv(&path, c.recording.layout)
                    .with_context(|| format!("the timeline of {}", c.name))
            })
            .collect::<anyhow::Result<_>>()?,
        (None, None) => unreachable!("clap requires --model or --timelines"),
    };
    let scores = score_all(&cases, &timelines, rule, &out, args.model.is_some())?;
    print!("{}", score::table(&scores));
    let report = Report {
        rule,
        model: args.model.as_ref().map(|p| p.display().to_string()),
        imgsz: args.model.as_ref().map(|_| args.imgsz),
        aggregate: score::aggregate(&scores),
        recordings: &scores,
    };
    report.write(&out)?;
    println!(
        "wrote scores.json, table.txt and a timeline figure per recording to {}",
        out.display()
    );
    Ok(if scores.iter().all(|s| s.clean) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// What `scores.json` holds.
#[derive(serde::Serialize)]
pub struct Report<'a> {
    /// What counted as clean.
    pub rule: CleanRule,
    /// The model run, if one was.
    pub model: Option<String>,
    /// Its input size, for a checkpoint.
    pub imgsz: Option<usize>,
    /// Over all recordings.
    pub aggregate: score::Aggregate,
    /// Each recording.
    pub recordings: &'a [RecordingScore],
}

impl Report<'_> {
    /// `scores.json` and `table.txt` into `out`.
    pub fn write(&self, out: &Path) -> anyhow::Result<()> {
        gazegate_report::write_atomic(
            out.join("scores.json"),
            serde_json::to_string_pretty(self)? + "\n",
        )?;
        gazegate_report::write_atomic(out.join("table.txt"), score::table(self.recordings))?;
        Ok(())
    }
}

/// The recordings named, folders of recordings expanded, each with its truth.
pub(crate) fn cases(paths: &[PathBuf], truth: Option<&Path>) -> anyhow::Result<Vec<Case>> {
    let mut folders = Vec::new();
    for p in paths {
        if is_recording(p) {
            folders.push(p.clone());
            continue;
        }
        let mut inner: Vec<PathBuf> = std::fs::read_dir(p)
            .with_context(|| format!("{}: not a recording folder", p.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|c| c.is_dir() && is_recording(c))
            .collect();
        if inner.is_empty() {
            // Let the reader say what it looked for.
            gazegate_recording::open(p)?;
        }
        inner.sort();
        folders.extend(inner);
    }
    if truth.is_some() && folders.len() != 1 {
        bail!(
            "--truth describes one recording; {} were given (each recording carries its own, or score them one at a time)",
            folders.len()
        );
    }
    folders
        .into_iter()
        .map(|dir| {
            let recording = gazegate_recording::open(&dir)?;
            let truth = gazegate_recording::truth::find(&recording, truth)?.with_context(|| {
                format!(
                    "{}: the recording has no grasp / release truth of its own ({}); pass --truth FILE.csv with grasp_s,release_s rows",
                    dir.display(),
                    recording.layout.name()
                )
            })?;
            let name = dir
                .file_name()
                .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned());
            Ok(Case {
                name,
                recording,
                truth,
            })
        })
        .collect()
}

fn is_recording(dir: &Path) -> bool {
    gazegate_recording::open(dir).is_ok()
}

/// Every case's timeline from the service in process on `onnx`, `instances` recordings at a
/// time.
pub(crate) fn served_timelines(
    onnx: &Path,
    cases: &[Case],
    options: &StreamOptions,
    instances: usize,
) -> anyhow::Result<Vec<Timeline>> {
    let recordings: Vec<Recording> = cases.iter().map(|c| c.recording.clone()).collect();
    let setup = crate::cli::served::ServiceSetup {
        instances: Some(instances),
        ..Default::default()
    };
    crate::cli::served::with_service(onnx, &setup, |rt, grpc| {
        crate::cli::served::replay_all(rt, grpc, &recordings, options, instances)
            .into_iter()
            .zip(cases)
            .map(|(t, c)| t.with_context(|| format!("replaying {}", c.name)))
            .collect()
    })
}

/// Score each case's timeline, drawing its figure (and, for a served one, writing its CSV) into
/// `out/timelines/`.
pub(crate) fn score_all(
    cases: &[Case],
    timelines: &[Timeline],
    rule: CleanRule,
    out: &Path,
    write_csv: bool,
) -> anyhow::Result<Vec<RecordingScore>> {
    let dir = out.join("timelines");
    std::fs::create_dir_all(&dir)?;
    cases
        .iter()
        .zip(timelines)
        .map(|(case, timeline)| {
            if write_csv {
                let csv = dir.join(format!("{}.csv", case.name));
                gazegate_replay::timeline::write_csv(timeline, &csv)?;
            }
            let png = dir.join(format!("{}.png", case.name));
            gazegate_replay::timeline::write_png(timeline, &case.name, &case.truth.holds, &png)?;
            Ok(score::score_truth(
                &case.name,
                &score::levels(timeline),
                &case.truth,
                rule,
            ))
        })
        .collect()
}
