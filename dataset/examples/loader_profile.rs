//! Where a mosaic sample's time goes (run with `cargo run --release -p gazegate-dataset --example
//! loader_profile -- DATA.yaml`).
use gazegate_dataset::{AugmentConfig, Cache, DataConfig, Loader, LoaderConfig, Mosaic, Split};
use std::time::Instant;
fn main() {
    let yaml = std::env::args().nth(1).expect("data.yaml");
    let data = DataConfig::load(&yaml).unwrap();
    for (name, aug) in [
        ("full", AugmentConfig::default()),
        (
            "no-hsv",
            AugmentConfig {
                hsv_h: 0.0,
                hsv_s: 0.0,
                hsv_v: 0.0,
                ..Default::default()
            },
        ),
    ] {
        let config = LoaderConfig {
            imgsz: 640,
            batch_size: 8,
            workers: 1,
            augment: Some(aug),
            cache: Cache::Ram,
            ..Default::default()
        };
        let (loader, _) = Loader::from_split(&data, Split::Train, config).unwrap();
        for p in 0..loader.len() {
            loader.sample(0, p, Mosaic::On).unwrap();
        }
        let t = Instant::now();
        let n = loader.len().min(40);
        for p in 0..n {
            std::hint::black_box(loader.sample(1, p, Mosaic::On).unwrap());
        }
        println!(
            "{name}: {:.2} ms per mosaic sample (1 thread, cached)",
            t.elapsed().as_secs_f64() * 1000.0 / n as f64
        );
        let t = Instant::now();
        for b in 0..5 {
            std::hint::black_box(loader.batch(1, b, Mosaic::On).unwrap());
        }
        println!(
            "{name}: {:.2} ms per batch of 8 incl. collate",
            t.elapsed().as_secs_f64() * 1000.0 / 5.0
        );
    }
}
