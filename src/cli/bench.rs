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
    /// Training throughput of yolov9-t (batch 8, imgsz 320 and 640): minutes, so not in `all`.
    Train,
    /// Dataset and control.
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
    if args.area == Area::Train {
        results.extend(train(args.repeats.max(1))?);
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
