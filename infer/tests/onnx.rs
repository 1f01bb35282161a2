//! Export → ONNX Runtime parity, the ONNX checker, the shared fixture, and bad model files.
//!
//! Needs the ONNX Runtime library: the tests provision it like `scripts/test` does (running
//! `scripts/onnxruntime`, which installs the pinned PyPI wheel into the project cache) when it is
//! not there yet.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Once;

use burn::prelude::*;
use gazegate_infer::{Detector, Error, InputBatch, SessionConfig, runtime};
use gazegate_models::export::{Batch, ExportConfig, Precision};
use gazegate_models::{YoloV9, read_checkpoint};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fixture(name: &str) -> PathBuf {
    repo().join("tests/fixtures/yolov9t").join(name)
}

/// Provision ONNX Runtime (and, with `checker`, the onnx Python package) once per test binary.
fn provision(checker: bool) {
    static ORT: Once = Once::new();
    static CHECKER: Once = Once::new();
    let run = |args: &[&str]| {
        let status = Command::new(repo().join("scripts/onnxruntime"))
            .args(args)
            .stdout(std::process::Stdio::null())
            .status()
            .expect("run scripts/onnxruntime");
        assert!(status.success(), "scripts/onnxruntime {args:?} failed");
    };
    ORT.call_once(|| {
        if runtime::locate().is_err() {
            run(&[]);
        }
    });
    if checker {
        CHECKER.call_once(|| run(&["--checker"]));
    }
}

fn fixture_model() -> YoloV9 {
    let ckpt = read_checkpoint(fixture("yolov9t.safetensors")).expect("fixture checkpoint");
    YoloV9::from_checkpoint(&ckpt, None, &Device::flex())
        .expect("fixture loads")
        .0
}

fn burn_forward(model: &YoloV9, input: &[f32], dims: [usize; 4]) -> Vec<f32> {
    let x = Tensor::<4>::from_data(TensorData::new(input.to_vec(), dims), &Device::flex());
    model
        .forward(x)
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap()
}

/// Deterministic pseudo-random pixels in [0, 1] (a 64-bit LCG; no test depends on the values).
fn pixels(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect()
}

/// Parity norm: the boxes (rows 0–3) within `rel` × their largest absolute value (pixels); each
/// class score within `rel` relative to itself or [`SCORE_ABS`] absolute, whichever is larger.
/// The absolute floor is ONNX Runtime's, not ours: its CPU Sigmoid (MLAS
/// `MlasComputeLogistic`, a rational approximation) is accurate to about 1e-7 absolute, not
/// relative, and these weights give scores near 1e-5 (measured: ORT 8.0764e-6 vs Burn 8.1681e-6).
/// 1e-6 is the fixture README's score tolerance; detection thresholds are 1e-3 and above.
fn assert_parity(what: &str, ort: &[f32], burn: &[f32], rows: usize, anchors: usize, rel: f32) {
    assert_eq!(ort.len(), burn.len(), "{what}: lengths");
    let images = burn.len() / (rows * anchors);
    let mut worst_box = 0f32;
    let mut worst_score = 0f32;
    for i in 0..images {
        let base = i * rows * anchors;
        let boxes = base..base + 4 * anchors;
        let scale = burn[boxes.clone()].iter().fold(0f32, |m, v| m.max(v.abs()));
        for k in boxes {
            worst_box = worst_box.max((ort[k] - burn[k]).abs() / scale);
        }
        for k in base + 4 * anchors..base + rows * anchors {
            // the error as a fraction of what the norm allows
            let allowed = (rel * burn[k].abs()).max(SCORE_ABS);
            worst_score = worst_score.max((ort[k] - burn[k]).abs() / allowed);
        }
    }
    eprintln!(
        "{what}: worst box error {worst_box:.2e} of the largest box value; worst score error {worst_score:.2} of max({rel:e} relative, {SCORE_ABS:e})"
    );
    assert!(
        worst_box <= rel,
        "{what}: boxes differ by {worst_box} of their scale"
    );
    assert!(
        worst_score <= 1.0,
        "{what}: scores differ by {worst_score} of the bound"
    );
}

/// Absolute floor of the score comparison (see [`assert_parity`]).
const SCORE_ABS: f32 = 1e-6;

