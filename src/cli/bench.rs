//! `gazegate bench [area]`: the project's benchmarks in one place. Each prints what it measured,
//! on which machine, with min / median / max over repeats, and can write JSON.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Args, ValueEnum};
use gazegate_dataset::{AugmentConfig, Cache, DataConfig, Loader, LoaderConfig, Mosaic, Split};
use gazegate_report::bench::{Machine, Measurement, Spread, load_averages, params, percentile};
use gazegate_server::loadgen::{self, Pacing, Sink, pace};
use gazegate_synth::{SynthConfig, synthesize};
use serde_json::json;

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
    /// and gRPC to a `gazegate serve` process, its memory sampled: minutes, so not in `all`.
    Soak,
    /// Dataset, control, infer and serve.
    All,
}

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
}

/// Settings of `gazegate bench soak`.
#[derive(Debug, Clone, Args)]
pub struct SoakBenchArgs {
    /// soak: frames in all (4 sessions, 2 connections each, half HTTP, half gRPC).
    #[arg(long, default_value_t = 100_000)]
    pub soak_frames: usize,
    /// soak: the model's input size.
    #[arg(long, default_value_t = 320)]
    pub soak_imgsz: usize,
}

/// Run benchmarks.
pub fn run(args: BenchArgs) -> anyhow::Result<ExitCode> {
    let machine = Machine::detect();
    println!("machine: {machine}");
    let mut results = Vec::new();
    if matches!(args.area, Area::Dataset | Area::All) {
        results.extend(dataset(args.repeats.max(1))?);
    }
    if matches!(args.area, Area::Control | Area::All) {
        results.extend(control(args.repeats.max(1))?);
    }
    if matches!(args.area, Area::Infer | Area::All) {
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

/// Synth speed at two frame sizes, then loader throughput with mosaic at 320 and 640.
fn dataset(repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    let tmp = tempfile::tempdir()?;
    let mut out = Vec::new();
    let threads = rayon::current_num_threads();
    for (w, h, n) in [(320u32, 240u32, 200usize), (640, 480, 100)] {
        let mut rates = Vec::new();
        for r in 0..repeats {
            let dir = tmp.path().join(format!("synth-{w}-{r}"));
            let config = SynthConfig {
                images: n,
                seed: r as u64,
                width: w,
                height: h,
                ..Default::default()
            };
            let t = Instant::now();
            synthesize(&config, &dir, &|_| {})?;
            rates.push(n as f64 / t.elapsed().as_secs_f64());
            if r + 1 < repeats {
                std::fs::remove_dir_all(&dir)?;
            }
        }
        let m = Measurement {
            name: format!("synth/{w}x{h}"),
            unit: "images/s".into(),
            spread: Spread::of(&rates),
            params: params(json!({ "images": n, "threads": threads, "format": "jpeg" })),
        };
        report(m, &mut out);
    }
    // The loader reads the 640x480 scenes written above.
    let data = DataConfig::load(
        tmp.path()
            .join(format!("synth-640-{}", repeats - 1))
            .join("data.yaml"),
    )?;
    for imgsz in [320u32, 640] {
        for cache in [Cache::None, Cache::Ram] {
            let config = LoaderConfig {
                imgsz,
                batch_size: 8,
                seed: 0,
                workers: threads,
                prefetch: 2,
                augment: Some(AugmentConfig::default()),
                cache,
                ..Default::default()
            };
            let (loader, _) = Loader::from_split(&data, Split::Train, config)?;
            if cache == Cache::Ram {
                // fill the cache first: the figure is the steady state of later epochs
                for batch in loader.epoch(u64::MAX, Mosaic::On) {
                    batch?;
                }
            }
            let mut rates = Vec::new();
            for epoch in 0..repeats as u64 {
                let t = Instant::now();
                let mut images = 0;
                for batch in loader.epoch(epoch, Mosaic::On) {
                    images += batch?.shape[0];
                }
                rates.push(images as f64 / t.elapsed().as_secs_f64());
            }
            let cache_name = match cache {
                Cache::None => "none",
                Cache::Ram => "ram",
            };
            let m = Measurement {
                name: format!("loader/mosaic/{imgsz}/cache-{cache_name}"),
                unit: "images/s".into(),
                spread: Spread::of(&rates),
                params: params(
                    json!({ "imgsz": imgsz, "batch": 8, "workers": threads, "images": loader.len(), "source": "640x480 jpeg", "cache": cache_name }),
                ),
            };
            report(m, &mut out);
        }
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
    let rate = runs[0].rate_hz;
    let load = load_averages();
    let mut out = Vec::new();
    type Pick = fn(&gazegate_controller::LoopTiming) -> f64;
    let figures: [(&str, &str, Pick); 5] = [
        ("tick/p50", "us", |t| t.tick_time.p50_us),
        ("tick/p99", "us", |t| t.tick_time.p99_us),
        ("jitter/p50", "us", |t| t.period_jitter.p50_us),
        ("jitter/p99", "us", |t| t.period_jitter.p99_us),
        // 5000 ticks make 4999 periods.
        ("overruns", "% of periods", |t| {
            100.0 * t.overruns as f64 / 4999.0
        }),
    ];
    for mode in ["plain", "realtime"] {
        let timing = |r: &gazegate_controller::LoopBenchReport| {
            if mode == "plain" { r.plain } else { r.realtime }
        };
        for (name, unit, pick) in figures {
            let m = Measurement {
                name: format!("control/{mode}/{name}"),
                unit: unit.into(),
                spread: Spread::of(&runs.iter().map(|r| pick(&timing(r))).collect::<Vec<_>>()),
                params: params(json!({
                    "rate_hz": rate, "ticks": 5000, "plant": "simulator + safety wrapper",
                    "overrun": "period > 1.5 x nominal", "load_avg": load,
                    "realtime": if mode == "plain" { json!(gazegate_controller::RealTime::default()) } else { json!(realtime) },
                    "granted": if mode == "plain" { json!(null) } else { json!(runs[0].realtime_granted) },
                })),
            };
            report(m, &mut out);
        }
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

impl Phase {
    fn name(self) -> &'static str {
        match self {
            Self::Staggered => "staggered",
            Self::Aligned => "aligned",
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
}

/// One offered load: `streams` sessions, each sending one frame with carried gaze every
/// 1/`fps` s for `seconds`.
#[derive(Debug, Clone)]
struct Load {
    streams: usize,
    phase: Phase,
    fps: f64,
    seconds: f64,
    frame: bytes::Bytes,
}

impl Load {
    fn pacing(&self) -> Pacing {
        Pacing {
            fps: self.fps,
            frames: (self.fps * self.seconds).round() as usize,
        }
    }
}

/// What one load run measured.
struct ServeRun {
    fps: f64,
    latencies_ms: Vec<f64>,
    refused: usize,
    dropped: usize,
    mean_batch: f64,
    load_1m: f64,
}

/// The sum and count of the server's batch-size histogram.
fn batch_totals(server: &gazegate_server::Server) -> (f64, f64) {
    let text = server.core().metrics.render();
    let read = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (
        read("gazegate_inference_batch_size_sum"),
        read("gazegate_inference_batch_size_count"),
    )
}

/// Drive `server` with `load` over `transport`.
async fn serve_run(
    server: &gazegate_server::Server,
    transport: loadgen::Transport,
    load: &Load,
) -> anyhow::Result<ServeRun> {
    let (sum0, count0) = batch_totals(server);
    // Connect and create the sessions first; the clock starts once every stream is ready.
    let mut sinks = Vec::new();
    for _ in 0..load.streams {
        sinks.push(
            Sink::connect(
                transport,
                server.http_addr(),
                server.grpc_addr(),
                load.frame.clone(),
            )
            .await?,
        );
    }
    let t0 = tokio::time::Instant::now() + std::time::Duration::from_millis(50);
    let tasks: Vec<_> = sinks
        .into_iter()
        .enumerate()
        .map(|(i, sink)| {
            let start = match load.phase {
                Phase::Staggered => {
                    t0 + std::time::Duration::from_secs_f64(
                        i as f64 / (load.streams as f64 * load.fps),
                    )
                }
                Phase::Aligned => t0,
            };
            tokio::spawn(pace(load.pacing(), start, sink))
        })
        .collect();
    let (mut latencies, mut refused, mut dropped) = (Vec::new(), 0, 0);
    for t in tasks {
        let r = t.await??;
        latencies.extend(r.latencies_ms);
        refused += r.refused;
        dropped += r.dropped;
    }
    let (sum1, count1) = batch_totals(server);
    latencies.sort_by(f64::total_cmp);
    let fps = latencies.len() as f64 / load.seconds;
    Ok(ServeRun {
        fps,
        latencies_ms: latencies,
        refused,
        dropped,
        mean_batch: (sum1 - sum0) / (count1 - count0),
        load_1m: load_averages()[0],
    })
}

/// How a benchmarked server runs its model: copies of it (each its own ONNX Runtime session and
/// thread), intra-op threads per copy, the largest cross-session batch, the model's number
/// format (float32, or the `export --int8` quantization), and its input: square `imgsz`, or
/// `rect`, the rectangle that fits the frames (`export --imgsz H,W`; 256x320 for 4:3 at 320).
#[derive(Debug, Clone, Copy)]
struct Layout {
    instances: usize,
    threads: usize,
    max_batch: usize,
    int8: bool,
    rect: bool,
}

impl Layout {
    fn name(&self) -> String {
        format!(
            "{}{}x{}t-batch{}{}",
            if self.int8 { "int8-" } else { "" },
            self.instances,
            self.threads,
            self.max_batch,
            if self.rect { "-rect" } else { "" }
        )
    }

    /// The model input `[h, w]` at `imgsz` for frames of `frame` (`(w, h)`): the square, or the
    /// fitted frame with each side rounded up to the stride (Ultralytics' minimal letterbox).
    fn input(&self, imgsz: usize, frame: (u32, u32)) -> [usize; 2] {
        if !self.rect {
            return [imgsz, imgsz];
        }
        let (w, h) = gazegate_dataset::fit_size(frame, (imgsz as u32, imgsz as u32));
        [
            (h as usize).div_ceil(32) * 32,
            (w as usize).div_ceil(32) * 32,
        ]
    }
}

/// The layouts compared: 2 single-threaded instances batching up to 8, the same without
/// batching (the server's default), one instance owning both threads (the layout before
/// instances), the first two again on the INT8 model, and the INT8 default on the input
/// fitted to the frames.
const LAYOUTS: [Layout; 6] = [
    Layout {
        instances: 2,
        threads: 1,
        max_batch: 8,
        int8: false,
        rect: false,
    },
    Layout {
        instances: 2,
        threads: 1,
        max_batch: 1,
        int8: false,
        rect: false,
    },
    Layout {
        instances: 1,
        threads: 2,
        max_batch: 8,
        int8: false,
        rect: false,
    },
    Layout {
        instances: 2,
        threads: 1,
        max_batch: 8,
        int8: true,
        rect: false,
    },
    Layout {
        instances: 2,
        threads: 1,
        max_batch: 1,
        int8: true,
        rect: false,
    },
    Layout {
        instances: 2,
        threads: 1,
        max_batch: 1,
        int8: true,
        rect: true,
    },
];

/// Paired ratios reported per load: (name, numerator layout, denominator layout).
const GAINS: [(&str, usize, usize); 5] = [
    ("batching-gain", 0, 1),
    ("instances-gain", 0, 2),
    ("int8-gain", 3, 0),
    ("int8-batching-gain", 3, 4),
    ("rect-gain", 5, 4),
];

/// A server on loopback over `model` laid out as `layout` (the default batch wait unless given).
async fn start_server(
    model: &std::path::Path,
    layout: Layout,
    max_wait_ms: Option<f64>,
) -> anyhow::Result<gazegate_server::Server> {
    let mut config = gazegate_server::ServerConfig::default();
    if let Some(ms) = max_wait_ms {
        config.scheduler.max_wait_ms = ms;
    }
    config.http = "127.0.0.1:0".parse()?;
    config.grpc = "127.0.0.1:0".parse()?;
    config.scheduler.max_batch = layout.max_batch;
    config.detector.instances = layout.instances;
    config.detector.intra_threads = layout.threads;
    let instances = gazegate_server::OrtDetector::instances(model, &config.detector)?;
    let mut server = gazegate_server::Server::start(config, instances).await?;
    server.ready().await?;
    Ok(server)
}

/// The service under load at each model size, serving the shipped pretrained yolov9-t (float32,
/// and INT8 calibrated on 16 other synthetic scenes): for each number of streams, transport and
/// repeat, one run against a server of each [`LAYOUTS`] entry, in an order that rotates every
/// repeat so that the machine's changing load falls on all alike. Figures: achieved frames/s,
/// p50 / p99 latency, and the [`GAINS`] ratios of frames/s, paired per repeat.
fn serve(repeats: usize, args: &ServeBenchArgs) -> anyhow::Result<Vec<Measurement>> {
    anyhow::ensure!(
        args.fps.is_finite() && args.fps > 0.0 && args.seconds.is_finite() && args.seconds > 0.0,
        "--fps and --seconds must be > 0"
    );
    anyhow::ensure!(
        !args.streams.is_empty() && !args.streams.contains(&0),
        "--streams: give positive numbers, e.g. 1,2,4"
    );
    super::predict::ensure_onnxruntime()?;
    let tmp = tempfile::tempdir()?;
    let (frame, frame_size) = synth_frame(tmp.path(), 640, 480)?;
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
        // Each (input, number format) a layout needs, exported once.
        let mut models: BTreeMap<([usize; 2], bool), std::path::PathBuf> = BTreeMap::new();
        for layout in LAYOUTS {
            let input = layout.input(imgsz, frame_size);
            if models.contains_key(&(input, layout.int8)) {
                continue;
            }
            let [h, w] = input;
            let fp32 = tmp.path().join(format!("yolov9t-{h}x{w}.onnx"));
            let onnx = export_pretrained(&fp32, imgsz, input)?;
            let int8 = tmp.path().join(format!("yolov9t-{h}x{w}-int8.onnx"));
            let session = gazegate_infer::SessionConfig {
                intra_threads: 2,
                ..Default::default()
            };
            gazegate_report::write_atomic(
                &int8,
                gazegate_infer::quantize::quantize(&onnx.bytes, &int8, &calibration, session)?.0,
            )?;
            models.insert((input, false), fp32);
            models.insert((input, true), int8);
        }
        let servers = rt.block_on(async {
            let mut v = Vec::new();
            for layout in LAYOUTS {
                v.push(
                    start_server(
                        &models[&(layout.input(imgsz, frame_size), layout.int8)],
                        layout,
                        args.max_wait_ms,
                    )
                    .await?,
                );
            }
            anyhow::Ok(v)
        })?;
        for &streams in &args.streams {
            let load = Load {
                streams,
                phase: args.phase,
                fps: args.fps,
                seconds: args.seconds,
                frame: frame.clone(),
            };
            for transport in args.transport.list() {
                // runs[layout][repeat]
                let mut runs: Vec<Vec<ServeRun>> = LAYOUTS.iter().map(|_| Vec::new()).collect();
                for rep in 0..repeats {
                    for k in 0..LAYOUTS.len() {
                        let l = (k + rep) % LAYOUTS.len();
                        let run = rt.block_on(serve_run(&servers[l], transport, &load))?;
                        runs[l].push(run);
                    }
                }
                for (l, layout) in LAYOUTS.iter().enumerate() {
                    let rs = &runs[l];
                    let fps: Vec<f64> = rs.iter().map(|r| r.fps).collect();
                    let p50: Vec<f64> = rs
                        .iter()
                        .map(|r| percentile(&r.latencies_ms, 0.50))
                        .collect();
                    let p99: Vec<f64> = rs
                        .iter()
                        .map(|r| percentile(&r.latencies_ms, 0.99))
                        .collect();
                    let offered = streams as f64 * args.fps;
                    let refused: usize = rs.iter().map(|r| r.refused).sum();
                    let dropped: usize = rs.iter().map(|r| r.dropped).sum();
                    let (fps_m, p99_m) = (Spread::of(&fps).median, Spread::of(&p99).median);
                    // Sustained: the offered rate is answered (within 5%), nothing refused.
                    let sustained = fps_m >= 0.95 * offered && refused == 0 && dropped == 0;
                    let p = params(json!({
                        "imgsz": imgsz, "streams": streams, "phase": args.phase.name(), "fps_per_stream": args.fps, "offered_fps": offered, "seconds": args.seconds,
                        "transport": transport.name(), "model": if layout.int8 { "pretrained yolov9t int8" } else { "pretrained yolov9t fp32" },
                        "input_hw": layout.input(imgsz, frame_size),
                        "instances": layout.instances, "intra_threads": layout.threads,
                        "max_batch": layout.max_batch, "max_wait_ms": args.max_wait_ms.unwrap_or(gazegate_server::SchedulerConfig::default().max_wait_ms), "spinning": false,
                        "frame": "640x480 jpeg (synth)", "refused": refused, "dropped_late": dropped, "frames_answered": rs.iter().map(|r| r.latencies_ms.len()).sum::<usize>(),
                        "mean_batch": Spread::of(&rs.iter().map(|r| r.mean_batch).collect::<Vec<_>>()).median,
                        "sustained": sustained, "target_met": sustained && p99_m < 40.0,
                        "load_avg_1m": rs.iter().map(|r| r.load_1m).collect::<Vec<_>>(),
                    }));
                    let base = format!(
                        "serve/{imgsz}/{}/s{streams}/{}",
                        transport.name(),
                        layout.name()
                    );
                    for (what, unit, values) in [
                        ("fps", "frames/s", fps),
                        ("p50", "ms", p50),
                        ("p99", "ms", p99),
                    ] {
                        report(
                            Measurement {
                                name: format!("{base}/{what}"),
                                unit: unit.into(),
                                spread: Spread::of(&values),
                                params: p.clone(),
                            },
                            &mut out,
                        );
                    }
                    println!(
                        "  refused {refused}, dropped late {dropped}, mean batch {:.2}, sustained {sustained}, load {:.1}",
                        p["mean_batch"].as_f64().unwrap_or(f64::NAN),
                        rs.last().map_or(f64::NAN, |r| r.load_1m)
                    );
                }
                let gain = |a: usize, b: usize| -> Vec<f64> {
                    runs[a]
                        .iter()
                        .zip(&runs[b])
                        .map(|(x, y)| x.fps / y.fps)
                        .collect()
                };
                for (what, a, b) in GAINS {
                    let p = params(
                        json!({ "imgsz": imgsz, "streams": streams, "transport": transport.name(), "what": format!("achieved frames/s of {} over {}, paired per repeat", LAYOUTS[a].name(), LAYOUTS[b].name()) }),
                    );
                    report(
                        Measurement {
                            name: format!("serve/{imgsz}/{}/s{streams}/{what}", transport.name()),
                            unit: "x".into(),
                            spread: Spread::of(&gain(a, b)),
                            params: p,
                        },
                        &mut out,
                    );
                }
            }
        }
        rt.block_on(async {
            for s in servers {
                s.shutdown().await;
            }
        });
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

/// The pretrained yolov9-t exported to ONNX at `imgsz` with input `hw`, dynamic batch, at `dest`.
fn export_pretrained(
    dest: &std::path::Path,
    imgsz: usize,
    hw: [usize; 2],
) -> anyhow::Result<gazegate_models::export::OnnxModel> {
    use burn::prelude::Device;
    use gazegate_models::export::{Batch, ExportConfig};
    let weights = dest.with_extension("safetensors");
    gazegate_report::write_atomic(&weights, super::demo::PRETRAINED)?;
    let checkpoint = gazegate_models::read_checkpoint(&weights)?;
    let model = gazegate_models::YoloV9::from_checkpoint(&checkpoint, None, &Device::flex())?.0;
    let onnx = model.to_onnx(
        &ExportConfig::new(imgsz)
            .with_imgsz(hw)
            .with_batch(Batch::Dynamic),
    )?;
    onnx.save(dest)?;
    Ok(onnx)
}

/// `gazegate serve` as a child process on loopback ports of its own: its addresses once ready.
fn spawn_serve(
    model: &std::path::Path,
    extra: &[&str],
) -> anyhow::Result<(std::process::Child, gazegate_server::soak::Target)> {
    use std::io::BufRead;
    let mut child = std::process::Command::new(std::env::current_exe()?)
        .args([
            "serve",
            "--http",
            "127.0.0.1:0",
            "--grpc",
            "127.0.0.1:0",
            "--model",
        ])
        .arg(model)
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .spawn()?;
    let stdout = child
        .stdout
        .take()
        .ok_or_else(|| anyhow::anyhow!("no stdout of gazegate serve"))?;
    let mut addrs = None;
    let mut lines = std::io::BufReader::new(stdout).lines();
    for line in lines.by_ref() {
        let line = line?;
        let after = |scheme: &str| {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(scheme))
                .and_then(|a| a.parse::<std::net::SocketAddr>().ok())
        };
        if let (Some(http), Some(grpc)) = (after("http://"), after("grpc://")) {
            addrs = Some((http, grpc));
        }
        if line == "ready" {
            break;
        }
    }
    // Keep reading what it prints, so that it never writes into a closed pipe.
    std::thread::spawn(move || lines.for_each(drop));
    let Some((http, grpc)) = addrs else {
        let _ = child.kill();
        anyhow::bail!("gazegate serve exited before it was ready");
    };
    let pid = child.id();
    Ok((child, gazegate_server::soak::Target { http, grpc, pid }))
}

/// The soak (issue 19): a `gazegate serve` process with a short queue (4) and session idle time
/// (2 s), 4 sessions fed by 2 connections each as fast as they are answered, memory sampled
/// every 100 ms; then the clients go and the sessions and streams must follow.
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
    export_pretrained(&model, args.soak_imgsz, [args.soak_imgsz, args.soak_imgsz])?;
    let idle_s = 2.0;
    let (mut child, target) = spawn_serve(
        &model,
        &["--queue", "4", "--session-idle-s", &idle_s.to_string()],
    )?;
    let plan = SoakPlan {
        frames: args.soak_frames,
        sessions: 4,
        in_flight: 2,
        frame,
        sample_every: std::time::Duration::from_millis(100),
        settle: std::time::Duration::from_secs_f64(idle_s * 4.0 + 5.0),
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
    println!(
        "  live sessions / streams: before {:?}, during {:?}, after {:?} (settled in {:?} s); first error {:?}; passed {}",
        r.live_before,
        r.live_during,
        r.live_after,
        r.settled_s,
        r.first_error,
        r.passed()
    );
    let mut p = params(
        json!({ "imgsz": args.soak_imgsz, "frame": "320x240 jpeg (synth)", "queue_capacity": 4, "session_idle_s": idle_s, "sessions": plan.sessions, "connections_per_session": plan.in_flight, "growth_bound_mib": GROWTH_BOUND_MIB, "passed": r.passed() }),
    );
    p.insert("report".into(), serde_json::to_value(&r)?);
    let mut out = Vec::new();
    let one = |v: f64| Spread::of(&[v]);
    report(
        Measurement {
            name: "soak/answers_per_s".into(),
            unit: "answers/s".into(),
            spread: one(r.answers_per_s()),
            params: p.clone(),
        },
        &mut out,
    );
    report(
        Measurement {
            name: "soak/rss_growth".into(),
            unit: "MiB".into(),
            spread: one(m.growth_mib()),
            params: p,
        },
        &mut out,
    );
    Ok(out)
}
