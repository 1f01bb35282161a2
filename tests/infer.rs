//! `gazegate export` and `gazegate predict` end to end on synthetic scenes.

use std::path::Path;

use burn::prelude::*;
use gazegate_models::YoloV9Config;

use crate::util::{gazegate_in as gazegate, map50, pretrained, stderr, stdout};

/// A fresh 2-class yolov9-t saved as a native checkpoint (the tests check structure and parity,
/// not accuracy).
fn checkpoint(dir: &Path) -> std::path::PathBuf {
    let model = YoloV9Config::ultralytics_t(2).init(&Device::flex());
    let path = dir.join("model.safetensors");
    model.save(&path).unwrap();
    path
}

fn lines(text: &str) -> Vec<serde_json::Value> {
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect()
}

#[test]
fn export_then_predict_writes_one_json_line_per_image_with_named_boxes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let synth = gazegate(
        &[
            "dataset", "synth", "--out", "scenes", "--images", "5", "--seed", "1", "--imgsz",
            "160,120",
        ],
        root,
    );
    assert!(synth.status.success(), "{}", stderr(&synth));
    checkpoint(root);
    let export = gazegate(
        &[
            "export",
            "--weights",
            "model.safetensors",
            "--imgsz",
            "96",
            "--dynamic",
            "--names",
            "box-grasped,box-not-grasped",
            "--out",
            "model.onnx",
        ],
        root,
    );
    assert!(export.status.success(), "{}", stderr(&export));
    assert!(
        stdout(&export).contains("output0 [batch, 6, 189]"),
        "{}",
        stdout(&export)
    );
    assert!(
        stdout(&export).contains("{0: 'box-grasped', 1: 'box-not-grasped'}"),
        "{}",
        stdout(&export)
    );

    // conf 0: every anchor is a candidate, so each image has max_det boxes to print
    let args = [
        "--conf",
        "0",
        "--max-det",
        "3",
        "--batch",
        "2",
        "--save",
        "annotated",
    ];
    let mut onnx_args = vec![
        "predict",
        "--model",
        "model.onnx",
        "scenes/images/train",
        "scenes/images/val/*.jpg",
    ];
    onnx_args.extend(args);
    let out = gazegate(&onnx_args, root);
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = lines(&stdout(&out));
    assert_eq!(rows.len(), 5, "one line per image: {}", stdout(&out));
    for row in &rows {
        assert!(row["file"].as_str().unwrap().ends_with(".jpg"));
        assert_eq!(
            (row["width"].as_u64(), row["height"].as_u64()),
            (Some(160), Some(120))
        );
        let dets = row["detections"].as_array().unwrap();
        assert_eq!(dets.len(), 3, "{row}");
        for d in dets {
            let name = d["class_name"].as_str().unwrap();
            assert!(name == "box-grasped" || name == "box-not-grasped", "{d}");
            assert_eq!(
                d["class_id"].as_u64().unwrap() as usize,
                if name == "box-grasped" { 0 } else { 1 }
            );
            let b: Vec<f64> = ["x1", "y1", "x2", "y2"]
                .iter()
                .map(|k| d[k].as_f64().unwrap())
                .collect();
            assert!(
                b[0] <= b[2] && b[1] <= b[3] && b[0] >= 0.0 && b[2] <= 160.0 && b[3] <= 120.0,
                "{d}"
            );
            assert!((0.0..=1.0).contains(&d["confidence"].as_f64().unwrap()));
        }
    }
    let saved = std::fs::read_dir(root.join("annotated")).unwrap().count();
    assert_eq!(saved, 5);

    // the Burn model on the same images gives the same detections (parity through the CLI)
    let mut burn_args = vec![
        "predict",
        "--weights",
        "model.safetensors",
        "--imgsz",
        "96",
        "--names",
        "box-grasped,box-not-grasped",
        "scenes/images/train",
        "scenes/images/val/*.jpg",
    ];
    burn_args.extend(["--conf", "0", "--max-det", "3"]);
    let burn = gazegate(&burn_args, root);
    assert!(burn.status.success(), "{}", stderr(&burn));
    let burn_rows = lines(&stdout(&burn));
    for (a, b) in rows.iter().zip(&burn_rows) {
        assert_eq!(a["file"], b["file"]);
        for (da, db) in a["detections"]
            .as_array()
            .unwrap()
            .iter()
            .zip(b["detections"].as_array().unwrap())
        {
            assert_eq!(da["class_id"], db["class_id"]);
            let (sa, sb) = (
                da["confidence"].as_f64().unwrap(),
                db["confidence"].as_f64().unwrap(),
            );
            assert!((sa - sb).abs() <= 1e-4 * sb.abs().max(1e-6), "{da} vs {db}");
        }
    }
}