#[test]
fn a_static_export_runs_in_onnx_runtime_as_the_burn_model_does() {
    provision(false);
    let model = fixture_model();
    let input = pixels(3 * 64 * 64, 1);
    let expected = burn_forward(&model, &input, [1, 3, 64, 64]);
    let onnx = fixture_model().to_onnx(&ExportConfig::new(64)).unwrap();
    assert_eq!(onnx.output_shape, [1, 84, 84]);
    let det = Detector::from_bytes(
        &onnx.bytes,
        Path::new("static.onnx"),
        SessionConfig::default(),
    )
    .unwrap();
    assert_eq!(det.info().batch, InputBatch::Fixed(1));
    assert_eq!(
        (det.info().input.as_str(), det.info().output.as_str()),
        ("images", "output0")
    );
    assert_eq!(det.info().imgsz, [64, 64]);
    assert_eq!(det.info().classes, 80);
    let (actual, dims) = det.run_raw(&input, 1).unwrap();
    assert_eq!(dims, [1, 84, 84]);
    assert_parity("static 64", &actual, &expected, 84, 84, 1e-4);
}

#[test]
fn a_dynamic_batch_export_runs_two_images_as_the_burn_model_does() {
    provision(false);
    let model = fixture_model();
    let input = pixels(2 * 3 * 96 * 96, 2);
    let expected = burn_forward(&model, &input, [2, 3, 96, 96]);
    let onnx = fixture_model()
        .to_onnx(&ExportConfig::new(96).with_batch(Batch::Dynamic))
        .unwrap();
    let det = Detector::from_bytes(
        &onnx.bytes,
        Path::new("dynamic.onnx"),
        SessionConfig::default(),
    )
    .unwrap();
    assert_eq!(det.info().batch, InputBatch::Dynamic);
    let anchors = 12 * 12 + 6 * 6 + 3 * 3;
    let (actual, dims) = det.run_raw(&input, 2).unwrap();
    assert_eq!(dims, [2, 84, anchors]);
    assert_parity("dynamic 96 batch 2", &actual, &expected, 84, anchors, 1e-4);
    // the second image alone gives its own rows of the batch
    let (single, _) = det.run_raw(&input[3 * 96 * 96..], 1).unwrap();
    assert_parity(
        "dynamic 96 batch 1 vs 2",
        &single,
        &actual[84 * anchors..],
        84,
        anchors,
        1e-5,
    );
}

#[test]
fn a_rectangular_export_letterboxes_frames_to_its_own_shape() {
    // `export --imgsz 64,96` (H, W): the graph runs a 64x96 input as the Burn model does, frames
    // are letterboxed to that rectangle (a 160x100 frame scales by 0.6 to 96x60, 2 grey rows
    // above and below), and it quantizes and runs as int8 at that shape.
    provision(false);
    let model = fixture_model();
    let onnx = fixture_model()
        .to_onnx(&ExportConfig::new(96).with_imgsz([64, 96]))
        .unwrap();
    let anchors = 8 * 12 + 4 * 6 + 2 * 3;
    assert_eq!(onnx.output_shape, [1, 84, anchors]);
    let det = Detector::from_bytes(
        &onnx.bytes,
        Path::new("rect.onnx"),
        SessionConfig::default(),
    )
    .unwrap();
    assert_eq!(
        (det.info().imgsz, det.input_size(), det.imgsz()),
        ([64, 96], (96, 64), 96)
    );
    assert_eq!(det.info().metadata.imgsz, Some([64, 96]));
    let frame = image::RgbImage::from_fn(160, 100, |x, y| {
        image::Rgb([(x * 3) as u8, (y * 5) as u8, (x ^ y) as u8])
    });
    let (input, letterboxes) = det.prepare(std::slice::from_ref(&frame));
    let want = gazegate_infer::preprocess::letterbox(&frame, (96, 64));
    assert_eq!(want.image.dimensions(), (96, 64));
    assert_eq!(input, gazegate_infer::preprocess::to_nchw(&[&want.image]));
    assert_eq!(
        (
            letterboxes[0].scale,
            letterboxes[0].pad_x,
            letterboxes[0].pad_y
        ),
        (0.6, 0.0, 2.0)
    );
    let expected = burn_forward(&model, &input, [1, 3, 64, 96]);
    let (actual, dims) = det.run_raw(&input, 1).unwrap();
    assert_eq!(dims, [1, 84, anchors]);
    assert_parity("rect 64x96", &actual, &expected, 84, anchors, 1e-4);
    // Detections come back in the frame's own pixels.
    let post = gazegate_infer::PostprocessConfig::default().with_conf(0.01);
    for d in &det.detect(std::slice::from_ref(&frame), &post).unwrap()[0] {
        assert!(
            d.bbox.x1 >= 0.0 && d.bbox.y1 >= 0.0 && d.bbox.x2 <= 160.0 && d.bbox.y2 <= 100.0,
            "{d:?}"
        );
    }
    let config = SessionConfig {
        intra_threads: 1,
        ..SessionConfig::default()
    };
    let path = Path::new("rect-int8.onnx");
    let (bytes, report) = gazegate_infer::quantize::quantize(
        &onnx.bytes,
        path,
        &[frame.clone(), frame.clone()],
        config,
    )
    .unwrap();
    assert_eq!(report.calibration_images, 2);
    let int8 = Detector::from_bytes(&bytes, path, config).unwrap();
    assert_eq!(int8.input_size(), (96, 64));
    let (q, _) = int8.run_raw(&input, 1).unwrap();
    assert_eq!(q.len(), actual.len());
}

