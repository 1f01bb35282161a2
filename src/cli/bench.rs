//! `gazegate bench [area]`: the project's benchmarks in one place. Each prints what it measured,
//! on which machine, with min / median / max over repeats, and can write JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, ValueEnum};
use gazegate_report::bench::{Machine, Measurement, Spread, params};
use gazegate_server::loadgen;
use gazegate_synth::{SynthConfig, synthesize};
use serde_json::json;

mod live;

/// Which benchmarks to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Area {
    /// Synthetic scene generation and the augmenting loader.
    Dataset,
    /// The 1 kHz control loop on the simulated exoskeleton: tick time and period jitter.
    Control,
    /// ONNX Runtime latency of an exported yolov9-t and end-to-end `predict` per image.
    Infer,
    /// Training throughput of yolov9-t (batch 8, imgsz 320 and 640): minutes, so not in `all`.
    Train,
    /// The gaze-gate service on loopback: S frame streams x F fps over gRPC and HTTP, with and
    /// without cross-session batching (see the `serve:` options).
    Serve,
    /// The service soaked at the overload point: `--soak-frames` frames (default 1e5) over HTTP
    /// and gRPC to a `gazegate serve` process, with issue 37's attacks mixed in and probes
    /// timed, its memory and descriptors sampled: minutes, so not in `all`.
    Soak,
    /// How the recommended checkpoint transfers to test looks unlike the renderer in kind
    /// (`dataset synth --look`): zero-shot and after fine-tuning on 10 to 100 labelled frames,
    /// from it and from scratch; macro F1, mAP50 and clean gate recordings of each look (see the
    /// `finetune:` options). Minutes to an hour, so not in `all`.
    Finetune,
    /// The gate per recording over recordings no test or training set uses (20 of the main
    /// set, 20 of the held-out look), each detector through the service in process: clean
    /// recordings, premature assistance, never off, onset and release (see the `gate:` options).
    /// Minutes, so not in `all`.
    Gate,
    /// The demo's live stage (service, recording streamed at its rate, controller following)
    /// quiet, under 1 and 2 CPU-bound background threads and with the detector slowed to 1.5x
    /// and 3x the frame period: drops, decision ages, onset, release, stale evidence, on the
    /// model and recording of a `gazegate demo` run (`--live-demo`). Minutes, so not in `all`.
    Live,
    /// Dataset, control, infer and serve.
    All,
}

pub(crate) mod finetune;
pub(crate) mod gate;
pub(crate) mod vs;

/// Arguments of `gazegate bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Which benchmarks.
    #[arg(value_enum, default_value = "all")]
    pub area: Area,
    /// Also write the results as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Repeats per figure.
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Settings of the serve benchmark.
    #[command(flatten)]
    pub serve: ServeBenchArgs,
    /// Settings of the soak.
    #[command(flatten)]
    pub soak: SoakBenchArgs,
    /// Settings of the gate benchmark.
    #[command(flatten)]
    pub gate: gate::GateBenchArgs,
    /// Settings of the transfer curve.
    #[command(flatten)]
    pub finetune: finetune::FinetuneBenchArgs,
    /// live: the output folder of `gazegate demo` whose fine-tuned `model.onnx` is served and
    /// whose `recording/` is streamed.
    #[arg(long, default_value = "demo-out")]
    pub live_demo: PathBuf,
    /// Settings of `bench infer --vs`.
    #[command(flatten)]
    pub vs: vs::VsBenchArgs,
}

/// Settings of `gazegate bench soak`.
#[derive(Debug, Clone, Args)]
pub struct SoakBenchArgs {
    /// soak: frames in all (8 sessions, 2 connections each, half HTTP, half gRPC).
    #[arg(long, default_value_t = 100_000)]
    pub soak_frames: usize,
    /// soak: the model's input size.
    #[arg(long, default_value_t = 320)]
    pub soak_imgsz: usize,
    /// soak: without the attackers (silent and idle gRPC sockets, WebSocket floods, ICC-bomb
    /// frames, bad gaze) and their probes.
    #[arg(long)]
    pub soak_no_attacks: bool,
}