#[test]
fn predict_names_an_unreadable_image_and_a_missing_source() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    checkpoint(root);
    let export = gazegate(
        &[
            "export",
            "--weights",
            "model.safetensors",
            "--imgsz",
            "64",
            "--out",
            "m.onnx",
        ],
        root,
    );
    assert!(export.status.success(), "{}", stderr(&export));
    std::fs::write(root.join("broken.jpg"), b"no jpeg here").unwrap();
    let out = gazegate(&["predict", "--model", "m.onnx", "broken.jpg"], root);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("broken.jpg: unreadable image"),
        "{}",
        stderr(&out)
    );
    let missing = gazegate(&["predict", "--model", "m.onnx", "nowhere/*.png"], root);
    assert_eq!(missing.status.code(), Some(2));
    assert!(
        stderr(&missing).contains("nowhere/*.png: the pattern matches no file"),
        "{}",
        stderr(&missing)
    );
    let not_model = gazegate(&["predict", "--model", "broken.jpg", "m.onnx"], root);
    assert_eq!(not_model.status.code(), Some(2));
    assert!(
        stderr(&not_model).contains("broken.jpg: not a loadable ONNX model"),
        "{}",
        stderr(&not_model)
    );
}

/// `class x1 y1 x2 y2` in pixels from a YOLO label file of a `w` x `h` image.
fn label_boxes(path: &Path, w: f64, h: f64) -> Vec<(u64, [f64; 4])> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            let (cx, cy, bw, bh) = (v[1] * w, v[2] * h, v[3] * w, v[4] * h);
            (
                v[0] as u64,
                [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0],
            )
        })
        .collect()
}

fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &[f64; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    inter / (area(a) + area(b) - inter)
}

/// The short run of the test below: the pretrained yolov9-t the binary ships, fine-tuned for one
/// epoch (6 steps of batch 4) on 24 new synthetic 320x240 scenes of another seed at imgsz 256.
const SEED: &str = "11";
const FRAME: &str = "320,240";
const IMGSZ: &str = "256";
const TRAIN: [&str; 10] = [
    "--imgsz",
    IMGSZ,
    "--batch",
    "4",
    "--epochs",
    "1",
    "--close-mosaic",
    "0",
    "--workers",
    "2",
];

/// Boxes at least this many pixels on each side (of the 320x240 frame) are asserted; the
/// smallest, distant cartons are not always found.
const MIN_SIDE: f64 = 24.0;

/// The issue's "predict on synthetic scenes finds the drawn boxes after a short training run":
/// synth -> train (a short fine-tune of the shipped checkpoint) -> export -> predict, all through
/// the binary, and predict is asked about held-out scenes the run never saw: training, export,
/// ONNX Runtime inference and the pre/post-processing agree on where the boxes are.
#[test]
fn predict_finds_the_drawn_boxes_after_a_short_training_run() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let synth = gazegate(
        &[
            "dataset",
            "synth",
            "--out",
            "scenes",
            "--images",
            "48",
            "--seed",
            SEED,
            "--imgsz",
            FRAME,
            "--val-fraction",
            "0.5",
        ],
        root,
    );
    assert!(synth.status.success(), "{}", stderr(&synth));
    let weights = pretrained();
    let mut args = vec![
        "train",
        "scenes/data.yaml",
        "--weights",
        weights.to_str().unwrap(),
        "--project",
        "runs",
        "--name",
        "r",
    ];
    args.extend(TRAIN);
    let train = gazegate(&args, root);
    assert!(
        train.status.success(),
        "{}\n{}",
        stdout(&train),
        stderr(&train)
    );
    let export = gazegate(
        &[
            "export",
            "--weights",
            "runs/r/weights/last.safetensors",
            "--imgsz",
            IMGSZ,
            "--out",
            "model.onnx",
        ],
        root,
    );
    assert!(export.status.success(), "{}", stderr(&export));
    let out = gazegate(
        &[
            "predict",
            "--model",
            "model.onnx",
            "scenes/images/val",
            "--conf",
            "0.25",
        ],
        root,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let m = match_drawn_boxes(root, &stdout(&out), MIN_SIDE);
    assert!(
        m.found * 10 >= m.labels * 8,
        "found {} of {} drawn boxes",
        m.found,
        m.labels
    );
    assert!(
        m.right_class * 3 >= m.labels * 2,
        "{} of {} boxes with the right class",
        m.right_class,
        m.labels
    );
}

