//! The end-to-end test of the main job: `gazegate demo --quick` from nothing to a report, with
//! the numbers it reports checked for sense. It fine-tunes the built-in pretrained yolov9-t, so a
//! few epochs are enough for the detector to find the boxes and for the served gate to switch on.

use serde_json::Value;

use crate::util::{gazegate, stderr, stdout};

fn json(path: &std::path::Path) -> Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn demo_quick_finds_the_boxes_switches_the_gate_during_the_grasp_and_ec3_beats_ec2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let run = gazegate(&["demo", "--quick", "--out", out.to_str().unwrap()]);
    assert!(run.status.success(), "{}\n{}", stdout(&run), stderr(&run));

    // The detector: the held-out split's macro mAP50 of the fine-tuned model.
    let eval = json(&out.join("eval/metrics.json"));
    let summary = &eval["metrics"]["mean"];
    let map50 = summary["map50"]
        .as_f64()
        .unwrap_or_else(|| panic!("no map50 in {summary}"));
    assert!(
        map50 >= 0.5,
        "held-out mAP50 {map50}: the fine-tuned detector should find the boxes"
    );

    // The service: every frame answered, the controller heard them, the gate on while held.
    let live = json(&out.join("live/metrics.json"));
    let service = &live["service"];
    let frames = service["frames"].as_u64().unwrap();
    assert!(frames > 100, "{frames} frames streamed");
    assert!(
        service["frames_with_detections"].as_u64().unwrap() * 2 >= frames,
        "boxes should be found in most frames: {service}"
    );
    assert!(
        service["decisions_heard_by_controller"].as_u64().unwrap() >= frames * 9 / 10,
        "{service}"
    );
    assert!(
        service["rising_edges"].as_u64().unwrap() >= 1,
        "the gate never switched on: {service}"
    );
    let (grasp, release) = (
        live["task"]["grasp_s"].as_f64().unwrap(),
        live["task"]["release_s"].as_f64().unwrap(),
    );
    // On within N_on frames (0.32 s) and a little detector delay of the hands closing, not
    // before: while the carton is only eyed it must read as not grasped.
    let first_on = service["first_gate_on_s"].as_f64().unwrap();
    assert!(
        first_on >= grasp - 0.2 && first_on <= grasp + 1.0 && first_on < release,
        "gate on at {first_on} s, grasp at {grasp} s"
    );

    // The controller: the served gate brings assistance in sooner than posture alone.
    let lag = |run: &str| {
        live[run]["grasp_to_assistance_lag_s"]
            .as_f64()
            .unwrap_or_else(|| panic!("{run}: no assistance: {live}"))
    };
    let (ec2, ec3) = (lag("ec2"), lag("ec3_live"));
    assert!(ec3 < ec2, "EC3 lag {ec3} s should be below EC2's {ec2} s");
    // Not by coming early: no box assistance before the grasp.
    let served = &live["ec3_live"];
    assert_eq!(
        served["premature_assistance_count"].as_u64(),
        Some(0),
        "{served}"
    );
    assert_eq!(
        served["premature_assistance_s"].as_f64(),
        Some(0.0),
        "{served}"
    );
    // The quick demo's 2-epoch detector reads the carton just put down as still grasped, so the
    // gate stays on after the release (issue 18 asks for under 1 s; not met yet, see the
    // README). The posture rule still ends the box term once the user stands up again.
    let late = served["late_release_s"].as_f64().unwrap();
    assert!(
        late < 2.0,
        "box assistance still on {late} s after the release: {served}"
    );
    // The reference sweep ran and found where vision stops paying.
    let sweep = json(&out.join("sim/sweep.json"));
    assert!(
        sweep["points"].as_array().is_some_and(|p| p.len() >= 9),
        "{sweep}"
    );

    let report = std::fs::read_to_string(out.join("report/index.html")).unwrap();
    assert!(
        report.matches("data:image/png;base64,").count() >= 6,
        "the report should embed its figures"
    );
}

#[test]
fn demo_refuses_an_unreadable_checkpoint_before_doing_any_work() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("junk.safetensors"), b"not a checkpoint").unwrap();
    for w in ["missing.safetensors", "junk.safetensors"] {
        let out = crate::util::gazegate_in(
            &["demo", "--quick", "--weights", w, "--out", "d"],
            dir.path(),
        );
        assert!(!out.status.success(), "{w}");
        let e = stderr(&out);
        assert!(e.contains(w), "{w}: {e}");
        assert!(
            !dir.path().join("d").exists(),
            "{w}: nothing made before the check"
        );
    }
}
