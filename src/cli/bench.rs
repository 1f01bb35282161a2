//! `gazegate bench [area]`: the project's benchmarks in one place. Each prints what it measured,
//! on which machine, with min / median / max over repeats, and can write JSON.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Args, ValueEnum};
use gazegate_dataset::{AugmentConfig, Cache, DataConfig, Loader, LoaderConfig, Mosaic, Split, SynthConfig, synthesize};
use gazegate_report::bench::{Machine, Measurement, Spread};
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
    /// The gaze-gate service on loopback: S gRPC frame streams x 25 fps, with and without
    /// cross-session batching.
    Serve,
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
        results.extend(serve()?);
    }
    if let Some(path) = &args.json {
        let doc = json!({ "machine": machine, "results": results });
        gazegate_report::write_atomic(path, serde_json::to_string_pretty(&doc)?)?;
        println!("wrote {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn params(pairs: serde_json::Value) -> serde_json::Map<String, serde_json::Value> {
    pairs.as_object().cloned().unwrap_or_default()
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
            let config = SynthConfig { images: n, seed: r as u64, width: w, height: h, ..Default::default() };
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
    let data = DataConfig::load(tmp.path().join(format!("synth-640-{}", repeats - 1)).join("data.yaml"))?;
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
                params: params(json!({ "imgsz": imgsz, "batch": 8, "workers": threads, "images": loader.len(), "source": "640x480 jpeg", "cache": cache_name })),
            };
            report(m, &mut out);
        }
    }
    Ok(out)
}

/// Tick work time and period jitter of the control loop at 1 kHz (5000 ticks per repeat); the
/// figures are per-repeat percentiles, spread over repeats.
fn control(repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    let mut runs = Vec::new();
    for _ in 0..repeats {
        runs.push(gazegate_controller::bench_control_loop(5000)?);
    }
    let rate = runs[0].rate_hz;
    let figure = |name: &str, pick: &dyn Fn(&gazegate_controller::LoopBenchReport) -> f64| Measurement {
        name: name.to_string(),
        unit: "us".into(),
        spread: Spread::of(&runs.iter().map(pick).collect::<Vec<_>>()),
        params: params(json!({ "rate_hz": rate, "ticks": 5000, "plant": "simulator + safety wrapper" })),
    };
    let mut out = Vec::new();
    report(figure("control/tick/p50", &|r| r.tick_time.p50_us), &mut out);
    report(figure("control/tick/p99", &|r| r.tick_time.p99_us), &mut out);
    report(figure("control/jitter/p50", &|r| r.period_jitter.p50_us), &mut out);
    report(figure("control/jitter/p99", &|r| r.period_jitter.p99_us), &mut out);
    let overruns = Measurement {
        name: "control/overruns".into(),
        unit: "% of periods".into(),
        spread: Spread::of(&runs.iter().map(|r| 100.0 * r.overruns as f64 / r.ticks as f64).collect::<Vec<_>>()),
        params: params(json!({ "rate_hz": rate, "ticks": 5000, "overrun": "period > 1.5 x nominal" })),
    };
    report(overruns, &mut out);
    Ok(out)
}

/// The 1, 5 and 15 minute load averages (Linux), recorded with each figure: the machine this
/// runs on is often shared.
fn load_average() -> serde_json::Value {
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let loads: Vec<f64> = text.split_whitespace().take(3).filter_map(|v| v.parse().ok()).collect();
    json!(loads)
}

