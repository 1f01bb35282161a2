//! Synthetic scene generator throughput: `cargo bench -p gazegate-synth --bench synth`.
//!
//! Prints images per second for whole runs of `synthesize` (sample, render, JPEG encode, write)
//! at 320x240 and 640x480 on the global rayon pool, plus the single-thread render-only rate
//! (scene sampling and painting, no JPEG) to show where the time goes. Set `SYNTH_BENCH_IMAGES`
//! to change the count.

use std::time::Instant;

use gazegate_synth::{Scene, SynthConfig, image_rng, synthesize};

fn main() {
    let images: usize = std::env::var("SYNTH_BENCH_IMAGES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(400);
    println!("rayon threads: {}", rayon::current_num_threads());
    for (width, height) in [(320u32, 240u32), (640, 480)] {
        // One thread: where the time goes.
        let n = images / 4;
        let t = Instant::now();
        for i in 0..n {
            let mut rng = image_rng(1, i);
            let scene = Scene::random(&mut rng, width, height);
            std::hint::black_box(scene.render(&mut rng));
        }
        let render = n as f64 / t.elapsed().as_secs_f64();
        let dir = tempfile::tempdir().expect("temp dir");
        let config = SynthConfig {
            images,
            seed: 1,
            width,
            height,
            ..SynthConfig::default()
        };
        let t = Instant::now();
        let summary = synthesize(&config, &dir.path().join("out"), &|_| {}).expect("synthesize");
        let whole = images as f64 / t.elapsed().as_secs_f64();
        println!(
            "{width}x{height}: synthesize {whole:.0} img/s ({} images, all threads); one thread, render only: {render:.0} img/s; boxes {:?}, background {}",
            summary.images, summary.boxes_per_class, summary.background_images
        );
    }
}
