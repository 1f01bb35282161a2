//! `gazegate bench infer`: ONNX Runtime's latency per image at batch 1 and 8, and `predict` end
//! to end split into its stages, for exported models the caller provides (the CLI exports a
//! yolov9-t with fresh weights: latency does not depend on the values).

use std::path::{Path, PathBuf};
use std::time::Instant;

use gazegate_report::bench::{Measurement, Spread, load_averages, params};
use serde_json::json;

use crate::{Detector, Error, PostprocessConfig, SessionConfig, preprocess};

/// One exported model and its square input size.
#[derive(Debug, Clone)]
pub struct BenchModel {
    /// Input side in pixels.
    pub imgsz: usize,
    /// The ONNX model (dynamic batch).
    pub onnx: Vec<u8>,
}

/// The figures, and the load average before and after (the machine is often shared).
#[derive(Debug, Clone)]
pub struct InferBench {
    /// Every figure, in the order measured.
    pub measurements: Vec<Measurement>,
    /// `/proc/loadavg` before the first repeat.
    pub load_before: [f64; 3],
    /// `/proc/loadavg` after the last.
    pub load_after: [f64; 3],
}

/// ONNX Runtime latency of each model at batch 1 and 8, on 2 intra-op threads without spinning; then
/// `predict` end to end per image on synthetic 640x480 JPEG frames, split into decode (read +
/// JPEG decode), letterbox (straight into the NCHW input), inference and post-processing
/// (confidence filter, NMS, un-letterbox), and the pre + post time as a share of the inference
/// time; then the same images as `predict` runs them, decoding and letterboxing ahead on a
/// second thread, with the wall time it adds to that pass's inference time. The two sizes
/// alternate inside each repeat, so a noisy machine slows both alike.
pub fn infer_bench(
    models: &[BenchModel],
    files: &[PathBuf],
    repeats: usize,
    threads: usize,
) -> Result<InferBench, Error> {
    let session = SessionConfig {
        intra_threads: threads,
        ..Default::default()
    };
    let load_before = json!(load_averages());
    let ms = |d: std::time::Duration| d.as_secs_f64() * 1e3;
    let Some(first) = files.first() else {
        return Err(Error::Image {
            path: PathBuf::new(),
            reason: "the inference benchmark needs at least one image".into(),
        });
    };
    let first = preprocess::decode(first)?;
    let post = PostprocessConfig::default().with_conf(0.25);
    let sizes: Vec<usize> = models.iter().map(|m| m.imgsz).collect();
    let mut detectors = Vec::new();
    for m in models {
        let imgsz = m.imgsz;
        let detector = Detector::from_bytes(&m.onnx, Path::new("yolov9t.onnx"), session)?;
        // warm-up: ORT plans its memory on the first run of each shape
        for batch in [1usize, 8] {
            detector.run_raw(&vec![0.5f32; batch * 3 * imgsz * imgsz], batch)?;
        }
        detector.detect(std::slice::from_ref(&first), &post)?;
        detectors.push(detector);
    }
    const STAGES: [&str; 9] = [
        "decode",
        "letterbox",
        "infer",
        "postprocess",
        "total",
        "overhead",
        "pipelined",
        "pipelined-infer",
        "pipelined-overhead",
    ];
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
            for f in files {
                let t = Instant::now();
                let img = preprocess::decode(f)?;
                d += ms(t.elapsed());
                let (_, times) = detector.detect_timed(std::slice::from_ref(&img), &post)?;
                l += ms(times.letterbox);
                i += ms(times.infer);
                p += ms(times.postprocess);
            }
            // As `predict` runs them: decoding and letterboxing ahead on a thread of their own.
            // The overhead is the wall time beyond this pass's own inference time; that the
            // reading thread does not slow the model shows as `pipelined-infer` against `infer`.
            let t = Instant::now();
            let mut pi = 0.0;
            for d in
                crate::prefetch::DecodeAhead::letterboxed(files.to_vec(), 2, detector.input_size())
            {
                d.image?;
                let (input, letterbox) = d.input.ok_or_else(|| Error::Image {
                    reason: format!("{}: not prepared", d.path.display()),
                    path: d.path.clone(),
                })?;
                pi += ms(detector
                    .detect_prepared_timed(&input, std::slice::from_ref(&letterbox), &post)?
                    .1
                    .infer);
            }
            let wall = ms(t.elapsed());
            let n = files.len() as f64;
            let values = [
                d / n,
                l / n,
                i / n,
                p / n,
                (d + l + i + p) / n,
                100.0 * (d + l + p) / i,
                wall / n,
                pi / n,
                100.0 * (wall - pi) / pi,
            ];
            for (stage, v) in predict[k].iter_mut().zip(values) {
                stage.push(v);
            }
        }
    }
    let load_after = json!(load_averages());
    let mut out = Vec::new();
    for (k, &imgsz) in sizes.iter().enumerate() {
        for (b, batch) in [1usize, 8].into_iter().enumerate() {
            let m = Measurement {
                name: format!("infer/ort/{imgsz}/batch{batch}"),
                unit: "ms/image".into(),
                spread: Spread::of(&ort[k][b]),
                params: params(
                    json!({ "model": "yolov9t nc=2", "imgsz": imgsz, "batch": batch, "intra_threads": threads, "spinning": false, "optimization": "all", "provider": "cpu", "onnxruntime": crate::runtime::ORT_VERSION, "load_average_before": load_before, "load_average_after": load_after }),
                ),
            };
            out.push(m);
        }
        for (stage, values) in STAGES.iter().zip(&predict[k]) {
            let unit = if stage.ends_with("overhead") {
                "% of infer"
            } else {
                "ms/image"
            };
            let m = Measurement {
                name: format!("infer/predict/{imgsz}/{stage}"),
                unit: unit.into(),
                spread: Spread::of(values),
                params: params(
                    json!({ "model": "yolov9t nc=2", "imgsz": imgsz, "batch": 1, "intra_threads": threads, "images": files.len(), "source": "640x480 jpeg (synth)", "conf": 0.25, "overhead": "(decode + letterbox + postprocess) / infer", "pipelined_overhead": "(wall time, reading ahead on a second thread - that pass's infer time) / that infer time", "load_average_before": load_before, "load_average_after": load_after }),
                ),
            };
            out.push(m);
        }
        // Fresh weights pass almost nothing at conf 0.25; the worst case is every anchor a
        // candidate (conf 0): NMS over all of them, max_det 300.
        let detector = &detectors[k];
        let (input, letterboxes) = detector.prepare(std::slice::from_ref(&first));
        let (head, dims) = detector.run_raw(&input, 1)?;
        let shape = crate::HeadShape {
            classes: dims[1] - 4,
            anchors: dims[2],
        };
        let mut post_all = crate::Postprocessor::new(PostprocessConfig::default().with_conf(0.0))?;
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
            params: params(
                json!({ "imgsz": imgsz, "anchors": dims[2], "conf": 0.0, "iou": 0.7, "max_det": 300 }),
            ),
        };
        out.push(m);
    }
    Ok(InferBench {
        measurements: out,
        load_before: serde_json::from_value(load_before).unwrap_or_default(),
        load_after: serde_json::from_value(load_after).unwrap_or_default(),
    })
}