#[test]
fn the_fixture_exported_gives_the_reference_output_in_onnx_runtime() {
    // Expected numbers: `reference_io.safetensors` (Ultralytics 8.4.190, PyTorch eval mode, the
    // same weights, its fixed 320x320 input). Tolerances from the fixture README: decoded boxes
    // within 0.01 px, class scores within 1e-6 absolute; and every value within 1e-4 of the
    // output's largest absolute value.
    provision(false);
    let io = read_checkpoint(fixture("reference_io.safetensors")).unwrap();
    let input = io.tensors["input"].try_to_vec::<f32>().unwrap();
    let expected = io.tensors["output"].try_to_vec::<f32>().unwrap();
    let names: Vec<String> = (0..80).map(|i| format!("coco{i}")).collect();
    let onnx = fixture_model()
        .to_onnx(&ExportConfig::new(320).with_names(names.clone()))
        .unwrap();
    let det = Detector::from_bytes(
        &onnx.bytes,
        Path::new("yolov9t.onnx"),
        SessionConfig::default(),
    )
    .unwrap();
    assert_eq!(det.info().metadata.names, names);
    assert_eq!(det.info().metadata.stride, Some(32));
    assert_eq!(det.info().metadata.imgsz, Some([320, 320]));
    assert_eq!(det.info().metadata.task.as_deref(), Some("detect"));
    let (actual, dims) = det.run_raw(&input, 1).unwrap();
    assert_eq!(dims, [1, 84, 2100]);
    let boxes = 4 * 2100;
    let box_diff = actual[..boxes]
        .iter()
        .zip(&expected[..boxes])
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    let score_diff = actual[boxes..]
        .iter()
        .zip(&expected[boxes..])
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    let scale = expected.iter().fold(0f32, |m, v| m.max(v.abs()));
    eprintln!(
        "fixture: boxes within {box_diff:.2e} px, scores within {score_diff:.2e}, scale {scale}"
    );
    assert!(box_diff <= 0.01, "boxes differ by {box_diff} px");
    assert!(score_diff <= 1e-6, "scores differ by {score_diff}");
    assert!(box_diff.max(score_diff) <= 1e-4 * scale);
}

/// `python3` if present; otherwise the checker test is skipped with a loud message.
fn python() -> Option<String> {
    let py = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    Command::new(&py)
        .arg("--version")
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|_| py)
}

