//! `gazegate demo`: the main job on built-in synthetic data (SPEC section 8), saying what it is
//! doing while it runs: synthetic scenes -> check -> stats -> loader preview -> a short fine-tune
//! of the built-in pretrained yolov9-t (or a run from scratch) -> the paper's evaluation table ->
//! ONNX export -> a synthetic eye-tracker recording -> the gate service on loopback, the
//! recording streamed through its gRPC API and the controller's client following its decisions
//! (EC3 live) -> the EC2 vs EC3 stooping comparison -> `report/index.html`.
//!
//! Each model stage runs the same subcommand a user would type (its command line is printed), so
//! the demo doubles as a worked example of the CLI.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use gazegate_dataset::{
    AugmentConfig, DataConfig, ImageCheck, Loader, LoaderConfig, Mosaic, Split, check_dataset,
    size_histogram_text, summary_table, write_preview,
};
use gazegate_synth::{SynthConfig, synthesize};
use indicatif::{ProgressBar, ProgressStyle};

pub(crate) mod live;
mod report;

/// Marks a folder as the demo's own, so a rerun may replace it (and nothing else).
const MARKER: &str = ".gazegate-demo";

/// Arguments of `gazegate demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Folder for everything the demo writes (replaced on a rerun; a foreign non-empty folder is
    /// refused).
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// A smaller, faster run.
    #[arg(long)]
    pub quick: bool,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Checkpoint to fine-tune (anything `gazegate train --weights` reads, the names of the
    /// checkpoints the binary carries included). Default: the recommended one
    /// (`assets/pretrained/`), as `train` starts from it.
    #[arg(long, conflicts_with = "from_scratch")]
    pub weights: Option<PathBuf>,
    /// Train from random weights instead of fine-tuning (with the demo's few epochs the detector
    /// then finds little and the served gate stays off).
    #[arg(long)]
    pub from_scratch: bool,
}

/// The share of stage 1's scenes in the wide randomised look, as the gate benchmark's recordings
/// (every third): a fine-tune on the plain look alone forgets the others.
const WIDE_SHARE: f32 = 0.33;