/// Run benchmarks.
pub fn run(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let machine = Machine::detect();
    println!("machine: {machine}");
    if args.area == Area::Gate {
        // Its JSON has a shape of its own: a summary per detector and a row per recording.
        gate::run(&args.gate, args.json.as_deref())?;
        return Ok(ExitCode::SUCCESS);
    }
    let mut results = Vec::new();
    if matches!(args.area, Area::Dataset | Area::All) {
        results.extend(dataset(args.repeats.max(1))?);
    }
    if matches!(args.area, Area::Control | Area::All) {
        results.extend(control(args.repeats.max(1))?);
    }
    if args.area == Area::Infer && !args.vs.vs.is_empty() {
        results.extend(vs::run(&args.vs, args.repeats.max(1))?);
    } else if matches!(args.area, Area::Infer | Area::All) {
        results.extend(infer(args.repeats.max(1))?);
    }
    if args.area == Area::Train {
        results.extend(train(args.repeats.max(1))?);
    }
    if matches!(args.area, Area::Serve | Area::All) {
        results.extend(serve(args.repeats.max(1), &args.serve)?);
    }
    if args.area == Area::Soak {
        results.extend(soak(&args.soak)?);
    }
    if args.area == Area::Finetune {
        results.extend(finetune::run(&args.finetune)?);
    }
    if args.area == Area::Live {
        results.extend(live::live(args.repeats.max(1), &args.live_demo)?);
    }
    if let Some(path) = &args.json {
        let doc = json!({ "machine": machine, "results": results });
        gazegate_report::write_atomic(path, serde_json::to_string_pretty(&doc)?)?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn report(m: Measurement, out: &mut Vec<Measurement>) {
    println!("{m}");
    out.push(m);
}

/// Synth speed at two frame sizes, then loader throughput with mosaic at 320 and 640
/// (`gazegate_synth::bench`).
fn dataset(repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    let tmp = tempfile::tempdir()?;
    let mut out = Vec::new();
    for m in gazegate_synth::bench::dataset_bench(tmp.path(), repeats)? {
        report(m, &mut out);
    }
    Ok(out)
}

/// Tick work time and period jitter of the control loop at 1 kHz (5000 ticks per run), as an
/// ordinary process (`plain`) and with every real-time switch (`realtime`, what the OS refused
/// is printed); the figures are per-run percentiles, spread over repeats.
fn control(repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    let realtime = gazegate_controller::RealTime::full();
    let mut runs = Vec::new();
    for _ in 0..repeats {
        runs.push(gazegate_controller::bench_control_loop(5000, &realtime)?);
    }
    for line in runs[0].realtime_granted.lines() {
        println!("control/realtime: {line}");
    }
    let mut out = Vec::new();
    for m in gazegate_controller::control_figures(&runs) {
        report(m, &mut out);
    }
    Ok(out)
}

/// `gazegate bench infer` (`gazegate_infer::bench`): a yolov9-t export (2 classes, fresh
/// weights) at 320 and 640 over 30 synthetic 640x480 JPEG frames, 2 intra-op threads.
fn infer(repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    use burn::prelude::Device;
    use gazegate_infer::bench::{BenchModel, infer_bench};
    use gazegate_models::YoloV9Config;
    use gazegate_models::export::{Batch, ExportConfig};

    super::predict::ensure_onnxruntime()?;
    let tmp = tempfile::tempdir()?;
    let config = SynthConfig {
        images: 30,
        seed: 3,
        width: 640,
        height: 480,
        ..Default::default()
    };
    synthesize(&config, tmp.path(), &|_| {})?;
    let mut files: Vec<_> = walkdir::WalkDir::new(tmp.path())
        .into_iter()
        .filter_map(Result::ok)
        .filter(|e| gazegate_dataset::is_image_path(e.path()))
        .map(|e| e.into_path())
        .collect();
    files.sort();
    let mut models = Vec::new();
    for imgsz in [320usize, 640] {
        let model = YoloV9Config::ultralytics_t(2).init(&Device::flex());
        let onnx = model.to_onnx(&ExportConfig::new(imgsz).with_batch(Batch::Dynamic))?;
        models.push(BenchModel {
            imgsz,
            onnx: onnx.bytes,
        });
    }
    let bench = infer_bench(&models, &files, repeats, 2)?;
    for m in &bench.measurements {
        println!("{m}");
    }
    println!(
        "load average: {:?} before, {:?} after",
        bench.load_before, bench.load_after
    );
    Ok(bench.measurements)
}

/// Training images/s of yolov9-t from scratch at batch 8, imgsz 320 and 640: full steps
/// (forward, assignment and loss, backward, SGD step, EMA update) on mosaic batches of synthetic
/// 640x480 scenes, 1 untimed step then 2 timed steps per repeat.
fn train(repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    let tmp = tempfile::tempdir()?;
    let data = tmp.path().join("synth");
    synthesize(
        &SynthConfig {
            images: 40,
            seed: 0,
            width: 640,
            height: 480,
            val_fraction: 0.2,
            ..Default::default()
        },
        &data,
        &|_| {},
    )?;
    let threads = rayon::current_num_threads();
    let mut out = Vec::new();
    for imgsz in [320u32, 640] {
        let mut config = gazegate_train::TrainConfig::new(data.join("data.yaml"));
        config.imgsz = imgsz;
        config.batch = 8;
        config.optimizer = gazegate_train::optim::OptimizerChoice::Sgd;
        config.workers = threads;
        let scratch = tmp.path().join(format!("run-{imgsz}"));
        let rates = gazegate_train::bench::train_throughput(
            config,
            &scratch,
            gazegate_models::default_device(),
            1,
            2,
            repeats,
        )?;
        let m = Measurement {
            name: format!("train/yolov9-t/{imgsz}"),
            unit: "images/s".into(),
            spread: Spread::of(&rates),
            params: params(
                json!({ "imgsz": imgsz, "batch": 8, "model": "yolov9-t (Ultralytics Detect head, nc 2)", "backend": "burn flex (CPU)", "threads": threads, "steps_per_repeat": 2, "optimizer": "SGD nesterov" }),
            ),
        };
        report(m, &mut out);
    }
    Ok(out)
}

/// Which transport `bench serve` drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Transports {
    /// gRPC `StreamFrames`, one call per stream.
    Grpc,
    /// HTTP `POST /v1/sessions/{id}/frames`, one keep-alive connection per stream.
    Http,
    /// Both, alternated within each repeat.
    Both,
}

/// When the streams of `bench serve` send their frames relative to each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Phase {
    /// Spread evenly over a frame period (stream i starts i/S of a period late): independent
    /// cameras, and the constant request rate of Triton's perf_analyzer.
    Staggered,
    /// All at the same instants: every period opens with a burst of S frames (the worst case).
    Aligned,
}