/// ONNX Runtime latency of our yolov9-t export (2 classes, fresh weights: latency does not depend
/// on the values) at 320 and 640, batch 1 and 8, on 2 intra-op threads without spinning; then
/// `predict` end to end per image on synthetic 640x480 JPEG frames, split into decode (read +
/// JPEG decode), letterbox (straight into the NCHW input), inference and post-processing
/// (confidence filter, NMS, un-letterbox), and the pre + post time as a share of the inference
/// time. The two sizes alternate inside each repeat, so a noisy machine slows both alike.
fn infer(repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    use burn::prelude::Device;
    use gazegate_infer::{Detector, PostprocessConfig, SessionConfig, preprocess};
    use gazegate_models::YoloV9Config;
    use gazegate_models::export::{Batch, ExportConfig};

    super::predict::ensure_onnxruntime()?;
    let threads = 2;
    let session = SessionConfig { intra_threads: threads, ..Default::default() };
    let load_before = load_average();
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
    let tmp = tempfile::tempdir()?;
    let config = SynthConfig { images: 10, seed: 3, width: 640, height: 480, ..Default::default() };
    synthesize(&config, tmp.path(), &|_| {})?;
    let mut files: Vec<_> = walkdir::WalkDir::new(tmp.path()).into_iter().filter_map(Result::ok).filter(|e| gazegate_dataset::is_image_path(e.path())).map(|e| e.into_path()).collect();
    files.sort();
    let first = preprocess::decode(&files[0])?;
    let post = PostprocessConfig::default().with_conf(0.25);
    let sizes = [320usize, 640];
    let mut detectors = Vec::new();
    for imgsz in sizes {
        let model = YoloV9Config::ultralytics_t(2).init(&Device::flex());
        let onnx = model.to_onnx(&ExportConfig::new(imgsz).with_batch(Batch::Dynamic))?;
        let detector = Detector::from_bytes(&onnx.bytes, std::path::Path::new("yolov9t.onnx"), session)?;
        // warm-up: ORT plans its memory on the first run of each shape
        for batch in [1usize, 8] {
            detector.run_raw(&vec![0.5f32; batch * 3 * imgsz * imgsz], batch)?;
        }
        detector.detect(std::slice::from_ref(&first), &post)?;
        detectors.push(detector);
    }
    const STAGES: [&str; 6] = ["decode", "letterbox", "infer", "postprocess", "total", "overhead"];
    // [size][batch 1, batch 8] ORT ms/image, and [size][stage] end-to-end values, per repeat
    let mut ort = vec![[Vec::new(), Vec::new()]; sizes.len()];
    let mut predict = vec![vec![Vec::new(); STAGES.len()]; sizes.len()];
    for _ in 0..repeats {
        for (k, (imgsz, detector)) in sizes.iter().zip(&detectors).enumerate() {
            for (b, batch) in [1usize, 8].into_iter().enumerate() {
                let input = vec![0.5f32; batch * 3 * imgsz * imgsz];
                let t = Instant::now();
                detector.run_raw(&input, batch)?;
                ort[k][b].push(ms(t.elapsed()) / batch as f64);
            }
            // End to end, one image at a time, as `predict` runs them.
            let (mut d, mut l, mut i, mut p) = (0.0, 0.0, 0.0, 0.0);
            for f in &files {
                let t = Instant::now();
                let img = preprocess::decode(f)?;
                d += ms(t.elapsed());
                let (_, times) = detector.detect_timed(std::slice::from_ref(&img), &post)?;
                l += ms(times.letterbox);
                i += ms(times.infer);
                p += ms(times.postprocess);
            }
            let n = files.len() as f64;
            let values = [d / n, l / n, i / n, p / n, (d + l + i + p) / n, 100.0 * (d + l + p) / i];
            for (stage, v) in predict[k].iter_mut().zip(values) {
                stage.push(v);
            }
        }
    }
    let load_after = load_average();
    let mut out = Vec::new();
    for (k, imgsz) in sizes.into_iter().enumerate() {
        for (b, batch) in [1usize, 8].into_iter().enumerate() {
            let m = Measurement {
                name: format!("infer/ort/{imgsz}/batch{batch}"),
                unit: "ms/image".into(),
                spread: Spread::of(&ort[k][b]),
                params: params(json!({ "model": "yolov9t nc=2", "imgsz": imgsz, "batch": batch, "intra_threads": threads, "spinning": false, "optimization": "all", "provider": "cpu", "onnxruntime": gazegate_infer::runtime::ORT_VERSION, "load_average_before": load_before, "load_average_after": load_after })),
            };
            report(m, &mut out);
        }
        for (stage, values) in STAGES.iter().zip(&predict[k]) {
            let unit = if *stage == "overhead" { "% of infer" } else { "ms/image" };
            let m = Measurement {
                name: format!("infer/predict/{imgsz}/{stage}"),
                unit: unit.into(),
                spread: Spread::of(values),
                params: params(json!({ "model": "yolov9t nc=2", "imgsz": imgsz, "batch": 1, "intra_threads": threads, "images": files.len(), "source": "640x480 jpeg (synth)", "conf": 0.25, "overhead": "(decode + letterbox + postprocess) / infer", "load_average_before": load_before, "load_average_after": load_after })),
            };
            report(m, &mut out);
        }
        // Fresh weights pass almost nothing at conf 0.25; the worst case is every anchor a
        // candidate (conf 0): NMS over all of them, max_det 300.
        let detector = &detectors[k];
        let (input, letterboxes) = detector.prepare(std::slice::from_ref(&first))?;
        let (head, dims) = detector.run_raw(&input, 1)?;
        let shape = gazegate_infer::HeadShape { classes: dims[1] - 4, anchors: dims[2] };
        let mut post_all = gazegate_infer::Postprocessor::new(PostprocessConfig::default().with_conf(0.0))?;
        let mut worst = Vec::new();
        for _ in 0..repeats {
            let t = Instant::now();
            post_all.run(&head, shape, Some(&letterboxes[0]))?;
            worst.push(ms(t.elapsed()));
        }
        let m = Measurement {
            name: format!("infer/postprocess-all-anchors/{imgsz}"),
            unit: "ms/image".into(),
            spread: Spread::of(&worst),
            params: params(json!({ "imgsz": imgsz, "anchors": dims[2], "conf": 0.0, "iou": 0.7, "max_det": 300 })),
        };
        report(m, &mut out);
    }
    println!("load average: {load_before} before, {load_after} after");
    Ok(out)
}