/// How `predict`'s detections match the drawn boxes.
struct Matches {
    /// Drawn boxes of at least the asked size.
    labels: usize,
    /// Of those, found by a detection with IoU >= 0.5.
    found: usize,
    /// Found with the right class.
    right_class: usize,
}

/// `predict`'s JSON lines `text` against the val labels of `root/scenes`, the boxes of at least
/// `min_side` px asserted: there are several, and at most a fifth of the detections match no
/// drawn box (of any size).
fn match_drawn_boxes(root: &Path, text: &str, min_side: f64) -> Matches {
    let (mut labels, mut found, mut right_class, mut detections, mut false_positives) =
        (0, 0, 0, 0, 0);
    for row in lines(text) {
        let file = Path::new(row["file"].as_str().unwrap());
        let (w, h) = (
            row["width"].as_f64().unwrap(),
            row["height"].as_f64().unwrap(),
        );
        let label_file = root
            .join("scenes/labels/val")
            .join(file.file_stem().unwrap())
            .with_extension("txt");
        let all_truth = label_boxes(&label_file, w, h);
        let dets: Vec<(u64, [f64; 4])> = row["detections"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| {
                let b: Vec<f64> = ["x1", "y1", "x2", "y2"]
                    .iter()
                    .map(|k| d[k].as_f64().unwrap())
                    .collect();
                (d["class_id"].as_u64().unwrap(), [b[0], b[1], b[2], b[3]])
            })
            .collect();
        let truth: Vec<_> = all_truth
            .iter()
            .filter(|(_, b)| b[2] - b[0] >= min_side && b[3] - b[1] >= min_side)
            .cloned()
            .collect();
        labels += truth.len();
        detections += dets.len();
        for (class, b) in &truth {
            let best = dets
                .iter()
                .map(|(c, d)| (iou(b, d), c))
                .max_by(|x, y| x.0.total_cmp(&y.0));
            if let Some((overlap, c)) = best
                && overlap >= 0.5
            {
                found += 1;
                right_class += usize::from(c == class);
            }
        }
        // a detection of a small (unasserted) carton is not a false positive either
        false_positives += dets
            .iter()
            .filter(|(_, d)| all_truth.iter().all(|(_, b)| iou(b, d) < 0.5))
            .count();
    }
    eprintln!(
        "{labels} drawn boxes of at least {min_side} px: {found} found (IoU >= 0.5), {right_class} with the right class; {detections} detections, {false_positives} false positives"
    );
    assert!(
        labels >= 2,
        "the scenes should hold several large boxes, got {labels}"
    );
    assert!(
        false_positives * 5 <= detections,
        "{false_positives} of {detections} detections match no drawn box"
    );
    Matches {
        labels,
        found,
        right_class,
    }
}