impl From<Phase> for gazegate_server::bench::Phase {
    fn from(p: Phase) -> Self {
        match p {
            Phase::Staggered => Self::Staggered,
            Phase::Aligned => Self::Aligned,
        }
    }
}

impl Transports {
    fn list(self) -> Vec<loadgen::Transport> {
        match self {
            Self::Both => vec![loadgen::Transport::Grpc, loadgen::Transport::Http],
            Self::Grpc => vec![loadgen::Transport::Grpc],
            Self::Http => vec![loadgen::Transport::Http],
        }
    }
}

/// Settings of `gazegate bench serve`.
#[derive(Debug, Clone, Args)]
pub struct ServeBenchArgs {
    /// serve: the transport the load generator drives.
    #[arg(long, value_enum, default_value = "both")]
    pub transport: Transports,
    /// serve: numbers of concurrent streams to offer (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    pub streams: Vec<usize>,
    /// serve: how the streams' frames are phased against each other.
    #[arg(long, value_enum, default_value = "staggered")]
    pub phase: Phase,
    /// serve: how long a batch waits for more frames, ms (default: the server's default).
    #[arg(long)]
    pub max_wait_ms: Option<f64>,
    /// serve: frames per second each stream sends.
    #[arg(long, default_value_t = 25.0)]
    pub fps: f64,
    /// serve: seconds each stream sends for.
    #[arg(long, default_value_t = 4.0)]
    pub seconds: f64,
    /// serve: model input sizes (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "320,640")]
    pub imgsz: Vec<usize>,
    /// serve: also measure the model on this Open Inference Protocol server (`oip://HOST:PORT`,
    /// serving assets/pretrained/yolov9t-synth.safetensors exported at the one --imgsz, e.g. by `gazegate export
    /// --mlserver`), beside the in-process layouts, and report what it adds per frame.
    #[arg(long, value_name = "oip://HOST:PORT", requires = "remote_model")]
    pub remote: Option<String>,
    /// serve: the model's name on the --remote server.
    #[arg(long, requires = "remote")]
    pub remote_model: Option<String>,
    /// serve: the headroom run instead of the layout sweep: the server's default layout on the
    /// float32, INT8 and fitted INT8 models, each with every --background count of CPU-bound
    /// threads beside it, p99 against one frame period (40 ms) and frames dropped.
    #[arg(long)]
    pub headroom: bool,
    /// serve --headroom: numbers of CPU-bound background threads to run beside the service.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "0,1",
        requires = "headroom"
    )]
    pub background: Vec<usize>,
}

