//! `gazegate eval` through the binary on a tiny synthetic dataset.

use std::path::{Path, PathBuf};

use gazegate_models::{YoloV9Config, default_device};

use crate::util::{gazegate_in, stderr, stdout};

/// A synthetic dataset of a few small scenes (3 of them in val), and a randomly initialised
/// 2-class yolov9-t saved as a native checkpoint.
fn setup(dir: &Path) -> (PathBuf, PathBuf) {
    let out = gazegate_in(
        &[
            "dataset",
            "synth",
            "--out",
            "ds",
            "--images",
            "6",
            "--imgsz",
            "160,120",
            "--val-fraction",
            "0.5",
        ],
        dir,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let weights = dir.join("tiny.safetensors");
    YoloV9Config::ultralytics_t(2)
        .init(&default_device())
        .save(&weights)
        .unwrap();
    (dir.join("ds/data.yaml"), weights)
}

fn in_unit_interval(v: &serde_json::Value, what: &str) {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!((0.0..=1.0).contains(&x), "{what} = {x}");
}

#[test]
fn eval_prints_the_table_and_writes_json_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let (data, weights) = setup(dir.path());
    let args = [
        "eval",
        "--weights",
        weights.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--imgsz",
        "96",
        "--batch",
        "2",
        "--out",
        "run",
    ];
    let out = gazegate_in(&args, dir.path());
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(
        text.contains("confidence maximizing the mean F1: "),
        "{text}"
    );
    let header = text
        .lines()
        .find(|l| l.starts_with("class"))
        .unwrap_or_else(|| panic!("{text}"));
    assert_eq!(
        header.split_whitespace().collect::<Vec<_>>(),
        [
            "class",
            "images",
            "instances",
            "P",
            "R",
            "F1",
            "mAP50",
            "mAP50-95"
        ]
    );
    let macro_row = text
        .lines()
        .find(|l| l.starts_with("macro average"))
        .unwrap_or_else(|| panic!("{text}"));
    let numbers: Vec<f64> = macro_row["macro average".len()..]
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(numbers.len(), 7, "{macro_row}");
    assert_eq!(numbers[0], 3.0, "3 val images: {macro_row}");
    assert!(
        numbers[2..].iter().all(|v| (0.0..=1.0).contains(v)),
        "{macro_row}"
    );

    let run = dir.path().join("run");
    for f in [
        "metrics.json",
        "PR_curve.png",
        "F1_curve.png",
        "P_curve.png",
        "R_curve.png",
        "confusion_matrix.png",
        "confusion_matrix_normalized.png",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    let m = &json["metrics"];
    assert_eq!(m["images"], 3);
    assert_eq!(
        m["names"],
        serde_json::json!(["box-grasped", "box-not-grasped"])
    );
    assert_eq!(
        json["postprocess"]["conf"]
            .as_f64()
            .map(|c| (c - 0.001).abs() < 1e-6),
        Some(true)
    );
    in_unit_interval(&m["best_confidence"], "best_confidence");
    for key in ["precision", "recall", "f1", "map50", "map50_95"] {
        in_unit_interval(&m["mean"][key], key);
    }
    let classes = m["classes"].as_array().unwrap();
    assert!(!classes.is_empty());
    let instances: u64 = classes
        .iter()
        .map(|c| c["instances"].as_u64().unwrap())
        .sum();
    assert_eq!(m["instances"].as_u64(), Some(instances));
    for c in classes {
        for key in ["precision", "recall", "f1", "ap50", "ap50_95"] {
            in_unit_interval(&c[key], key);
        }
    }
    // The confusion matrix counts every GT once: its columns over the true classes sum to the
    // instances.
    let counts = m["confusion"]["counts"].as_array().unwrap();
    assert_eq!(counts.len(), 3);
    let column_sum: u64 = counts
        .iter()
        .map(|row| row[0].as_u64().unwrap() + row[1].as_u64().unwrap())
        .sum();
    assert_eq!(column_sum, instances);

    // --json prints the same document.
    let out = gazegate_in(&[&args[..], &["--json"]].concat(), dir.path());
    assert!(out.status.success(), "{}", stderr(&out));
    let printed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(printed["metrics"], json["metrics"]);
}

#[test]
fn eval_refuses_a_dataset_whose_classes_disagree_with_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let (data, _) = setup(dir.path());
    // The shared fixture is the 80-class COCO yolov9t.
    let coco = crate::util::fixture("yolov9t.safetensors");
    let out = gazegate_in(
        &[
            "eval",
            "--weights",
            coco.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--imgsz",
            "96",
            "--out",
            "run",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains(
            "data.yaml: the dataset has 2 classes (box-grasped, box-not-grasped) but the model"
        ) && err.contains("predicts 80"),
        "{err}"
    );
    assert!(
        !dir.path().join("run").exists(),
        "nothing written on bad input"
    );
}

#[test]
fn eval_of_the_onnx_export_matches_eval_of_the_checkpoint() {
    // The same weights through ONNX Runtime (--model) and through Burn (--weights) must give the
    // same detections and scores: the exported graph equals the Burn model within 1e-4 relative
    // (issue 5's bound), so scores are compared at 1e-4 relative and boxes at 0.01 px. A random
    // model rarely hits a GT box, so the detections (saved with --save-predictions) are the real
    // check; the metrics must agree too.
    let dir = tempfile::tempdir().unwrap();
    let (data, weights) = setup(dir.path());
    let export = gazegate_in(
        &[
            "export",
            "--weights",
            weights.to_str().unwrap(),
            "--imgsz",
            "96",
            "--dynamic",
            "--names",
            "box-grasped,box-not-grasped",
            "--out",
            "tiny.onnx",
        ],
        dir.path(),
    );
    assert!(export.status.success(), "{}", stderr(&export));
    let common = [
        "--data",
        data.to_str().unwrap(),
        "--batch",
        "2",
        "--json",
        "--save-predictions",
    ];
    let onnx = gazegate_in(
        &[
            &["eval", "--model", "tiny.onnx", "--out", "onnx"][..],
            &common,
        ]
        .concat(),
        dir.path(),
    );
    assert!(onnx.status.success(), "{}", stderr(&onnx));
    let burn = gazegate_in(
        &[
            &[
                "eval",
                "--weights",
                weights.to_str().unwrap(),
                "--imgsz",
                "96",
                "--out",
                "burn",
            ][..],
            &common,
        ]
        .concat(),
        dir.path(),
    );
    assert!(burn.status.success(), "{}", stderr(&burn));
    let (a, b): (serde_json::Value, serde_json::Value) = (
        serde_json::from_slice(&onnx.stdout).unwrap(),
        serde_json::from_slice(&burn.stdout).unwrap(),
    );
    assert_eq!(a["imgsz"], 96, "the model's own input size");
    assert!(
        a["model"].as_str().unwrap().starts_with("ONNX "),
        "{}",
        a["model"]
    );
    let (ma, mb) = (&a["metrics"], &b["metrics"]);
    assert_eq!(
        (&ma["images"], &ma["instances"]),
        (&mb["images"], &mb["instances"])
    );
    assert_eq!(ma["confusion"]["counts"], mb["confusion"]["counts"]);
    for key in ["precision", "recall", "f1", "map50", "map50_95"] {
        let (x, y) = (
            ma["mean"][key].as_f64().unwrap(),
            mb["mean"][key].as_f64().unwrap(),
        );
        assert!((x - y).abs() <= 1e-6, "{key}: ONNX {x} vs Burn {y}");
    }
    let read = |run: &str| -> Vec<serde_json::Value> {
        std::fs::read_to_string(dir.path().join(run).join("predictions.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let (pa, pb) = (read("onnx"), read("burn"));
    assert_eq!(pa.len(), 3);
    let mut compared = 0;
    for (ia, ib) in pa.iter().zip(&pb) {
        assert_eq!(ia["file"], ib["file"]);
        let (da, db) = (
            ia["detections"].as_array().unwrap(),
            ib["detections"].as_array().unwrap(),
        );
        // Compare the confident head of each list (the tail may reorder among near-equal scores).
        for (x, y) in da.iter().zip(db).take(20) {
            assert_eq!(
                (&x["class_id"], &x["class_name"]),
                (&y["class_id"], &y["class_name"]),
                "{x} vs {y}"
            );
            let (sx, sy) = (
                x["confidence"].as_f64().unwrap(),
                y["confidence"].as_f64().unwrap(),
            );
            assert!((sx - sy).abs() <= 1e-4 * sy.abs(), "{x} vs {y}");
            for k in ["x1", "y1", "x2", "y2"] {
                let (bx, by) = (x[k].as_f64().unwrap(), y[k].as_f64().unwrap());
                assert!((bx - by).abs() <= 0.01, "{k}: {x} vs {y}");
            }
            compared += 1;
        }
    }
    assert!(
        compared > 0,
        "the random model predicts something above conf 0.001"
    );
}

#[test]
fn eval_refuses_an_onnx_model_whose_class_names_differ_or_whose_size_is_fixed_otherwise() {
    let dir = tempfile::tempdir().unwrap();
    let (data, weights) = setup(dir.path());
    let export = gazegate_in(
        &[
            "export",
            "--weights",
            weights.to_str().unwrap(),
            "--imgsz",
            "64",
            "--names",
            "cat,dog",
            "--out",
            "pets.onnx",
        ],
        dir.path(),
    );
    assert!(export.status.success(), "{}", stderr(&export));
    let out = gazegate_in(
        &[
            "eval",
            "--model",
            "pets.onnx",
            "--data",
            data.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(err.contains("class names (box-grasped, box-not-grasped) differ from the model pets.onnx's (cat, dog)"), "{err}");
    let out = gazegate_in(
        &[
            "eval",
            "--model",
            "pets.onnx",
            "--data",
            data.to_str().unwrap(),
            "--imgsz",
            "128",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("--imgsz 128: the model pets.onnx was exported for 64x64"),
        "{}",
        stderr(&out)
    );
}

/// `scripts/pycocotools`' install folder (the test command provisions it).
fn pycocotools() -> Option<PathBuf> {
    let out = std::process::Command::new(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/pycocotools"),
    )
    .output()
    .ok()?;
    out.status
        .success()
        .then(|| PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()))
}

#[test]
fn coco_json_from_eval_scores_the_same_in_pycocotools() {
    let Some(coco) = pycocotools() else {
        eprintln!(
            "\n!!!!! SKIPPED: scripts/pycocotools could not install pycocotools (no python3 or no PyPI) !!!!!\n"
        );
        return;
    };
    // The pretrained detector on scenes it has not seen: a mAP well away from 0 and 1.
    let dir = tempfile::tempdir().unwrap();
    let out = gazegate_in(
        &[
            "dataset",
            "synth",
            "--out",
            "ds",
            "--images",
            "80",
            "--seed",
            "11",
            "--imgsz",
            "320,240",
            "--val-fraction",
            "0.5",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let weights = crate::util::pretrained();
    // The shipped checkpoint's mean mAP50 and mAP50-95, with COCOeval's 100 detections per image.
    let eval = |extra: &[&str]| {
        let args = [
            &[
                "eval",
                "--weights",
                weights.to_str().unwrap(),
                "--data",
                "ds/data.yaml",
                "--imgsz",
                "256",
                "--max-det",
                "100",
                "--json",
            ][..],
            extra,
        ]
        .concat();
        let out = gazegate_in(&args, dir.path());
        assert!(out.status.success(), "{}", stderr(&out));
        let ours: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let mean = &ours["metrics"]["mean"];
        (
            mean["map50"].as_f64().unwrap(),
            mean["map50_95"].as_f64().unwrap(),
        )
    };
    let (map50, map) = eval(&["--save-json", "--out", "ev"]);
    let script = "import sys\n\
from pycocotools.coco import COCO\n\
from pycocotools.cocoeval import COCOeval\n\
gt = COCO(sys.argv[1]); dt = gt.loadRes(sys.argv[2])\n\
e = COCOeval(gt, dt, 'bbox'); e.evaluate(); e.accumulate(); e.summarize()\n\
print('STATS', e.stats[0], e.stats[1])\n";
    let py = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let run = std::process::Command::new(py)
        .env("PYTHONPATH", &coco)
        .arg("-c")
        .arg(script)
        .arg(dir.path().join("ev/instances.json"))
        .arg(dir.path().join("ev/predictions.coco.json"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(
        run.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let stats: Vec<f64> = text
        .lines()
        .find_map(|l| l.strip_prefix("STATS "))
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        map > 0.1 && map50 > 0.2,
        "a detector that finds something: mAP50 {map50} mAP50-95 {map}"
    );
    // COCOeval matches greedily by score and averages precision at 101 recall steps; gazegate
    // follows Ultralytics (IoU-ordered matching, the interpolated curve's area). On this set they
    // differ by 0.0035 (mAP50-95) on 2026-12-17: the files are read right, the conventions differ.
    eprintln!(
        "mAP50-95: gazegate {map:.4}, pycocotools {:.4}; mAP50: gazegate {map50:.4}, pycocotools {:.4}",
        stats[0], stats[1]
    );
    assert!(
        (stats[0] - map).abs() <= 0.005,
        "mAP50-95: gazegate {map:.4}, pycocotools {:.4}",
        stats[0]
    );
    assert!(
        (stats[1] - map50).abs() <= 0.005,
        "mAP50: gazegate {map50:.4}, pycocotools {:.4}",
        stats[1]
    );
    // With COCO's own convention (its matching and 101-step mean) the numbers agree.
    let (map50, map) = eval(&["--ap-convention", "coco", "--out", "ev-coco"]);
    eprintln!("--ap-convention coco: mAP50-95 {map:.4}, mAP50 {map50:.4}");
    assert!(
        (stats[0] - map).abs() <= 0.002,
        "coco convention mAP50-95: gazegate {map:.4}, pycocotools {:.4}",
        stats[0]
    );
    assert!(
        (stats[1] - map50).abs() <= 0.002,
        "coco convention mAP50: gazegate {map50:.4}, pycocotools {:.4}",
        stats[1]
    );
}