#[test]
fn exported_files_pass_the_onnx_checker_with_ultralytics_metadata() {
    let Some(py) = python() else {
        eprintln!("\n!!!!! SKIPPED: no python3, so onnx.checker cannot run !!!!!\n");
        return;
    };
    provision(true);
    let cache = runtime::cache_dir();
    let onnx_pkg = cache
        .parent()
        .unwrap()
        .parent()
        .unwrap()
        .join("python-onnx/1.23.2");
    let dir = tempfile::tempdir().unwrap();
    let names = vec!["box-grasped".to_string(), "box-not-grasped".to_string()];
    for (file, batch, precision) in [
        ("static.onnx", Batch::Static(1), Precision::F32),
        ("dynamic.onnx", Batch::Dynamic, Precision::F32),
        ("half.onnx", Batch::Static(1), Precision::F16),
    ] {
        let model = gazegate_models::YoloV9Config::ultralytics_t(2).init(&Device::flex());
        let path = dir.path().join(file);
        let config = ExportConfig::new(64)
            .with_batch(batch)
            .with_names(names.clone())
            .with_precision(precision);
        model.to_onnx(&config).unwrap().save(&path).unwrap();
        let script = "import sys, onnx\n\
m = onnx.load(sys.argv[1])\n\
onnx.checker.check_model(m, full_check=True)\n\
md = {p.key: p.value for p in m.metadata_props}\n\
print(m.opset_import[0].version, [d.dim_param or d.dim_value for d in m.graph.input[0].type.tensor_type.shape.dim], m.graph.output[0].name, m.graph.input[0].type.tensor_type.elem_type)\n\
print(md['names']); print(md['imgsz'], md['stride'], md['task'], md['batch'])\n";
        let out = Command::new(&py)
            .env("PYTHONPATH", &onnx_pkg)
            .arg("-c")
            .arg(script)
            .arg(&path)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{file}: onnx.checker failed: {}{}",
            text,
            String::from_utf8_lossy(&out.stderr)
        );
        let lines: Vec<&str> = text.lines().collect();
        let batch_dim = if file == "dynamic.onnx" {
            "'batch'"
        } else {
            "1"
        };
        // elem_type 1 = FLOAT, 10 = FLOAT16
        let elem = if precision == Precision::F16 { 10 } else { 1 };
        assert_eq!(
            lines[0],
            format!("17 [{batch_dim}, 3, 64, 64] output0 {elem}"),
            "{text}"
        );
        assert_eq!(lines[1], "{0: 'box-grasped', 1: 'box-not-grasped'}");
        assert_eq!(lines[2], "[64, 64] 32 detect 1");
    }

    // The INT8 rewrite of the dynamic export is a valid model too: QDQ pairs, int8 weights,
    // the decoding tail float, and the metadata carried over with a note of the quantization.
    let float = std::fs::read(dir.path().join("dynamic.onnx")).unwrap();
    let images: Vec<image::RgbImage> = (0..3u64)
        .map(|seed| {
            let v = pixels(80 * 60 * 3, seed);
            image::RgbImage::from_fn(80, 60, |x, y| {
                let i = 3 * (y * 80 + x) as usize;
                image::Rgb([
                    (v[i] * 255.0) as u8,
                    (v[i + 1] * 255.0) as u8,
                    (v[i + 2] * 255.0) as u8,
                ])
            })
        })
        .collect();
    let path = dir.path().join("int8.onnx");
    let config = SessionConfig {
        intra_threads: 1,
        ..SessionConfig::default()
    };
    let (bytes, report) =
        gazegate_infer::quantize::quantize(&float, &path, &images, config).unwrap();
    std::fs::write(&path, &bytes).unwrap();
    assert_eq!(report.calibration_images, 3);
    // The last conv of each box and class branch at 3 levels keeps a float output, with the
    // decoding after them.
    assert!(report.convs > 100 && report.float_tail > 6, "{report:?}");
    // The 5 ADown smoothing pools run as depthwise int8 convolutions.
    assert_eq!(report.pools, 5, "{report:?}");
    let script = "import sys, onnx, collections\n\
m = onnx.load(sys.argv[1])\n\
onnx.checker.check_model(m, full_check=True)\n\
ops = collections.Counter(n.op_type for n in m.graph.node)\n\
md = {p.key: p.value for p in m.metadata_props}\n\
int8 = sum(1 for t in m.graph.initializer if t.data_type == 3)\n\
print(ops['QuantizeLinear'], ops['DequantizeLinear'], int8, ops['AveragePool'], md['names'], 'quantization' in md)\n";
    let out = Command::new(&py)
        .env("PYTHONPATH", &onnx_pkg)
        .arg("-c")
        .arg(script)
        .arg(&path)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "int8: onnx.checker failed: {}{}",
        text,
        String::from_utf8_lossy(&out.stderr)
    );
    let f: Vec<&str> = text.split_whitespace().collect();
    let (q, dq, int8): (usize, usize, usize) = (
        f[0].parse().unwrap(),
        f[1].parse().unwrap(),
        f[2].parse().unwrap(),
    );
    assert_eq!(
        q, report.activations,
        "one QuantizeLinear per activation: {text}"
    );
    // A DequantizeLinear per activation, per conv weight and per conv bias (every fused conv
    // has one), and per pool's depthwise weight; int8 initializers: each weight and its zero
    // points. No average pool is left.
    assert_eq!(dq, q + 2 * report.convs + report.pools, "{text}");
    assert_eq!(int8, 2 * (report.convs + report.pools), "{text}");
    assert_eq!(f[3], "0", "{text}");
    assert!(
        text.trim_end().ends_with("True") && text.contains("box-grasped"),
        "{text}"
    );
    // ONNX Runtime loads and runs it; an fp16 export is refused with the reason.
    let det = Detector::open(&path, config).unwrap();
    assert_eq!(
        det.detect(&images, &gazegate_infer::PostprocessConfig::default())
            .unwrap()
            .len(),
        3
    );
    let half = std::fs::read(dir.path().join("half.onnx")).unwrap();
    let e =
        gazegate_infer::quantize::quantize(&half, &dir.path().join("half.onnx"), &images, config)
            .unwrap_err()
            .to_string();
    assert!(e.contains("half.onnx") && e.contains("float32"), "{e}");
}