/// The service under load at each model size, serving the shipped pretrained yolov9-t (float32,
/// and INT8 calibrated on 16 other synthetic scenes): for each number of streams, transport and
/// repeat, one run against a server of each [`LAYOUTS`] entry, in an order that rotates every
/// repeat so that the machine's changing load falls on all alike. Figures: achieved frames/s,
/// p50 / p99 latency, and the [`GAINS`] ratios of frames/s, paired per repeat.
fn serve(repeats: usize, args: &ServeBenchArgs) -> anyhow::Result<Vec<Measurement>> {
    use gazegate_server::bench::{Models, ServePlan, serve_bench};
    super::predict::ensure_onnxruntime()?;
    let tmp = tempfile::tempdir()?;
    let (frame, frame_size) = synth_frame(tmp.path(), 640, 480)?;
    let plan = ServePlan {
        transports: args.transport.list(),
        streams: args.streams.clone(),
        phase: args.phase.into(),
        max_wait_ms: args.max_wait_ms,
        fps: args.fps,
        seconds: args.seconds,
        repeats,
        frame,
        frame_size,
        remote: args
            .remote
            .clone()
            .zip(args.remote_model.clone())
            .map(|(url, model_name)| gazegate_server::RemoteModel {
                url,
                model_name,
                model_version: String::new(),
                timeout_ms: gazegate_server::RemoteModel::DEFAULT_TIMEOUT_MS,
            }),
    };
    plan.validate()?;
    let calib_config = SynthConfig {
        images: 16,
        seed: 8,
        width: 640,
        height: 480,
        ..Default::default()
    };
    synthesize(&calib_config, &tmp.path().join("calib"), &|_| {})?;
    let calibration = gazegate_dataset::image_files(&[tmp.path().join("calib")])?
        .iter()
        .map(|p| gazegate_infer::preprocess::decode(p))
        .collect::<Result<Vec<_>, _>>()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let mut out = Vec::new();
    for &imgsz in &args.imgsz {
        // Each input the layouts need, exported once in float32 and once in INT8.
        let mut models = Models::new();
        for (input, _) in plan.inputs(imgsz) {
            if models.contains_key(&(input, false)) {
                continue;
            }
            let [h, w] = input;
            let fp32 = tmp.path().join(format!("yolov9t-{h}x{w}.onnx"));
            let onnx = export_pretrained(&fp32, input)?;
            let int8 = tmp.path().join(format!("yolov9t-{h}x{w}-int8.onnx"));
            let session = gazegate_infer::SessionConfig {
                intra_threads: 2,
                ..Default::default()
            };
            let (bytes, _) =
                gazegate_infer::quantize::quantize(&onnx.bytes, &int8, &calibration, session)?;
            gazegate_report::write_atomic(&int8, bytes)?;
            models.insert((input, false), fp32);
            models.insert((input, true), int8);
        }
        let figures = if args.headroom {
            use gazegate_server::bench::{HEADROOM_LAYOUTS, headroom_bench};
            let run = headroom_bench(&plan, imgsz, &models, &HEADROOM_LAYOUTS, &args.background);
            rt.block_on(run)?
        } else {
            rt.block_on(serve_bench(&plan, imgsz, &models))?
        };
        for m in figures {
            if m.name.ends_with("/fps") {
                let p = |k: &str| m.params.get(k).map_or("-".into(), |v| v.to_string());
                println!(
                    "  refused {}, dropped late {}, mean batch {}, sustained {}, target met {}",
                    p("refused"),
                    p("dropped_late"),
                    p("mean_batch"),
                    p("sustained"),
                    p("target_met")
                );
            }
            report(m, &mut out);
        }
    }
    Ok(out)
}

/// One synthetic `width` x `height` scene (seed 7) written under `dir`: its JPEG bytes and size,
/// the frame every benchmark stream sends.
fn synth_frame(
    dir: &std::path::Path,
    width: u32,
    height: u32,
) -> anyhow::Result<(bytes::Bytes, (u32, u32))> {
    let config = SynthConfig {
        images: 1,
        seed: 7,
        width,
        height,
        ..Default::default()
    };
    let scene = dir.join(format!("scene-{width}x{height}"));
    synthesize(&config, &scene, &|_| {})?;
    let path = gazegate_dataset::image_files(&[scene])?
        .into_iter()
        .next()
        .ok_or_else(|| anyhow::anyhow!("no synth frame"))?;
    Ok((
        bytes::Bytes::from(std::fs::read(&path)?),
        image::image_dimensions(&path)?,
    ))
}

