//! `gazegate bench dataset`: synthesis speed at two frame sizes, then the training loader's
//! throughput with mosaic at 320 and 640, without and with the RAM cache.

use std::path::Path;
use std::time::Instant;

use gazegate_dataset::{AugmentConfig, Cache, DataConfig, Loader, LoaderConfig, Mosaic, Split};
use gazegate_report::bench::{Measurement, Spread, params};
use serde_json::json;

use crate::{Result, SynthConfig, synthesize};

/// The figures, each written under the scratch folder `dir` (its scenes are left there).
pub fn dataset_bench(dir: &Path, repeats: usize) -> Result<Vec<Measurement>> {
    let repeats = repeats.max(1);
    let threads = rayon::current_num_threads();
    let mut out = Vec::new();
    for (w, h, n) in [(320u32, 240u32, 200usize), (640, 480, 100)] {
        let mut rates = Vec::new();
        for r in 0..repeats {
            let scenes = dir.join(format!("synth-{w}-{r}"));
            let config = SynthConfig {
                images: n,
                seed: r as u64,
                width: w,
                height: h,
                ..Default::default()
            };
            let t = Instant::now();
            synthesize(&config, &scenes, &|_| {})?;
            rates.push(n as f64 / t.elapsed().as_secs_f64());
            if r + 1 < repeats {
                std::fs::remove_dir_all(&scenes).map_err(gazegate_dataset::io_error(&scenes))?;
            }
        }
        out.push(Measurement {
            name: format!("synth/{w}x{h}"),
            unit: "images/s".into(),
            spread: Spread::of(&rates),
            params: params(json!({ "images": n, "threads": threads, "format": "jpeg" })),
        });
    }
    // The loader reads the 640x480 scenes written above.
    let yaml = dir
        .join(format!("synth-640-{}", repeats - 1))
        .join("data.yaml");
    let data = DataConfig::load(yaml)?;
    for imgsz in [320u32, 640] {
        for cache in [Cache::None, Cache::Ram] {
            out.push(loader_figure(&data, imgsz, cache, threads, repeats)?);
        }
    }
    Ok(out)
}

/// Mosaic batches of 8 per second at `imgsz`, one epoch per repeat.
fn loader_figure(
    data: &DataConfig,
    imgsz: u32,
    cache: Cache,
    threads: usize,
    repeats: usize,
) -> Result<Measurement> {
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
    let (loader, _) = Loader::from_split(data, Split::Train, config)?;
    if cache == Cache::Ram {
        // Fill the cache first: the figure is the steady state of later epochs.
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
    Ok(Measurement {
        name: format!("loader/mosaic/{imgsz}/cache-{cache_name}"),
        unit: "images/s".into(),
        spread: Spread::of(&rates),
        params: params(json!({
            "imgsz": imgsz, "batch": 8, "workers": threads, "images": loader.len(),
            "source": "640x480 jpeg", "cache": cache_name,
        })),
    })
}
