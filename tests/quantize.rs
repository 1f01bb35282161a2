//! `gazegate export --int8`: the shipped checkpoint quantized with calibration on synthetic
//! scenes keeps its accuracy on held-out scenes, and the bad uses are refused.

use crate::util::{gazegate_in, map50, pretrained, stderr, stdout};

#[test]
fn an_int8_export_keeps_the_float_models_accuracy_at_a_third_of_the_size() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // Scenes the checkpoint never saw (its training set used --seed 1).
    let out = gazegate_in(
        &[
            "dataset",
            "synth",
            "--out",
            "ds",
            "--images",
            "60",
            "--seed",
            "21",
            "--imgsz",
            "320,240",
            "--val-fraction",
            "0.5",
        ],
        root,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let weights = pretrained();
    let w = weights.to_str().unwrap();
    let common = [
        "export",
        "--weights",
        w,
        "--imgsz",
        "256",
        "--dynamic",
        "--data",
        "ds/data.yaml",
    ];
    let out = gazegate_in(&[&common[..], &["--out", "fp32.onnx"]].concat(), root);
    assert!(out.status.success(), "{}", stderr(&out));
    let out = gazegate_in(
        &[
            &common[..],
            &["--int8", "--calib-images", "16", "--out", "int8.onnx"],
        ]
        .concat(),
        root,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let text = stdout(&out);
    assert!(text.contains("calibrated on 16 images"), "{text}");

    let (fp32, int8) = (
        std::fs::metadata(root.join("fp32.onnx")).unwrap().len(),
        std::fs::metadata(root.join("int8.onnx")).unwrap().len(),
    );
    assert!(
        (int8 as f64) < 0.45 * fp32 as f64,
        "int8 weights: {int8} bytes against {fp32}"
    );

    let (a, b) = (
        map50("fp32.onnx", "ds/data.yaml", "eval-fp32", root),
        map50("int8.onnx", "ds/data.yaml", "eval-int8", root),
    );
    assert!(
        a > 0.6,
        "the float model scores mAP50 {a} on held-out scenes"
    );
    // 30 held-out scenes: 0.05 is about one box of the ~50 changing rank.
    assert!(b >= a - 0.05, "int8 mAP50 {b} against float {a}");
}

#[test]
fn int8_needs_a_dataset_and_a_float32_export() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let weights = pretrained();
    let w = weights.to_str().unwrap();
    let out = gazegate_in(&["export", "--weights", w, "--int8"], root);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--data"), "{}", stderr(&out));

    std::fs::create_dir_all(root.join("empty/images/train")).unwrap();
    std::fs::create_dir_all(root.join("empty/images/val")).unwrap();
    std::fs::write(
        root.join("empty/data.yaml"),
        "path: .\ntrain: images/train\nval: images/val\nnames: [box-grasped, box-not-grasped]\n",
    )
    .unwrap();
    let out = gazegate_in(
        &[
            "export",
            "--weights",
            w,
            "--imgsz",
            "64",
            "--int8",
            "--data",
            "empty/data.yaml",
            "--out",
            "x.onnx",
        ],
        root,
    );
    assert!(!out.status.success());
    let e = stderr(&out);
    assert!(e.contains("data.yaml") && e.contains("no images"), "{e}");
    assert!(!root.join("x.onnx").exists(), "nothing written on failure");

    let out = gazegate_in(
        &[
            "export",
            "--weights",
            w,
            "--int8",
            "--half",
            "--data",
            "empty/data.yaml",
        ],
        root,
    );
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--half"), "{}", stderr(&out));
}