/// The pretrained yolov9-t exported to ONNX with input `hw`, dynamic batch, at `dest`.
fn export_pretrained(
    dest: &std::path::Path,
    hw: [usize; 2],
) -> anyhow::Result<gazegate_models::export::OnnxModel> {
    let weights = dest.with_extension("safetensors");
    gazegate_report::write_atomic(&weights, super::pretrained::SYNTH)?;
    let onnx = vs::export_checkpoint(&weights, hw, gazegate_models::export::Batch::Dynamic)?;
    onnx.save(dest)?;
    Ok(onnx)
}

fn print_attacks(a: &gazegate_server::attack::AttackReport) {
    println!(
        "  attacks: silent gRPC {:?}; idle gRPC {:?}; websockets {:?}; ICC frames {:?}; bad gaze {:?}",
        a.silent_grpc, a.idle_grpc, a.websockets, a.icc_frames, a.gaze
    );
    for (name, p) in [("/healthz", &a.healthz), ("gRPC health", &a.grpc_health)] {
        println!(
            "  probe {name} (new connection each): {} sent, {} failed, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms (per tenth {:.0?})",
            p.sent, p.failed, p.p50_ms, p.p99_ms, p.max_ms, p.max_per_tenth_ms
        );
    }
}

/// The soak (issue 19): a `gazegate serve` process with a short queue (4) and session idle time
/// (2 s), 8 sessions fed by 2 connections each as fast as they are answered (more than the 2
/// instances and the queue take, so the 503 path runs), issue 37's attackers mixed in, memory
/// and descriptors sampled every 100 ms; then the clients go and the sessions and streams must
/// follow.
fn soak(args: &SoakBenchArgs) -> anyhow::Result<Vec<Measurement>> {
    use gazegate_server::soak::{self, GROWTH_BOUND_MIB, SoakPlan};
    anyhow::ensure!(
        args.soak_frames >= 8,
        "--soak-frames: at least 8 (one per connection)"
    );
    super::predict::ensure_onnxruntime()?;
    let tmp = tempfile::tempdir()?;
    let (frame, _) = synth_frame(tmp.path(), 320, 240)?;
    let model = tmp.path().join("yolov9t.onnx");
    export_pretrained(&model, [args.soak_imgsz, args.soak_imgsz])?;
    let idle_s = 2.0;
    let (mut child, target) = soak::spawn_serve(
        &std::env::current_exe()?,
        &model,
        &["--queue", "4", "--session-idle-s", &idle_s.to_string()],
    )?;
    let plan = SoakPlan {
        frames: args.soak_frames,
        sessions: 8,
        in_flight: 2,
        frame,
        sample_every: std::time::Duration::from_millis(100),
        settle: std::time::Duration::from_secs_f64(idle_s * 4.0 + 5.0),
        attacks: (!args.soak_no_attacks).then(gazegate_server::attack::AttackPlan::issue_37),
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let result = rt.block_on(soak::run(&plan, target));
    let _ = child.kill();
    let _ = child.wait();
    let r = result?;
    let m = &r.memory;
    println!(
        "soak: {} frames in {:.0} s ({:.0} answers/s); http {:?}; grpc {:?}; subscribers saw {} decisions",
        r.frames,
        r.seconds,
        r.answers_per_s(),
        r.http,
        r.grpc,
        r.subscriber_decisions
    );
    println!(
        "  resident memory MiB: start {:.0}, first tenth {:.0}, last tenth {:.0} (growth {:+.1}, bound {GROWTH_BOUND_MIB}), max {:.0}, after {:.0}; flat {}",
        m.start_mib,
        m.first_tenth_mib,
        m.last_tenth_mib,
        m.growth_mib(),
        m.max_mib,
        m.end_mib,
        m.flat()
    );
    let d = &r.descriptors;
    println!(
        "  open descriptors: start {}, max {} (per tenth {:?}), after {}",
        d.start, d.max, d.max_per_tenth, d.end
    );
    if let Some(a) = &r.attacks {
        print_attacks(a);
    }
    println!(
        "  live sessions / streams: before {:?}, during {:?}, after {:?} (settled in {:?} s); first error {:?}; passed {}",
        r.live_before,
        r.live_during,
        r.live_after,
        r.settled_s,
        r.first_error,
        r.passed()
    );
    let settings = json!({ "imgsz": args.soak_imgsz, "frame": "320x240 jpeg (synth)", "queue_capacity": 4, "session_idle_s": idle_s, "attacks": plan.attacks.as_ref().map(|a| format!("{a:?}")) });
    let mut out = Vec::new();
    for m in r.measurements(&plan, settings) {
        report(m, &mut out);
    }
    Ok(out)
}