/// `export --imgsz H,W --int8`: the shipped checkpoint exported for 4:3 frames at 320 (a 256x320
/// input, 0.8 of the square's pixels) and quantized still finds the boxes of held-out 640x480
/// scenes, and the boxes come back in the frames' own pixels.
#[test]
fn a_rectangular_int8_export_finds_the_boxes_of_4_3_frames() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let synth = gazegate(
        &[
            "dataset",
            "synth",
            "--out",
            "scenes",
            "--images",
            "24",
            "--seed",
            "31",
            "--imgsz",
            "640,480",
            "--val-fraction",
            "0.5",
        ],
        root,
    );
    assert!(synth.status.success(), "{}", stderr(&synth));
    let weights = pretrained();
    let w = weights.to_str().unwrap();
    let export = gazegate(
        &[
            "export",
            "--weights",
            w,
            "--imgsz",
            "256,320",
            "--int8",
            "--data",
            "scenes/data.yaml",
            "--calib-images",
            "8",
            "--out",
            "rect.onnx",
        ],
        root,
    );
    assert!(export.status.success(), "{}", stderr(&export));
    assert!(
        stdout(&export).contains("images [1, 3, 256, 320]")
            && stdout(&export).contains("5 average pools"),
        "{}",
        stdout(&export)
    );
    let out = gazegate(
        &[
            "predict",
            "--model",
            "rect.onnx",
            "scenes/images/val",
            "--conf",
            "0.25",
        ],
        root,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        lines(&stdout(&out))
            .iter()
            .all(|r| r["width"] == 640 && r["height"] == 480),
        "{}",
        stdout(&out)
    );
    // The frames are twice the size of the test above's, so are the boxes. How well the classes
    // come out is the mAP's to say (below).
    let m = match_drawn_boxes(root, &stdout(&out), 2.0 * MIN_SIDE);
    assert!(
        m.found * 10 >= m.labels * 8,
        "found {} of {} drawn boxes",
        m.found,
        m.labels
    );
    // `eval` takes the rectangle's window of its square letterbox: the same mAP50 as the
    // float32 square export within 0.1 (12 held-out scenes; measured 0.80 against 0.84).
    let square = gazegate(
        &[
            "export",
            "--weights",
            w,
            "--imgsz",
            "320",
            "--names",
            "box-grasped,box-not-grasped",
            "--out",
            "square.onnx",
        ],
        root,
    );
    assert!(square.status.success(), "{}", stderr(&square));
    let (rect, square) = (
        map50("rect.onnx", "scenes/data.yaml", "eval-rect", root),
        map50("square.onnx", "scenes/data.yaml", "eval-square", root),
    );
    eprintln!("mAP50: int8 256x320 {rect:.3}, float32 320x320 {square:.3}");
    assert!(
        square > 0.6 && rect >= square - 0.1,
        "int8 256x320 mAP50 {rect} against float32 320x320 {square}"
    );
    // Portrait frames do not fit a landscape input: eval says so instead of cutting them.
    let portrait = gazegate(
        &[
            "dataset",
            "synth",
            "--out",
            "tall",
            "--images",
            "4",
            "--seed",
            "32",
            "--imgsz",
            "480,640",
            "--val-fraction",
            "0.5",
        ],
        root,
    );
    assert!(portrait.status.success(), "{}", stderr(&portrait));
    let tall = gazegate(
        &[
            "eval",
            "--model",
            "rect.onnx",
            "--data",
            "tall/data.yaml",
            "--out",
            "eval-tall",
        ],
        root,
    );
    assert!(
        !tall.status.success()
            && stderr(&tall).contains("does not fit the model's 320x256 input")
            && stderr(&tall).contains("tall/images/val/"),
        "{}",
        stderr(&tall)
    );

    let bad = gazegate(
        &[
            "export",
            "--weights",
            w,
            "--imgsz",
            "256,320,3",
            "--out",
            "x.onnx",
        ],
        root,
    );
    assert!(
        !bad.status.success() && stderr(&bad).contains("--imgsz") && !root.join("x.onnx").exists(),
        "{}",
        stderr(&bad)
    );
    let odd = gazegate(
        &[
            "export",
            "--weights",
            w,
            "--imgsz",
            "250,320",
            "--out",
            "y.onnx",
        ],
        root,
    );
    assert!(
        !odd.status.success() && stderr(&odd).contains("250x320") && !root.join("y.onnx").exists(),
        "{}",
        stderr(&odd)
    );
}