#[test]
fn a_corrupt_or_missing_model_file_is_an_error_naming_it() {
    provision(false);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.onnx");
    std::fs::write(&path, b"this is not a protobuf model").unwrap();
    let err = Detector::open(&path, SessionConfig::default()).unwrap_err();
    assert!(matches!(err, Error::Model { .. }), "{err:?}");
    assert!(
        err.to_string()
            .starts_with(&format!("{}: not a loadable ONNX model", path.display())),
        "{err}"
    );
    let missing = dir.path().join("missing.onnx");
    let err = Detector::open(&missing, SessionConfig::default()).unwrap_err();
    assert!(err.to_string().contains("missing.onnx"), "{err}");
    // a truncated export
    let onnx = gazegate_models::YoloV9Config::ultralytics_t(2)
        .init(&Device::flex())
        .to_onnx(&ExportConfig::new(64))
        .unwrap();
    let cut = dir.path().join("cut.onnx");
    std::fs::write(&cut, &onnx.bytes[..onnx.bytes.len() / 2]).unwrap();
    let err = Detector::open(&cut, SessionConfig::default()).unwrap_err();
    assert!(err.to_string().contains("cut.onnx"), "{err}");
}

#[test]
fn a_model_whose_output_is_not_a_detection_head_is_refused() {
    // A test double: images [1, 3, 32, 32] -> GlobalAveragePool -> [1, 3, 1, 1] (a classifier-like
    // output), written with the same protobuf types the exporter uses.
    use onnx_ir::{GraphProto, Message, ModelProto, NodeProto, ValueInfoProto};
    provision(false);
    fn info(name: &str, dims: &[i64]) -> ValueInfoProto {
        let mut v = ValueInfoProto::new();
        v.name = name.into();
        let t = v.type_.mut_or_insert_default().mut_tensor_type();
        t.elem_type = 1;
        let shape = t.shape.mut_or_insert_default();
        for &d in dims {
            shape.dim.push(Default::default());
            shape.dim.last_mut().unwrap().set_dim_value(d);
        }
        v
    }
    let mut g = GraphProto::new();
    g.name = "pool".into();
    let mut node = NodeProto::new();
    node.op_type = "GlobalAveragePool".into();
    node.input.push("images".into());
    node.output.push("output0".into());
    g.node.push(node);
    g.input.push(info("images", &[1, 3, 32, 32]));
    g.output.push(info("output0", &[1, 3, 1, 1]));
    let mut m = ModelProto::new();
    m.ir_version = 8;
    m.opset_import.push(Default::default());
    m.opset_import[0].version = 17;
    m.graph = Some(g).into();
    let err = Detector::from_bytes(
        &m.write_to_bytes().unwrap(),
        Path::new("classifier.onnx"),
        SessionConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(err, Error::NotADetectionModel { .. }), "{err:?}");
    let text = err.to_string();
    assert!(
        text.starts_with("classifier.onnx: not a detection model")
            && text.contains("[N, 4 + nc, A]"),
        "{text}"
    );
}

#[test]
fn an_undecodable_image_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame.png");
    std::fs::write(&path, b"not a png").unwrap();
    let err = gazegate_infer::preprocess::decode(&path).unwrap_err();
    assert!(
        err.to_string().contains("frame.png") && err.to_string().contains("unreadable image"),
        "{err}"
    );
}

#[test]
fn the_detector_can_be_shared_between_threads() {
    fn shared<T: Send + Sync>() {}
    shared::<Detector>();
}

