//! Pre-processing time per image on synthetic 640x480 JPEG frames: decode, then the two ways to
//! letterbox into the model input at 320 and 640 (the loader's canvas followed by `to_nchw`, and
//! `prepare_batch`, which writes the input directly; both give the same values, checked here).
//! `cargo bench -p gazegate-infer --bench preprocess`.
//!
//! The variants alternate inside each repeat, so a noisy shared machine slows them alike; medians
//! over the repeats are printed with the load average. For an instruction profile that the noise
//! cannot touch, name one stage and run it under callgrind:
//! `valgrind --tool=callgrind target/release/deps/preprocess-HASH decode|canvas|planar [imgsz]`.

use std::time::Instant;

use gazegate_infer::preprocess;
use gazegate_report::bench::{Machine, Spread};
use gazegate_synth::{SynthConfig, synthesize};
use image::RgbImage;

/// The frames as JPEG bytes, with their file names.
fn frames(count: usize) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    let tmp = tempfile::tempdir().expect("temporary folder");
    let out = tmp.path().join("synth");
    let config = SynthConfig {
        images: count,
        seed: 3,
        width: 640,
        height: 480,
        val_fraction: 0.0,
        ..Default::default()
    };
    synthesize(&config, &out, &|_| {}).expect("synthetic frames");
    let mut files =
        gazegate_dataset::image_files(&[out.join("images/train")]).expect("listing the frames");
    files.sort();
    files
        .into_iter()
        .map(|f| {
            let bytes = std::fs::read(&f).expect("reading a frame");
            (f, bytes)
        })
        .collect()
}

fn decode_all(frames: &[(std::path::PathBuf, Vec<u8>)]) -> Vec<RgbImage> {
    frames
        .iter()
        .map(|(path, bytes)| preprocess::decode_bytes(bytes, path).expect("decodable frame"))
        .collect()
}

fn canvas(image: &RgbImage, imgsz: u32) -> Vec<f32> {
    let p = preprocess::letterbox(image, (imgsz, imgsz));
    preprocess::to_nchw(&[&p.image])
}

fn planar(image: &RgbImage, imgsz: u32) -> Vec<f32> {
    preprocess::prepare_batch(std::slice::from_ref(image), (imgsz, imgsz)).0
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let frames = frames(10);
    let images = decode_all(&frames);
    if let Some(stage) = args.first() {
        // One stage, 20 passes over the frames: the thing to profile.
        let imgsz = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(320);
        for _ in 0..20 {
            match stage.as_str() {
                "decode" => drop(decode_all(&frames)),
                "canvas" => images.iter().for_each(|i| drop(canvas(i, imgsz))),
                "planar" => images.iter().for_each(|i| drop(planar(i, imgsz))),
                other => panic!("unknown stage {other}: decode, canvas or planar"),
            }
        }
        return;
    }
    println!(
        "machine: {}; load average {}",
        Machine::detect(),
        load_average()
    );
    for imgsz in [320u32, 640] {
        for image in &images {
            assert!(
                canvas(image, imgsz) == planar(image, imgsz),
                "the two paths must give the same input"
            );
        }
    }
    let repeats = 9;
    let n = images.len() as f64;
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3 / n;
    let (mut decode, mut by_size) = (
        Vec::new(),
        [(Vec::new(), Vec::new()), (Vec::new(), Vec::new())],
    );
    for _ in 0..repeats {
        let t = Instant::now();
        std::hint::black_box(decode_all(&frames));
        decode.push(ms(t));
        for (k, imgsz) in [320u32, 640].into_iter().enumerate() {
            let t = Instant::now();
            images
                .iter()
                .for_each(|i| drop(std::hint::black_box(canvas(i, imgsz))));
            by_size[k].0.push(ms(t));
            let t = Instant::now();
            images
                .iter()
                .for_each(|i| drop(std::hint::black_box(planar(i, imgsz))));
            by_size[k].1.push(ms(t));
        }
    }
    let line = |name: &str, v: &[f64]| {
        let s = Spread::of(v);
        println!(
            "{name:<36} median {:>7.3} ms/image (min {:.3}, max {:.3}, n = {})",
            s.median, s.min, s.max, s.n
        );
        s.median
    };
    line("preprocess/decode/640x480-jpeg", &decode);
    for (k, imgsz) in [320u32, 640].into_iter().enumerate() {
        let old = line(&format!("preprocess/{imgsz}/canvas+to_nchw"), &by_size[k].0);
        let new = line(&format!("preprocess/{imgsz}/prepare_batch"), &by_size[k].1);
        println!(
            "{:<36} {:.2}x faster",
            format!("preprocess/{imgsz}/ratio"),
            old / new
        );
    }
    println!("load average after: {}", load_average());
}