/// Training images/s of yolov9-t from scratch at batch 8, imgsz 320 and 640: full steps
/// (forward, assignment and loss, backward, SGD step, EMA update) on mosaic batches of synthetic
/// 640x480 scenes, 1 untimed step then 2 timed steps per repeat.
fn train(repeats: usize) -> anyhow::Result<Vec<Measurement>> {
    let tmp = tempfile::tempdir()?;
    let data = tmp.path().join("synth");
    synthesize(&SynthConfig { images: 40, seed: 0, width: 640, height: 480, val_fraction: 0.2, ..Default::default() }, &data, &|_| {})?;
    let threads = rayon::current_num_threads();
    let mut out = Vec::new();
    for imgsz in [320u32, 640] {
        let mut config = gazegate_train::TrainConfig::new(data.join("data.yaml"));
        config.imgsz = imgsz;
        config.batch = 8;
        config.optimizer = gazegate_train::optim::OptimizerChoice::Sgd;
        config.workers = threads;
        let scratch = tmp.path().join(format!("run-{imgsz}"));
        let rates = gazegate_train::bench::train_throughput(config, &scratch, gazegate_models::default_device(), 1, 2, repeats)?;
        let m = Measurement {
            name: format!("train/yolov9-t/{imgsz}"),
            unit: "images/s".into(),
            spread: Spread::of(&rates),
            params: params(json!({ "imgsz": imgsz, "batch": 8, "model": "yolov9-t (Ultralytics Detect head, nc 2)", "backend": "burn flex (CPU)", "threads": threads, "steps_per_repeat": 2, "optimizer": "SGD nesterov" })),
        };
        report(m, &mut out);
    }
    Ok(out)
}

/// Nearest-rank percentile of sorted values.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil().max(1.0) as usize;
    sorted[rank.min(sorted.len()) - 1]
}

/// What one load run measured.
struct ServeRun {
    fps: f64,
    latencies_ms: Vec<f64>,
    rejected: usize,
    mean_batch: f64,
}