/// The `dims: [ ... ]` of the tensor `name` in a Triton `config.pbtxt`, and its data type.
fn pbtxt_tensor(text: &str, name: &str) -> (Vec<usize>, String) {
    let line = text
        .lines()
        .find(|l| l.contains(&format!("name: \"{name}\"")))
        .unwrap_or_else(|| panic!("no tensor {name} in {text}"));
    let dims = line
        .split("dims: [")
        .nth(1)
        .unwrap()
        .split(']')
        .next()
        .unwrap();
    let dims = dims.split(',').map(|d| d.trim().parse().unwrap()).collect();
    let data_type = line
        .split("data_type: ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap();
    (dims, data_type.to_string())
}

fn pbtxt_value(text: &str, key: &str) -> String {
    let line = text
        .lines()
        .find(|l| l.starts_with(key))
        .unwrap_or_else(|| panic!("no {key}: {text}"));
    line[key.len()..].trim().trim_matches('"').to_string()
}

#[test]
fn a_triton_repository_is_written_whose_config_agrees_with_the_exported_graph() {
    use gazegate_infer::{Detector, session::InputBatch};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let weights = pretrained();
    let weights = weights.to_str().unwrap();
    for (name, batch_args) in [
        ("dynamic", vec!["--dynamic"]),
        ("fixed", vec!["--batch", "2"]),
    ] {
        let mut args = vec![
            "export",
            "--weights",
            weights,
            "--imgsz",
            "96,128",
            "--names",
            "box-grasped,box-not-grasped",
        ];
        args.extend(&batch_args);
        args.extend(["--out", "m.onnx", "--triton", "repo", "--triton-name", name]);
        let out = gazegate(&args, root);
        assert!(out.status.success(), "{}", stderr(&out));
        let model_dir = root.join("repo").join(name);
        let config = std::fs::read_to_string(model_dir.join("config.pbtxt")).unwrap();
        // The repository's model is the exported file, byte for byte.
        let onnx = model_dir.join("1/model.onnx");
        assert_eq!(
            std::fs::read(&onnx).unwrap(),
            std::fs::read(root.join("m.onnx")).unwrap()
        );
        // ONNX Runtime's reading of the graph against what the config tells Triton.
        let detector = Detector::open(&onnx, Default::default()).unwrap();
        let info = detector.info();
        assert_eq!(pbtxt_value(&config, "name:"), name);
        assert_eq!(pbtxt_value(&config, "platform:"), "onnxruntime_onnx");
        let (input, in_type) = pbtxt_tensor(&config, &info.input);
        let (output, out_type) = pbtxt_tensor(&config, &info.output);
        assert_eq!(
            (in_type.as_str(), out_type.as_str()),
            ("TYPE_FP32", "TYPE_FP32")
        );
        let [h, w] = info.imgsz;
        let anchors = info.anchors.unwrap();
        let max_batch: usize = pbtxt_value(&config, "max_batch_size:").parse().unwrap();
        match info.batch {
            InputBatch::Dynamic => {
                assert_eq!(max_batch, 8, "{config}");
                assert_eq!(input, [3, h, w]);
                assert_eq!(output, [4 + info.classes, anchors]);
                assert!(config.contains("dynamic_batching"), "{config}");
            }
            InputBatch::Fixed(n) => {
                assert_eq!((name, n, max_batch), ("fixed", 2, 0), "{config}");
                assert_eq!(input, [n, 3, h, w]);
                assert_eq!(output, [n, 4 + info.classes, anchors]);
                assert!(!config.contains("dynamic_batching"), "{config}");
            }
        }
        assert!(
            config.contains("string_value: \"box-grasped,box-not-grasped\""),
            "{config}"
        );
        assert_eq!((h, w), (96, 128));
    }
    // A second model of the same name is refused; the first stays.
    let again = gazegate(
        &[
            "export",
            "--weights",
            weights,
            "--imgsz",
            "64",
            "--out",
            "n.onnx",
            "--triton",
            "repo",
            "--triton-name",
            "fixed",
        ],
        root,
    );
    assert_eq!(again.status.code(), Some(2), "{}", stdout(&again));
    assert!(
        stderr(&again).contains("already holds a model `fixed`"),
        "{}",
        stderr(&again)
    );
}
