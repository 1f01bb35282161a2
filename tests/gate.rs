//! `gazegate gate-eval` end to end: recordings of varied tasks scored through the service in
//! process with a real detector, timelines `replay` wrote scored against an annotation, and the
//! failures each named.

use std::path::Path;

use crate::util::{csv_rows, gazegate_in as gazegate, pretrained, stderr, stdout};

fn json(path: &Path) -> serde_json::Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap()
}

fn record(dir: &Path, name: &str, seed: &str, task: &str) {
    let o = gazegate(
        &[
            "dataset", "record", "--out", name, "--seed", seed, "--task", task,
        ],
        dir,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("grasp at "), "{}", stdout(&o));
}

#[test]
fn gate_eval_scores_each_recording_through_the_served_detector_and_writes_its_figures() {
    let dir = tempfile::tempdir().unwrap();
    record(dir.path(), "recs/a-reach", "3", "reach");
    record(dir.path(), "recs/b-two", "4", "two-cartons");
    let model = pretrained();
    let o = gazegate(
        &[
            "gate-eval",
            "recs",
            "--model",
            model.to_str().unwrap(),
            "--imgsz",
            "192",
            "--out",
            "out",
        ],
        dir.path(),
    );
    let code = o.status.code();
    assert!(code == Some(0) || code == Some(1), "{}", stderr(&o));
    let said = stdout(&o);
    assert!(said.contains("a-reach") && said.contains("b-two"), "{said}");
    assert!(said.contains(" of 2 recordings clean"), "{said}");
    let scores = json(&dir.path().join("out/scores.json"));
    let recordings = scores["recordings"].as_array().unwrap();
    assert_eq!(recordings.len(), 2, "{scores}");
    // The two-carton task has two holds, each scored.
    assert_eq!(recordings[1]["holds"].as_array().unwrap().len(), 2);
    let clean = recordings.iter().filter(|r| r["clean"] == true).count();
    assert_eq!(scores["aggregate"]["clean"], clean);
    // Exit code 1 exactly when a recording is not clean; each failure is named.
    assert_eq!(code == Some(0), clean == 2, "{said}");
    for r in recordings.iter().filter(|r| r["clean"] == false) {
        assert!(!r["failures"].as_array().unwrap().is_empty(), "{r}");
    }
    for name in ["a-reach", "b-two"] {
        let csv = dir.path().join(format!("out/timelines/{name}.csv"));
        let frames = std::fs::read_to_string(dir.path().join(format!("recs/{name}/frames.csv")))
            .unwrap()
            .lines()
            .count()
            - 1;
        assert_eq!(csv_rows(&csv).len(), frames, "{name}");
        assert!(
            dir.path()
                .join(format!("out/timelines/{name}.png"))
                .is_file()
        );
    }
}

#[test]
fn replayed_timelines_score_against_an_annotation_and_each_failure_is_named() {
    let dir = tempfile::tempdir().unwrap();
    record(dir.path(), "rec", "5", "pick-and-place");
    let frames = csv_rows(&dir.path().join("rec/frames.csv"));
    let t = |r: &std::collections::BTreeMap<String, String>| r["t_s"].parse::<f64>().unwrap();
    // A timeline that replay would have written, on just after the grasp and off just after
    // the release of the annotation.
    let write_timeline = |on_from: f64, on_to: f64| {
        let mut csv = String::from("frame,timestamp_s,gate\n");
        for (i, r) in frames.iter().enumerate() {
            let on = t(r) >= on_from && t(r) < on_to;
            csv.push_str(&format!("{i},{:.4},{}\n", t(r), u8::from(on)));
        }
        std::fs::create_dir_all(dir.path().join("timelines")).unwrap();
        std::fs::write(dir.path().join("timelines/rec.csv"), csv).unwrap();
    };
    std::fs::write(dir.path().join("holds.csv"), "grasp_s,release_s\n3.0,6.0\n").unwrap();
    let eval = |extra: &[&str]| {
        let mut argv = vec![
            "gate-eval",
            "rec",
            "--timelines",
            "timelines",
            "--out",
            "out",
        ];
        argv.extend(extra);
        gazegate(&argv, dir.path())
    };
    write_timeline(3.2, 6.3);
    let o = eval(&["--truth", "holds.csv"]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    assert!(
        stdout(&o).contains("1 of 1 recordings clean"),
        "{}",
        stdout(&o)
    );
    // On half a second early (from the first frame at or after 2.5 s: 2.52 s) and never off:
    // both named, exit code 1.
    write_timeline(2.5, 1e9);
    let o = eval(&["--truth", "holds.csv"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let said = stdout(&o);
    assert!(
        said.contains("premature 0.48") && said.contains("never off"),
        "{said}"
    );
    // A truth for two recordings, and a bad truth file, are refused by name.
    std::fs::write(dir.path().join("bad.csv"), "grasp_s,release_s\n6.0,3.0\n").unwrap();
    let o = eval(&["--truth", "bad.csv"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("bad.csv:2:") && stderr(&o).contains("not after grasp"),
        "{}",
        stderr(&o)
    );
    // Without --truth the recording's own phases are the truth, and say so.
    let o = eval(&[]);
    assert!(o.status.code().is_some_and(|c| c < 2), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("truth: rec: recorded phases"),
        "{}",
        stdout(&o)
    );
    let scores = json(&dir.path().join("out/scores.json"));
    let hold = &scores["recordings"][0]["holds"][0];
    let grasp = frames
        .iter()
        .find(|r| r["phase"] == "holding")
        .map(t)
        .unwrap();
    assert!(
        (hold["grasp_s"].as_f64().unwrap() - grasp).abs() < 1e-6,
        "{hold}"
    );
}