/// Run the demo.
pub fn run(args: DemoArgs) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    // A checkpoint the binary carries may be named; a bad one should fail now, not after
    // minutes of synthesis at the training stage.
    let weights = args
        .weights
        .as_deref()
        .map(super::pretrained::resolve)
        .transpose()?;
    if let Some(w) = &weights {
        gazegate_models::read_checkpoint(w)
            .with_context(|| format!("--weights {}", w.display()))?;
    }
    prepare_out(&args.out)?;
    let images = if args.quick { 150 } else { 600 };
    let data_dir = args.out.join("data");

    stage(1, "synthesizing egocentric pick-and-place scenes");
    let (images_text, seed_text) = (images.to_string(), args.seed.to_string());
    let wide_share_text = WIDE_SHARE.to_string();
    command(
        "dataset synth",
        &[
            "--out",
            path(&data_dir),
            "--images",
            &images_text,
            "--seed",
            &seed_text,
            "--mix",
            "recording",
            "--randomize",
            "wide",
            "--randomize-share",
            &wide_share_text,
        ],
    );
    let bar = ProgressBar::new(images as u64).with_style(
        ProgressStyle::with_template("      {bar:40} {pos}/{len} images {per_sec}")
            .expect("valid template"),
    );
    let synth = synthesize(
        &SynthConfig {
            images,
            seed: args.seed,
            width: 640,
            height: 480,
            // The scenes the gate decides on: what a recording's phases show (the carton eyed,
            // reached for, held, let go).
            mix: gazegate_synth::SceneMix::Recording,
            randomize: Some(gazegate_synth::randomize::Style::Wide),
            randomize_share: WIDE_SHARE,
            ..Default::default()
        },
        &data_dir,
        &|done| bar.set_position(done as u64),
    )?;
    bar.finish_and_clear();
    println!(
        "      {} images ({} train, {} val), {} grasped and {} not-grasped boxes, gaze on a box in {} frames",
        synth.images,
        synth.train_images,
        synth.val_images,
        synth.boxes_per_class[0],
        synth.boxes_per_class[1],
        synth.gaze_on_box
    );

    stage(
        2,
        "checking the dataset (every image decoded, every label line parsed)",
    );
    let data = DataConfig::load(data_dir.join("data.yaml"))?;
    let report = check_dataset(&data, ImageCheck::Decode)?;
    let check_text = crate::cli::dataset::check_text(&report);
    gazegate_report::write_atomic(args.out.join("check.txt"), &check_text)?;
    print_indented(&summary_table(&report));
    println!(
        "      {} errors, {} warnings",
        report.errors(),
        report.warnings()
    );
    if report.errors() > 0 {
        bail!(
            "the synthetic dataset has errors: see {}",
            args.out.join("check.txt").display()
        );
    }

    stage(3, "dataset statistics");
    print_indented(&size_histogram_text(&report));

    stage(
        4,
        "loader preview (mosaic + affine + HSV + flip, as training sees it)",
    );
    let config = LoaderConfig {
        imgsz: 320,
        batch_size: 16,
        seed: args.seed,
        augment: Some(AugmentConfig::default()),
        ..Default::default()
    };
    let (loader, _) = Loader::from_split(&data, Split::Train, config)?;
    let preview = args.out.join("preview.png");
    write_preview(&loader, &data.names, 16, 0, Mosaic::On, &preview)
        .context("writing the preview")?;
    println!("      wrote {}", preview.display());

    let plan = Plan::new(args.quick);
    let train_dir = args.out.join("train");
    let start = match (&weights, args.from_scratch) {
        (_, true) => None,
        (Some(w), false) => Some(w.clone()),
        (None, false) => {
            // The recommended checkpoint, as `train` starts from it, copied beside the run.
            let built_in = args.out.join("pretrained.safetensors");
            let name = super::pretrained::RECOMMENDED;
            let recommended = super::pretrained::embedded(name).expect("the binary carries it");
            gazegate_report::write_atomic(&built_in, recommended.bytes)?;
            Some(built_in)
        }
    };
    let what = match &start {
        None => "training yolov9-t from scratch".to_string(),
        Some(w) => format!("fine-tuning {}", w.display()),
    };
    stage(
        5,
        &format!("{what} ({} epochs at {} px)", plan.epochs, plan.imgsz),
    );
    let data_yaml = data_dir.join("data.yaml");
    let best = train_stage(&data_yaml, start.as_deref(), &plan, args.seed, &train_dir)?;

    stage(6, "evaluating on the held-out split (the paper's table)");
    let eval_dir = args.out.join("eval");
    eval_stage(&best, &data_yaml, plan.imgsz, &eval_dir)?;

    stage(
        7,
        &format!(
            "exporting the fused model to ONNX at {} px, the size it is served at",
            plan.serve_imgsz
        ),
    );
    let onnx = args.out.join("model.onnx");
    export_stage(&best, plan.serve_imgsz, &onnx)?;

    stage(
        8,
        "recording a synthetic pick-and-place session (frames at 25 fps, gaze at 50 Hz)",
    );
    let recording = args.out.join("recording");
    let seed = args.seed.to_string();
    command(
        "dataset record",
        &["--out", path(&recording), "--seed", &seed],
    );
    let mut config = crate::cli::dataset::stoop_recording(0.8);
    config.seed = args.seed;
    crate::cli::dataset::record_with(&config, &recording)?;

    stage(
        9,
        "the gate service on loopback: the recording streamed through gRPC, the controller following its decisions",
    );
    let live_dir = args.out.join("live");
    live_stage(&onnx, &recording, &live_dir)?;
    // The demo runs the service in-process on free ports; by hand it takes three shells.
    println!("      to run this stage by hand, in three shells (the default ports):");
    command("serve", &["--model", path(&onnx)]);
    println!(
        "      $ curl -s -X POST http://127.0.0.1:8080/v1/sessions -H 'content-type: application/json' -d '{{}}'   # gives a session_id"
    );
    let by_hand = |f: &str| live_dir.join(f).display().to_string();
    let (control_log, timeline) = (
        by_hand("control-by-hand.csv"),
        by_hand("timeline-by-hand.csv"),
    );
    let grpc = "http://127.0.0.1:50051";
    let control = [
        "--server",
        grpc,
        "--session",
        "SESSION_ID",
        "--log",
        &control_log,
    ];
    command("control", &control);
    let replay = [
        path(&recording),
        "--server",
        grpc,
        "--session",
        "SESSION_ID",
        "--out",
        &timeline,
    ];
    command("replay", &replay);

    let gate_dir = args.out.join("gate");
    stage(
        10,
        &format!(
            "the gate per recording: {} more recordings the training never saw, each scored against when the carton was held",
            plan.gate_recordings
        ),
    );
    gate_stage(&onnx, plan.gate_recordings, &gate_dir)?;

    stage(
        11,
        "simulating the stooping task: EC2 (posture only) vs EC3 with the scripted gate, swept over gate latency and dropout",
    );
    let sim_dir = args.out.join("sim");
    command("sim", &["--out", path(&sim_dir), "--sweep"]);
    let study = gazegate_controller::run_study(
        &gazegate_controller::SimSetup::default(),
        &[
            gazegate_controller::Condition::Ec2,
            gazegate_controller::Condition::Ec3,
        ],
        Some(&gazegate_controller::GateSweep::default()),
        &sim_dir,
    )?;
    crate::cli::sim::print_metrics(&study.runs);
    if let Some(sweep) = &study.sweep {
        crate::cli::sim::print_sweep(sweep);
    }

    stage(12, "writing the report");
    let index = report::write(
        &args.out, &eval_dir, &train_dir, &live_dir, &gate_dir, &sim_dir,
    )?;
    println!("      wrote {}", index.display());

    println!(
        "\ndone in {:.1} s; everything is in {}",
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Stage 9: EC3 live against the served gate, EC2 simulated beside it, both written to `dir`
/// (`timeline.csv` / `.png`, `sim_ec2.csv`, `sim_ec3.csv`, `stooping.png`, `metrics.json`).
fn live_stage(onnx: &Path, recording: &Path, dir: &Path) -> anyhow::Result<()> {
    use gazegate_controller::{Condition, SimSetup, simulate, write_outputs};
    let setup = SimSetup::default();
    println!(
        "      one session, {} s of frames at 25 fps and gaze at 50 Hz, the 1 kHz loop on the wall clock",
        setup.task.events().end_s
    );
    let live = live::run(onnx, recording, &setup)?;
    std::fs::create_dir_all(dir)?;
    gazegate_replay::timeline::write_csv(&live.timeline, &dir.join("timeline.csv"))?;
    let truth = gazegate_recording::truth::find(&gazegate_recording::open(recording)?, None)?;
    gazegate_replay::timeline::write_png(
        &live.timeline,
        "the demo recording through the service",
        truth.as_ref().map_or(&[][..], |t| &t.holds[..]),
        &dir.join("timeline.png"),
    )?;
    let runs = [simulate(&setup, Condition::Ec2)?, live.run];
    write_outputs(dir, &runs)?;
    let [ec2, ec3] = &runs;
    let (rising, falling) = live.timeline.edges();
    let events = setup.task.events();
    let on_at: Vec<f64> = live
        .timeline
        .rows
        .iter()
        .filter(|r| r.decision.gate() == gazegate_api::v1::GateLevel::On)
        .map(|r| r.decision.timestamp_s)
        .collect();
    let metrics = serde_json::json!({
        "task": { "grasp_s": events.grasp_s, "release_s": events.release_s, "end_s": events.end_s },
        "service": {
            "grpc": live.grpc.to_string(),
            "frames": live.timeline.rows.len(),
            "gaze_samples_sent": live.timeline.gaze_sent.0,
            "rising_edges": rising,
            "falling_edges": falling,
            "frames_gate_on": on_at.len(),
            "first_gate_on_s": on_at.first(),
            "last_gate_on_s": on_at.last(),
            "frames_with_detections": live.timeline.rows.iter().filter(|r| !r.decision.detections.is_empty()).count(),
            "mean_latency_ms": live.timeline.mean_latency_ms(),
            "decisions_heard_by_controller": live.decisions_heard,
            "frames_sent": live.timeline.pace.frames_sent,
            "frames_dropped": live.timeline.pace.frames_dropped,
            "behind_real_time": live.timeline.pace.behind,
        },
        "evidence": live.audit,
        "ec2": ec2.metrics,
        "ec3_live": ec3.metrics,
    });
    gazegate_report::write_atomic(
        dir.join("metrics.json"),
        serde_json::to_string_pretty(&metrics)? + "\n",
    )?;
    let lag = |r: &gazegate_controller::SimRun| {
        r.metrics
            .grasp_to_assistance_lag_s
            .map_or("never".to_string(), |l| format!("{l:.3} s"))
    };
    println!(
        "      service: {} frames, {rising} rising / {falling} falling edges, mean latency {:.1} ms; controller heard {} decisions",
        live.timeline.rows.len(),
        live.timeline.mean_latency_ms(),
        live.decisions_heard
    );
    println!(
        "      grasp -> assistance lag: EC2 {}, EC3 (served gate) {}",
        lag(ec2),
        lag(ec3)
    );
    let m = &ec3.metrics;
    println!(
        "      EC3 (served gate): premature box assistance {} times, {:.3} s; late release {:.3} s; lift user torque peak {:.1} N m (EC2 {:.1})",
        m.premature_assistance_count,
        m.premature_assistance_s,
        m.late_release_s,
        m.lift_peak_user_nm,
        ec2.metrics.lift_peak_user_nm
    );
    println!(
        "      torque against the user's motion: EC2 peak {:.2} N m ({:.3} N m s), EC3 {:.2} N m ({:.3} N m s)",
        ec2.metrics.opposing_peak_nm,
        ec2.metrics.opposing_impulse_nm_s,
        m.opposing_peak_nm,
        m.opposing_impulse_nm_s
    );
    println!("      {}", live.timeline.pace.describe());
    let a = &live.audit;
    println!(
        "      at the controller: decision age {}; box term on stale evidence {:.3} s; posture-only fallback {:.3} s",
        a.age_at_arrival.map_or("-".into(), |t| format!(
            "{:.0} ms median, {:.0} ms p99, {:.0} ms max",
            t.p50_s * 1e3,
            t.p99_s * 1e3,
            t.max_s * 1e3
        )),
        a.stale_box_s,
        a.posture_only_s
    );
    println!("      wrote {}", dir.display());
    Ok(())
}

/// Sizes of the model stages: on 2 cores `--quick` takes about half a minute, the full run three
/// to five minutes (docs/demo.md).
struct Plan {
    epochs: usize,
    /// Training and evaluation size.
    imgsz: u32,
    /// Export and serving size, a quarter to a third above the training size: the recommended
    /// checkpoint, trained at 256, scores best served at 320 (`bench gate`, docs/gate.md); the
    /// quick 192 px fine-tune served at 320 missed a hold at seeds 2 and 3, at 256 none.
    serve_imgsz: u32,
    /// Recordings of the gate stage (the first of `bench gate`'s main set).
    gate_recordings: usize,
}

impl Plan {
    fn new(quick: bool) -> Self {
        if quick {
            Self {
                epochs: 2,
                imgsz: 192,
                serve_imgsz: 256,
                gate_recordings: 5,
            }
        } else {
            Self {
                epochs: 5,
                imgsz: 256,
                serve_imgsz: 320,
                gate_recordings: 10,
            }
        }
    }
}

/// Stage 10: the first `n` recordings of `bench gate`'s main set (seeds the training never saw,
/// the task varied), recorded into `dir/recordings` and streamed through the service on `onnx`;
/// `gate-eval`'s `scores.json`, `table.txt` and figures into `dir`.
fn gate_stage(onnx: &Path, n: usize, dir: &Path) -> anyhow::Result<()> {
    use crate::cli::bench::gate::{MAIN_SEED, cases, record_missing};
    use gazegate_replay::score::{self, CleanRule};
    let tasks = gazegate_synth::recording::benchmark_tasks(n, MAIN_SEED, None);
    let recordings = dir.join("recordings");
    for t in &tasks {
        let (seed, kind) = (t.seed.to_string(), t.kind.name());
        let out = recordings.join(t.name());
        let mut argv = vec!["--out", path(&out), "--seed", &seed, "--task", kind];
        if t.style.is_some() {
            argv.extend(["--randomize", "wide"]);
        }
        command("dataset record", &argv);
    }
    record_missing(&tasks, &recordings)?;
    command(
        "gate-eval",
        &[path(&recordings), "--model", path(onnx), "--out", path(dir)],
    );
    let cases = cases(&tasks, &recordings)?;
    let options = gazegate_replay::StreamOptions::default();
    let timelines = crate::cli::gate_eval::served_timelines(onnx, &cases, &options, 2)?;
    let rule = CleanRule::default();
    let scores = crate::cli::gate_eval::score_all(&cases, &timelines, rule, dir, true)?;
    let report = crate::cli::gate_eval::Report {
        rule,
        model: Some(onnx.display().to_string()),
        imgsz: None,
        aggregate: score::aggregate(&scores),
        recordings: &scores,
    };
    report.write(dir)?;
    print_indented(&score::table(&scores));
    Ok(())
}

fn path(p: &Path) -> &str {
    p.to_str()
        .expect("demo paths are UTF-8 (they are built from --out)")
}

/// Print the command line a user would type for a stage (the demo runs the same library calls).
fn command(name: &str, argv: &[&str]) {
    println!("      $ gazegate {name} {}", argv.join(" "));
}

/// Layers a fine-tune leaves frozen: all but yolov9-t's Detect head (layer 22). Five epochs on
/// 600 scenes of the look it was trained on otherwise wear off what it learnt of other looks: on
/// `bench gate`'s held-out look the full demo's fine-tune of `yolov9t-gate` scored 18 of 20 with
/// every layer trained, 19 / 18 / 18 over seeds 0-2 with the backbone frozen, 20 / 19 / 20 with
/// the head alone trained (docs/gate.md).
const FINE_TUNE_FREEZE: usize = 22;

/// Stage 5: `gazegate train` from `start` (none: from scratch) into `dir`; returns the best
/// checkpoint.
fn train_stage(
    data_yaml: &Path,
    start: Option<&Path>,
    plan: &Plan,
    seed: u64,
    dir: &Path,
) -> anyhow::Result<PathBuf> {
    use gazegate_train::{Start, TrainConfig, Trainer};
    let (imgsz, epochs, seed_text) = (
        plan.imgsz.to_string(),
        plan.epochs.to_string(),
        seed.to_string(),
    );
    let project = dir.parent().unwrap_or(Path::new("."));
    let mut argv = vec![
        path(data_yaml),
        "--epochs",
        &epochs,
        "--imgsz",
        &imgsz,
        "--batch",
        "8",
        "--project",
        path(project),
        "--name",
        "train",
        "--seed",
        &seed_text,
    ];
    let freeze_text = FINE_TUNE_FREEZE.to_string();
    match start {
        Some(w) => argv.extend(["--weights", path(w), "--freeze", &freeze_text]),
        None => argv.push("--from-scratch"),
    }
    command("train", &argv);
    let mut config = TrainConfig::new(data_yaml);
    config.start = start.map_or(Start::Scratch(gazegate_models::Variant::T), |w| {
        Start::Weights(w.to_path_buf())
    });
    (config.epochs, config.imgsz, config.batch) = (plan.epochs, plan.imgsz, 8);
    // Ultralytics' default close_mosaic (10) leaves a fine-tune this short without mosaic: whole
    // frames, as the glasses see them. With mosaic in its first epoch the 2-epoch fine-tune read
    // the carton just put down as still grasped and the served gate stayed on after the release.
    config.seed = seed;
    if start.is_some() {
        config.freeze = FINE_TUNE_FREEZE;
    }
    config.check()?;
    let mut console = crate::cli::train::Console::new(30.0);
    let device = gazegate_models::default_device();
    let mut trainer = Trainer::new(config, dir.to_path_buf(), device, &mut console)?;
    crate::cli::train::run_trainer(&mut trainer, &mut console)?;
    Ok(dir.join("weights/best.safetensors"))
}

/// Stage 6: `gazegate eval` of `best` on the validation split, into `dir`.
fn eval_stage(best: &Path, data_yaml: &Path, imgsz: u32, dir: &Path) -> anyhow::Result<()> {
    use gazegate_train::eval::{EvalOptions, evaluate};
    let imgsz_text = imgsz.to_string();
    command(
        "eval",
        &[
            "--weights",
            path(best),
            "--data",
            path(data_yaml),
            "--imgsz",
            &imgsz_text,
            "--out",
            path(dir),
        ],
    );
    let mut detector = gazegate_train::BurnDetector::load(best, Some(imgsz), &[])?;
    let options = EvalOptions::validation(Split::Val, imgsz);
    let evaluation = evaluate(&mut detector, best, data_yaml, &options, &mut |_, _| {})?;
    let plots = evaluation.write(dir)?;
    print!("{}", crate::cli::eval::table(&evaluation.report));
    println!(
        "wrote metrics.json and {} plots to {}",
        plots.len(),
        dir.display()
    );
    Ok(())
}

/// Stage 7: `gazegate export` of `best` at `imgsz` (dynamic batch, the dataset's names) to `onnx`.
fn export_stage(best: &Path, imgsz: u32, onnx: &Path) -> anyhow::Result<()> {
    let names = gazegate_synth::SYNTH_NAMES.join(",");
    let imgsz_text = imgsz.to_string();
    command(
        "export",
        &[
            "--weights",
            path(best),
            "--imgsz",
            &imgsz_text,
            "--dynamic",
            "--names",
            &names,
            "--out",
            path(onnx),
        ],
    );
    let done = crate::cli::served::export_onnx(best, imgsz as usize, onnx)?;
    crate::cli::export::print_summary(&done.what, onnx, done.exported.bytes.len(), &done.exported);
    Ok(())
}

fn stage(n: usize, what: &str) {
    println!("[{n}] {what}");
}

fn print_indented(text: &str) {
    for line in text.lines() {
        println!("      {line}");
    }
}

/// Make `out` an empty folder the demo owns.
fn prepare_out(out: &Path) -> anyhow::Result<()> {
    if out.exists() {
        let foreign = std::fs::read_dir(out)?.next().is_some() && !out.join(MARKER).exists();
        if foreign {
            bail!(
                "{} exists and was not written by the demo; choose another --out",
                out.display()
            );
        }
        std::fs::remove_dir_all(out)
            .with_context(|| format!("clearing the previous demo output {}", out.display()))?;
    }
    std::fs::create_dir_all(out)?;
    std::fs::write(
        out.join(MARKER),
        "written by `gazegate demo`; the next run replaces this folder\n",
    )?;
    Ok(())
}
