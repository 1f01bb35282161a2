//! The worked example of docs/dataset.md ("From your own recordings"), through the binary: two
//! recordings -> `dataset extract` -> pre-labels from the shipped checkpoint (`predict
//! --save-txt --save-json`) -> the labels corrected (here: taken from the recordings' ground
//! truth, standing in for a person in CVAT) -> `dataset merge` -> `dataset split --by
//! recording` -> `train` (fine-tune) -> `eval` -> `export` -> `replay` through `serve`. Each
//! hand-off is checked: file counts, names that trace back to frame times, no recording on both
//! sides of the split, and the served gate rising inside the recorded grasp.

use std::collections::BTreeMap;
use std::path::Path;

use crate::util::{csv_rows, gazegate_in as gazegate, pretrained, stderr, stdout};

fn run(args: &[&str], dir: &Path) -> String {
    let out = gazegate(args, dir);
    assert!(
        out.status.success(),
        "gazegate {}: {}",
        args.join(" "),
        stderr(&out)
    );
    stdout(&out)
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The frame time a `dataset extract` image name carries (`<recording>__t<seconds>.jpg`).
fn time_of(name: &str) -> f64 {
    let stem = name.trim_end_matches(".jpg");
    stem.rsplit_once("__t").unwrap().1.parse().unwrap()
}

/// Replace the pre-labels of `ds` with the recording's ground truth (`truth.csv`, pixels of the
/// frames), as a person correcting them would; returns the boxes written.
fn correct_from_truth(rec: &Path, ds: &Path) -> usize {
    let frames = csv_rows(&rec.join("frames.csv"));
    let frame_at: BTreeMap<String, String> = frames
        .iter()
        .map(|f| {
            (
                format!("{:08.3}", f["t_s"].parse::<f64>().unwrap()),
                f["frame"].clone(),
            )
        })
        .collect();
    let truth = csv_rows(&rec.join("truth.csv"));
    let (w, h) = (320.0, 240.0);
    let mut boxes = 0;
    for image in files(&ds.join("images")) {
        let frame = &frame_at[&format!("{:08.3}", time_of(&image))];
        let mut text = String::new();
        for t in truth.iter().filter(|t| &t["frame"] == frame) {
            let c = |k: &str| t[k].parse::<f64>().unwrap();
            let (x1, y1, x2, y2) = (
                c("x1").max(0.0),
                c("y1").max(0.0),
                c("x2").min(w),
                c("y2").min(h),
            );
            let line = format!(
                "{} {:.6} {:.6} {:.6} {:.6}\n",
                t["class"],
                (x1 + x2) / 2.0 / w,
                (y1 + y2) / 2.0 / h,
                (x2 - x1) / w,
                (y2 - y1) / h
            );
            text.push_str(&line);
            boxes += 1;
        }
        let label = ds.join("labels").join(image.replace(".jpg", ".txt"));
        std::fs::write(label, text).unwrap();
    }
    boxes
}

#[test]
fn a_recording_becomes_a_dataset_a_fine_tuned_model_and_a_served_gate() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let events = gazegate_controller::StoopTask::default().events();
    run(
        &["dataset", "record", "--out", "session-a", "--seed", "0"],
        root,
    );
    let frames = csv_rows(&root.join("session-a/frames.csv"));
    let last: f64 = frames.last().unwrap()["t_s"].parse().unwrap();
    // One frame per 0.5 s slot from the first frame's time.
    let per_recording = (last / 0.5 + 1e-9).floor() as usize + 1;

    // Two sessions of the pick-and-place task, then their frames every 0.5 s.
    for (name, seed) in [("session-a", "0"), ("session-b", "1")] {
        if name != "session-a" {
            run(&["dataset", "record", "--out", name, "--seed", seed], root);
        }
        let inside = gazegate(
            &["dataset", "extract", name, "--out", &format!("{name}/x")],
            root,
        );
        assert_eq!(
            inside.status.code(),
            Some(2),
            "an output inside the recording is refused"
        );
        let ds = format!("ds-{name}");
        let said = run(
            &["dataset", "extract", name, "--out", &ds, "--every-s", "0.5"],
            root,
        );
        assert!(
            said.contains(&format!("extracted {per_recording} of")),
            "{said}"
        );
        let images = files(&root.join(&ds).join("images"));
        assert_eq!(images.len(), per_recording);
        assert!(
            files(&root.join(&ds).join("labels")).is_empty(),
            "labels/ starts empty"
        );
        for (i, image) in images.iter().enumerate() {
            assert!(image.starts_with(&format!("{name}__t")), "{image}");
            assert!(
                (time_of(image) - 0.5 * i as f64).abs() < 0.021,
                "{image}: every 0.5 s"
            );
        }
        let gaze = csv_rows(&root.join(&ds).join("gaze.csv"));
        assert_eq!(gaze.len(), per_recording);
        assert!(gaze.iter().any(|g| g["gaze_status"] == "valid"), "{gaze:?}");

        // Pre-labels from the shipped checkpoint: a label file and a COCO entry per frame.
        let weights = pretrained();
        let labels = format!("{ds}/labels");
        let coco = format!("{ds}/prelabels.json");
        let args = [
            "predict",
            &format!("{ds}/images"),
            "--weights",
            weights.to_str().unwrap(),
            "--names",
            "box-grasped,box-not-grasped",
            "--imgsz",
            "192",
            "--batch",
            "4",
            "--save-txt",
            &labels,
            "--save-conf",
            "--save-json",
            &coco,
        ];
        let lines = run(&args, root);
        assert_eq!(lines.lines().count(), per_recording);
        assert_eq!(files(&root.join(&labels)).len(), per_recording);
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(root.join(&coco)).unwrap()).unwrap();
        assert_eq!(json["images"].as_array().unwrap().len(), per_recording);
        assert_eq!(json["categories"][0]["name"], "box-grasped");
        let again = gazegate(&args, root);
        assert_eq!(
            again.status.code(),
            Some(2),
            "pre-labels never overwrite label files"
        );
        assert!(
            stderr(&again).contains("never overwritten"),
            "{}",
            stderr(&again)
        );

        assert!(correct_from_truth(&root.join(name), &root.join(&ds)) > per_recording);
    }

    {
        // A Tobii Glasses 3 folder (the replay tests' 64 frames at 25 fps): names and counts.
        let tobii = root.join("tobii");
        crate::replay::video::tobii_folder(&tobii);
        let said = run(
            &[
                "dataset",
                "extract",
                "tobii",
                "--out",
                "ds-tobii",
                "--fps",
                "5",
                "--valid-gaze",
            ],
            root,
        );
        let images = files(&root.join("ds-tobii/images"));
        // One frame per 0.2 s slot: 13 slots. Frames 10-13 have an empty sample and 20-23 none
        // within 20 ms, so those slots take frames 14 and 24 instead.
        assert!(said.contains("8 without a valid gaze"), "{said}");
        let times: Vec<f64> = images.iter().map(|i| time_of(i)).collect();
        let want = [0, 5, 14, 15, 24, 25, 30, 35, 40, 45, 50, 55, 60];
        assert_eq!(times.len(), want.len(), "{images:?}");
        for (t, i) in times.iter().zip(want) {
            assert!((t - i as f64 * 0.04).abs() < 2e-3, "{images:?}");
        }
        assert!(
            images.iter().all(|i| i.starts_with("tobii__t")),
            "{images:?}"
        );
    }

    // One dataset, split so that no session is on both sides.
    run(
        &[
            "dataset",
            "merge",
            "ds-session-a",
            "ds-session-b",
            "--out",
            "merged",
        ],
        root,
    );
    assert_eq!(
        files(&root.join("merged/images/train")).len(),
        2 * per_recording
    );
    let split = |by: &str| {
        run(
            &["dataset", "split", "merged", "--val", "0.5", "--by", by],
            root,
        )
    };
    let said = split("recording");
    assert!(
        said.contains(&format!("train: {per_recording} images (1 groups)")),
        "{said}"
    );
    let side = |f: &str| -> Vec<String> {
        let text = std::fs::read_to_string(root.join("merged").join(f)).unwrap();
        let mut v: Vec<String> = text
            .lines()
            .map(|l| l.split("__t").next().unwrap().to_string())
            .collect();
        v.dedup();
        v
    };
    let (train, val) = (side("train.txt"), side("val.txt"));
    assert_eq!((train.len(), val.len()), (1, 1), "{train:?} {val:?}");
    assert_ne!(train, val);
    let check = run(&["dataset", "check", "merged/split.yaml"], root);
    assert!(!check.contains("in train and"), "{check}");
    // The same dataset split frame by frame: check sees the leak.
    split("image");
    let leaky = gazegate(&["dataset", "check", "merged/split.yaml"], root);
    assert!(
        stdout(&leaky).contains("frames in train and"),
        "{}",
        stdout(&leaky)
    );
    split("recording");

    // Fine-tune, score, export.
    let weights = pretrained();
    let weights = weights.to_str().unwrap();
    run(
        &[
            "train",
            "merged/split.yaml",
            "--weights",
            weights,
            "--epochs",
            "2",
            "--imgsz",
            "192",
            "--batch",
            "8",
            "--project",
            "runs",
            "--name",
            "ft",
            "--close-mosaic",
            "1",
            "--workers",
            "2",
        ],
        root,
    );
    let best = "runs/ft/weights/best.safetensors";
    run(
        &[
            "eval",
            "--weights",
            best,
            "--data",
            "merged/split.yaml",
            "--imgsz",
            "192",
            "--out",
            "eval",
        ],
        root,
    );
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(root.join("eval/metrics.json")).unwrap()).unwrap();
    assert!(
        metrics["metrics"]["images"].as_u64() == Some(per_recording as u64),
        "{metrics}"
    );
    run(
        &[
            "export",
            "--weights",
            best,
            "--imgsz",
            "192",
            "--dynamic",
            "--names",
            "box-grasped,box-not-grasped",
            "--out",
            "model.onnx",
        ],
        root,
    );

    // The fine-tuned model served; session a replayed through it.
    let exe = Path::new(env!("CARGO_BIN_EXE_gazegate"));
    let (mut child, target) =
        gazegate_server::soak::spawn_serve(exe, &root.join("model.onnx"), &[]).unwrap();
    let url = format!("http://{}", target.grpc);
    let replay = gazegate(
        &[
            "replay",
            "session-a",
            "--server",
            &url,
            "--fast",
            "--out",
            "timeline.csv",
        ],
        root,
    );
    let _ = child.kill();
    let _ = child.wait();
    assert!(replay.status.success(), "{}", stderr(&replay));
    let rows = csv_rows(&root.join("timeline.csv"));
    let rising: Vec<f64> = rows
        .iter()
        .filter(|r| r["edge"] == "rising")
        .map(|r| r["timestamp_s"].parse().unwrap())
        .collect();
    assert!(
        rising
            .first()
            .is_some_and(|&t| t >= events.grasp_s && t <= events.release_s),
        "the gate rises inside the recorded grasp ({:.2}-{:.2} s): rising edges at {rising:?}",
        events.grasp_s,
        events.release_s
    );
}
