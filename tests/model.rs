//! `gazegate model info` and `model soup`.

use crate::util::{fixture, gazegate};

#[test]
fn model_info_prints_the_yolov9s_parameter_count() {
    // Ultralytics yolov9s.yaml header: 7,318,368 parameters.
    let out = gazegate(&["model", "info", "--variant", "s", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(json["params"], 7_318_368);
    assert_eq!(json["layers"].as_array().map(Vec::len), Some(23));
}

#[test]
fn model_info_with_weights_reports_an_exact_load() {
    let pt = fixture("yolov9t.pt");
    let out = gazegate(&[
        "model",
        "info",
        "--weights",
        pt.to_str().unwrap(),
        "--imgsz",
        "320",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("2,128,720 parameters"), "{stdout}");
    assert!(
        stdout.contains("applied 1118 tensors")
            && stdout.contains("missing 0")
            && stdout.contains("shape mismatches 0"),
        "{stdout}"
    );
}

#[test]
fn model_info_refuses_a_checkpoint_of_another_variant() {
    let st = fixture("yolov9t.safetensors");
    let out = gazegate(&[
        "model",
        "info",
        "--variant",
        "s",
        "--weights",
        st.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("model.0.conv.weight expected [32, 3, 3, 3] found [16, 3, 3, 3]"),
        "{stderr}"
    );
}

#[test]
fn model_soup_averages_two_fine_tunes_and_refuses_a_checkpoint_of_another_network() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("soup.safetensors");
    let made = gazegate(&[
        "model",
        "soup",
        "--weights",
        "yolov9t-gate,yolov9t-gate-surfaces",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    assert!(String::from_utf8_lossy(&made.stdout).contains("the mean of 2 checkpoints"));
    let info = gazegate(&[
        "model",
        "info",
        "--weights",
        out.to_str().unwrap(),
        "--imgsz",
        "64",
    ]);
    let stdout = String::from_utf8_lossy(&info.stdout);
    assert!(
        stdout.contains("applied 1118 tensors") && stdout.contains("missing 0"),
        "{stdout}"
    );

    let coco = fixture("yolov9t.safetensors");
    let bad = dir.path().join("bad.safetensors");
    let refused = gazegate(&[
        "model",
        "soup",
        "--weights",
        "yolov9t-gate",
        "--weights",
        coco.to_str().unwrap(),
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(refused.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("yolov9t.safetensors") && stderr.contains("model.22.cv3"),
        "{stderr}"
    );
    assert!(!bad.exists(), "nothing written for a refused soup");
}