/// `streams` gRPC `StreamFrames` calls, each sending one 640x480 JPEG frame with gaze every
/// 1/`fps` s for `seconds`, against an in-process server on loopback.
async fn serve_run(model: &std::path::Path, max_batch: usize, streams: usize, fps: f64, seconds: f64, frame: Vec<u8>) -> anyhow::Result<ServeRun> {
    use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient, stream_frames_request::Item};
    let mut config = gazegate_server::ServerConfig::default();
    config.http = "127.0.0.1:0".parse()?;
    config.grpc = "127.0.0.1:0".parse()?;
    config.scheduler.max_batch = max_batch;
    let detector = gazegate_server::OrtDetector::open(model, config.detector.session(), config.detector.postprocess())?;
    let mut server = gazegate_server::Server::start(config, Box::new(detector)).await?;
    server.ready().await?;
    let url = format!("http://{}", server.grpc_addr());
    let frames = (fps * seconds).round() as usize;
    let period = std::time::Duration::from_secs_f64(1.0 / fps);
    let t0 = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..streams {
        let (url, frame) = (url.clone(), frame.clone());
        tasks.push(tokio::spawn(async move {
            let mut client = GazeGateClient::connect(url).await?;
            let id = client.create_session(v1::CreateSessionRequest::default()).await?.into_inner().session_id;
            let (mut latencies, mut rejected, mut sent) = (Vec::new(), 0usize, 0usize);
            let mut tick = tokio::time::interval(period);
            while sent < frames {
                // One StreamFrames call; a refused frame ends it and a new one starts.
                let (tx, rx) = tokio::sync::mpsc::channel(8);
                tx.send(v1::StreamFramesRequest { item: Some(Item::SessionId(id.clone())) }).await?;
                let mut out = client.stream_frames(tokio_stream::wrappers::ReceiverStream::new(rx)).await?.into_inner();
                let mut pending = std::collections::VecDeque::new();
                loop {
                    tokio::select! {
                        _ = tick.tick(), if sent < frames => {
                            let t = sent as f64 / fps;
                            let gaze = Some(v1::GazeSample { timestamp_s: t, x: 0.5, y: 0.5, units: v1::GazeUnits::Normalized as i32 });
                            pending.push_back(Instant::now());
                            sent += 1;
                            if tx.send(v1::StreamFramesRequest { item: Some(Item::Frame(v1::Frame { timestamp_s: t, image: frame.clone(), gaze })) }).await.is_err() {
                                break;
                            }
                        }
                        d = out.message() => match d {
                            Ok(Some(_)) => {
                                if let Some(at) = pending.pop_front() {
                                    latencies.push(at.elapsed().as_secs_f64() * 1e3);
                                }
                                if sent >= frames && pending.is_empty() {
                                    return anyhow::Ok((latencies, rejected));
                                }
                            }
                            Ok(None) => return anyhow::Ok((latencies, rejected)),
                            Err(_) => {
                                rejected += 1;
                                break;
                            }
                        }
                    }
                }
            }
            anyhow::Ok((latencies, rejected))
        }));
    }
    let (mut latencies, mut rejected) = (Vec::new(), 0);
    for t in tasks {
        let (l, r) = t.await??;
        latencies.extend(l);
        rejected += r;
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let text = server.core().metrics.render();
    let read = |name: &str| text.lines().find(|l| l.starts_with(name)).and_then(|l| l.split_whitespace().nth(1)).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    let mean_batch = read("gazegate_inference_batch_size_sum") / read("gazegate_inference_batch_size_count");
    server.shutdown().await;
    latencies.sort_by(f64::total_cmp);
    Ok(ServeRun { fps: latencies.len() as f64 / elapsed, latencies_ms: latencies, rejected, mean_batch })
}

/// The service under load: 4 streams x 25 fps for 4 s at 320 and 640, batching on (max 8) and
/// off (1).
fn serve() -> anyhow::Result<Vec<Measurement>> {
    use burn::prelude::Device;
    use gazegate_models::YoloV9Config;
    use gazegate_models::export::{Batch, ExportConfig};

    super::predict::ensure_onnxruntime()?;
    let tmp = tempfile::tempdir()?;
    let config = SynthConfig { images: 1, seed: 7, width: 640, height: 480, ..Default::default() };
    synthesize(&config, &tmp.path().join("scene"), &|_| {})?;
    let frame_path = walkdir::WalkDir::new(tmp.path().join("scene")).into_iter().filter_map(Result::ok).find(|e| gazegate_dataset::is_image_path(e.path())).map(|e| e.into_path()).ok_or_else(|| anyhow::anyhow!("no synth frame"))?;
    let frame = std::fs::read(&frame_path)?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let (streams, fps, seconds) = (4usize, 25.0, 4.0);
    let mut out = Vec::new();
    for imgsz in [320usize, 640] {
        let model_path = tmp.path().join(format!("yolov9t-{imgsz}.onnx"));
        YoloV9Config::ultralytics_t(2).init(&Device::flex()).to_onnx(&ExportConfig::new(imgsz).with_batch(Batch::Dynamic))?.save(&model_path)?;
        for max_batch in [8usize, 1] {
            let run = rt.block_on(serve_run(&model_path, max_batch, streams, fps, seconds, frame.clone()))?;
            let p = params(json!({ "imgsz": imgsz, "streams": streams, "target_fps_per_stream": fps, "seconds": seconds, "max_batch": max_batch, "max_wait_ms": 2.0, "frame": "640x480 jpeg", "transport": "grpc StreamFrames, loopback", "rejected": run.rejected, "mean_batch": run.mean_batch, "frames": run.latencies_ms.len() }));
            for (what, unit, value) in [
                ("fps", "frames/s", run.fps),
                ("p50", "ms", percentile(&run.latencies_ms, 50.0)),
                ("p99", "ms", percentile(&run.latencies_ms, 99.0)),
            ] {
                report(Measurement { name: format!("serve/{imgsz}/batch{max_batch}/{what}"), unit: unit.into(), spread: Spread::of(&[value]), params: p.clone() }, &mut out);
            }
            println!("  rejected {}, mean batch {:.2}", run.rejected, run.mean_batch);
        }
    }
    Ok(out)
}