#[test]
fn the_inference_benchmark_times_every_size_and_stage_and_refuses_no_images() {
    use gazegate_infer::bench::{BenchModel, infer_bench};
    provision(false);
    let onnx = fixture_model()
        .to_onnx(&ExportConfig::new(64).with_batch(Batch::Dynamic))
        .unwrap();
    let models = [BenchModel {
        imgsz: 64,
        onnx: onnx.bytes,
    }];
    let dir = tempfile::tempdir().unwrap();
    let config = gazegate_synth::SynthConfig {
        images: 2,
        width: 96,
        height: 64,
        val_fraction: 0.0,
        ..Default::default()
    };
    gazegate_synth::synthesize(&config, dir.path(), &|_| {}).unwrap();
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir.path().join("images/train"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let bench = infer_bench(&models, &files, 2, 1).unwrap();
    let names: Vec<&str> = bench.measurements.iter().map(|m| m.name.as_str()).collect();
    for want in [
        "infer/ort/64/batch1",
        "infer/ort/64/batch8",
        "infer/predict/64/infer",
        "infer/predict/64/overhead",
        "infer/postprocess-all-anchors/64",
    ] {
        assert!(names.contains(&want), "{want} missing from {names:?}");
    }
    let batch1 = &bench.measurements[0];
    assert_eq!(batch1.spread.n, 2);
    assert!(batch1.spread.median > 0.0 && batch1.spread.median.is_finite());
    let err = infer_bench(&models, &[], 1, 1).unwrap_err().to_string();
    assert!(err.contains("at least one image"), "{err}");
}

#[test]
fn the_versus_benchmark_pairs_each_file_with_the_peer_of_its_size_and_refuses_other_weights() {
    use gazegate_infer::versus::{Contender, Side, VersusConfig, versus};
    provision(false);
    let export = |model: YoloV9, size| model.to_onnx(&ExportConfig::new(size)).unwrap().bytes;
    let contender = |label: &str, side, onnx, same_weights| Contender {
        label: label.into(),
        side,
        onnx,
        source: format!("{label}.onnx"),
        same_weights,
    };
    let frame = image::RgbImage::from_fn(80, 60, |x, y| image::Rgb([x as u8, y as u8, 128]));
    let config = VersusConfig {
        repeats: 3,
        runs: 2,
        session: SessionConfig {
            intra_threads: 2,
            ..SessionConfig::default()
        },
    };
    // The same weights at 64 (peer and ours) and at 96 (a peer alone).
    let contenders = [
        contender("peer", Side::Peer, export(fixture_model(), 64), false),
        contender("ours", Side::Ours, export(fixture_model(), 64), true),
        contender("peer96", Side::Peer, export(fixture_model(), 96), false),
    ];
    let figures = versus(&contenders, &frame, &config).unwrap();
    let get = |name: &str| {
        figures
            .iter()
            .find(|m| m.name == name)
            .unwrap_or_else(|| panic!("{name} missing"))
    };
    let ratio = get("infer/vs/64x64/ours/ratio");
    assert_eq!(ratio.spread.n, 3);
    assert!(ratio.spread.median.is_finite() && ratio.spread.median > 0.0);
    // identical files answer identically, and each session's second thread is read back
    assert_eq!(ratio.params["max_box_difference_rel"], 0.0);
    assert_eq!(ratio.params["session_threads_started"], 1);
    assert_eq!(ratio.params["baseline"], "peer");
    assert!(get("infer/vs/96x96/peer96").spread.median > 0.0);
    assert!(
        figures
            .iter()
            .all(|m| m.name != "infer/vs/64x64/peer/ratio")
    );
    assert!(
        figures
            .iter()
            .all(|m| m.name != "infer/vs/96x96/peer96/ratio")
    );

    // Fresh weights said to be the peer's: refused, naming the file.
    let fresh = gazegate_models::YoloV9Config::ultralytics_t(80).init(&Device::flex());
    let wrong = [
        contender("peer", Side::Peer, export(fixture_model(), 64), false),
        contender("impostor", Side::Ours, export(fresh, 64), true),
    ];
    let err = versus(&wrong, &frame, &config).unwrap_err().to_string();
    assert!(
        err.contains("impostor") && err.contains("not the same weights"),
        "{err}"
    );
    // Ours alone at a size: no peer to compare it with.
    let alone = [contender(
        "ours",
        Side::Ours,
        export(fixture_model(), 64),
        true,
    )];
    let err = versus(&alone, &frame, &config).unwrap_err().to_string();
    assert!(err.contains("no peer"), "{err}");
}
