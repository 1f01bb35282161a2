//! The worked example of docs/dataset.md ("From your own recordings"), run as written: the
//! commands are read from the guide's `sh` block and run through the binary, in order, on three
//! sessions: `p01` a Tobii Pro Glasses 3 folder (H.264 `scenevideo.mp4`, gzip'd gaze, read by the
//! default build), `p02` and `p03` `dataset record` folders. What the test changes, and only that:
//! - `[...]` (optional flags) are left out;
//! - [`SCALE`]: the training run is cut to 2 epochs at 192 px;
//! - `serve` binds ports the OS picks (`--http/--grpc 127.0.0.1:0`) and `replay` is pointed at
//!   the printed gRPC address, started at once, without waiting for `ready`;
//! - step 3 (a person correcting the pre-labels in CVAT) is the recordings' ground truth written
//!   over the pre-labels, just before the first `dataset merge`.
//!
//! Each hand-off is checked: names that trace back to frame times, counts, no recording on both
//! sides of the split, the run folder's files, and the served gate rising inside the recorded
//! grasp of the Tobii session.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};

use crate::util::{csv_rows, gazegate_in as gazegate, stderr, stdout};

/// Flags of the guide replaced to keep the test short, as (written, run).
const SCALE: [(&str, &str); 2] = [
    (
        "--epochs 30",
        "--epochs 2 --batch 8 --workers 2 --close-mosaic 1",
    ),
    ("--imgsz 320", "--imgsz 192"),
];

/// The scene frame size of `dataset record`.
const W: f64 = 320.0;
const H: f64 = 240.0;

fn run(args: &[&str], dir: &Path) -> String {
    let out = gazegate(args, dir);
    assert!(
        out.status.success(),
        "gazegate {}: {}\n{}",
        args.join(" "),
        stdout(&out),
        stderr(&out)
    );
    stdout(&out) + &stderr(&out)
}

fn files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.starts_with('.'))
        .collect();
    v.sort();
    v
}

/// The frame time a `dataset extract` image name carries (`<recording>__t<seconds>.jpg`).
fn time_of(name: &str) -> f64 {
    let stem = name.trim_end_matches(".jpg").trim_end_matches(".txt");
    stem.rsplit_once("__t").unwrap().1.parse().unwrap()
}

/// The guide's commands: the first `sh` block after the heading, continuation lines joined,
/// comments and `[...]` left out.
fn guide() -> Vec<String> {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/dataset.md"))
            .unwrap();
    let section = doc
        .split_once("## From your own recordings")
        .expect("the guide's heading")
        .1;
    let block = section
        .split_once("```sh\n")
        .unwrap()
        .1
        .split_once("```")
        .unwrap()
        .0;
    let mut commands = Vec::new();
    let mut line = String::new();
    for raw in block.lines() {
        let raw = raw.trim();
        if raw.starts_with('#') || raw.is_empty() {
            continue;
        }
        line.push_str(raw.trim_end_matches('\\'));
        line.push(' ');
        if raw.ends_with('\\') {
            continue;
        }
        let mut command = String::new();
        let mut depth = 0;
        for c in line.chars() {
            match c {
                '[' => depth += 1,
                ']' => depth -= 1,
                _ if depth == 0 => command.push(c),
                _ => {}
            }
        }
        commands.push(command.split_whitespace().collect::<Vec<_>>().join(" "));
        line.clear();
    }
    commands
}

/// A Tobii Pro Glasses 3 folder made from a `dataset record` recording: its frames as an H.264
/// `scenevideo.mp4` at their own times (the bundled encoder), its gaze as `gazedata.gz` lines.
fn tobii_from_record(record: &Path, dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let frames = csv_rows(&record.join("frames.csv"));
    let mut video = gazegate_recording::video::H264Writer::create(
        &dir.join("scenevideo.mp4"),
        W as u32,
        H as u32,
        25.0,
    )
    .unwrap();
    for f in &frames {
        let img = image::open(record.join(&f["file"])).unwrap().to_rgb8();
        video.write(&img, f["t_s"].parse().unwrap()).unwrap();
    }
    video.finish().unwrap();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    for g in csv_rows(&record.join("gaze.csv")) {
        let t: f64 = g["t_s"].parse().unwrap();
        let data = match (g["gx"].parse::<f64>(), g["gy"].parse::<f64>()) {
            (Ok(x), Ok(y)) => serde_json::json!({ "gaze2d": [x, y] }),
            _ => serde_json::json!({}),
        };
        let line = serde_json::json!({ "type": "gaze", "timestamp": t, "data": data });
        writeln!(gz, "{line}").unwrap();
    }
    std::fs::write(dir.join("gazedata.gz"), gz.finish().unwrap()).unwrap();
    let g3 = serde_json::json!({
        "name": "p01",
        "duration": 9.9,
        "scenecamera": { "file": "scenevideo.mp4", "camera-calibration": { "resolution": [W, H] } },
        "gaze": { "file": "gazedata.gz" }
    });
    std::fs::write(dir.join("recording.g3"), g3.to_string()).unwrap();
}

/// Replace the pre-labels of `ds` with the recording's ground truth (`truth.csv`, pixels of the
/// frames), as a person correcting them would; returns the boxes written.
fn correct_from_truth(record: &Path, ds: &Path) -> usize {
    let frame_at: BTreeMap<String, String> = csv_rows(&record.join("frames.csv"))
        .iter()
        .map(|f| {
            let t: f64 = f["t_s"].parse().unwrap();
            (format!("{t:08.3}"), f["frame"].clone())
        })
        .collect();
    let truth = csv_rows(&record.join("truth.csv"));
    let mut boxes = 0;
    for image in files(&ds.join("images")) {
        let frame = &frame_at[&format!("{:08.3}", time_of(&image))];
        let mut text = String::new();
        for t in truth.iter().filter(|t| &t["frame"] == frame) {
            let c = |k: &str| t[k].parse::<f64>().unwrap();
            let (x1, y1) = (c("x1").max(0.0), c("y1").max(0.0));
            let (x2, y2) = (c("x2").min(W), c("y2").min(H));
            let (cx, cy) = ((x1 + x2) / 2.0 / W, (y1 + y2) / 2.0 / H);
            let (w, h) = ((x2 - x1) / W, (y2 - y1) / H);
            text.push_str(&format!("{} {cx:.6} {cy:.6} {w:.6} {h:.6}\n", t["class"]));
            boxes += 1;
        }
        let label = ds.join("labels").join(image.replace(".jpg", ".txt"));
        std::fs::write(label, text).unwrap();
    }
    boxes
}

/// `gazegate serve ARGS` on OS-picked ports; returns the child and its gRPC URL as soon as it
/// has printed its addresses (before `ready`: the model may still be warming up).
fn serve(args: &[&str], dir: &Path) -> (Child, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_gazegate"))
        .args(args)
        .args(["--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0"])
        .current_dir(dir)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first = lines
        .by_ref()
        .map(Result::unwrap)
        .find(|l| l.contains("grpc://"))
        .expect("serve prints its addresses");
    std::thread::spawn(move || lines.for_each(drop));
    let addr = |scheme: &str| {
        let a = first
            .split_whitespace()
            .find_map(|w| w.strip_prefix(scheme))
            .unwrap_or_else(|| panic!("{first}"));
        format!("http://{a}")
    };
    (child, addr("grpc://"), addr("http://"))
}

/// Per extract: the frames of one 0.5 s slot each from the first frame's time.
fn slots(record: &Path) -> usize {
    let frames = csv_rows(&record.join("frames.csv"));
    let last: f64 = frames.last().unwrap()["t_s"].parse().unwrap();
    (last / 0.5 + 1e-9).floor() as usize + 1
}

#[test]
fn the_guide_from_recordings_to_a_served_gate_runs_as_written() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let events = gazegate_controller::StoopTask::default().events();
    // Three sessions of the pick-and-place task; p01 as the glasses write it.
    for (name, seed) in [("p01", "0"), ("p02", "1"), ("p03", "2")] {
        run(
            &[
                "dataset",
                "record",
                "--out",
                &format!("truth/{name}"),
                "--seed",
                seed,
            ],
            root,
        );
    }
    tobii_from_record(&root.join("truth/p01"), &root.join("sessions/p01"));
    for name in ["p02", "p03"] {
        std::fs::create_dir_all(root.join("sessions")).unwrap();
        std::fs::rename(
            root.join("truth").join(name),
            root.join("sessions").join(name),
        )
        .unwrap();
    }
    let record = |name: &str| {
        if name == "p01" {
            root.join("truth/p01")
        } else {
            root.join("sessions").join(name)
        }
    };
    let per_session = slots(&record("p01"));

    let commands = guide();
    assert!(commands.len() >= 12, "{commands:?}");
    let mut server: Option<(Child, String, String)> = None;
    let mut corrected = false;
    for written in &commands {
        let mut line = written.clone();
        for (from, to) in SCALE {
            line = line.replace(from, to);
        }
        let background = line.ends_with('&');
        let args: Vec<&str> = line
            .trim_end_matches('&')
            .split_whitespace()
            .skip(1)
            .collect();
        assert_eq!(
            written.split_whitespace().next(),
            Some("gazegate"),
            "{written}"
        );
        if args[0] == "dataset" && args[1] == "merge" && !corrected {
            for name in ["p01", "p02", "p03"] {
                let ds = root.join(format!("ds-{name}"));
                assert!(
                    correct_from_truth(&record(name), &ds) > per_session,
                    "{name}"
                );
            }
            corrected = true;
        }
        if args[0] == "serve" {
            assert!(background, "the guide runs serve in the background");
            server = Some(serve(&args, root));
            continue;
        }
        if args[0] == "replay" {
            let (_, grpc, http) = server.as_ref().expect("serve came first");
            // The likely mistake first: the HTTP port.
            let wrong = gazegate(&[&args[..], &["--server", http]].concat(), root);
            assert_eq!(wrong.status.code(), Some(2));
            assert!(stderr(&wrong).contains("HTTP port"), "{}", stderr(&wrong));
            let said = run(&[&args[..], &["--server", grpc]].concat(), root);
            check_replay(root, &said, &events);
            continue;
        }
        let said = run(&args, root);
        check_step(root, &args, &said, per_session);
    }
    let (mut child, ..) = server.expect("the guide serves the model");
    let _ = child.kill();
    let _ = child.wait();
    assert!(corrected, "the guide merges the corrected extracts");
}

/// What each step must have handed on.
fn check_step(root: &Path, args: &[&str], said: &str, per_session: usize) {
    match args {
        ["dataset", "extract", session, "--out", ds, ..] => {
            assert!(
                said.contains(&format!("extracted {per_session} of")),
                "{said}"
            );
            let images = files(&root.join(ds).join("images"));
            assert_eq!(images.len(), per_session);
            let name = Path::new(session)
                .file_name()
                .unwrap()
                .to_string_lossy()
                .into_owned();
            for (i, image) in images.iter().enumerate() {
                assert!(image.starts_with(&format!("{name}__t")), "{image}");
                assert!(
                    (time_of(image) - 0.5 * i as f64).abs() < 0.021,
                    "{image}: every 0.5 s"
                );
            }
            let gaze = csv_rows(&root.join(ds).join("gaze.csv"));
            assert_eq!(gaze.len(), per_session);
            assert!(gaze.iter().any(|g| g["gaze_status"] == "valid"), "{gaze:?}");
            // The hint leads to merge before split, never to a split of one session.
            assert!(
                said.contains("dataset merge") && !said.contains(&format!("split {ds}")),
                "{said}"
            );
        }
        ["predict", images, ..] => {
            let ds = images.trim_end_matches("/images");
            let labels: Vec<String> = files(&root.join(ds).join("labels"));
            let frames: Vec<String> = files(&root.join(images));
            assert_eq!(labels.len(), frames.len(), "a label file per frame");
            for (l, f) in labels.iter().zip(&frames) {
                assert_eq!(l.trim_end_matches(".txt"), f.trim_end_matches(".jpg"));
            }
            assert!(
                said.contains(&format!("predicted {} images", frames.len())),
                "{said}"
            );
        }
        ["dataset", "merge", .., "--out", out] => {
            assert_eq!(
                files(&root.join(out).join("images/train")).len(),
                3 * per_session
            );
            let gaze = csv_rows(&root.join(out).join("gaze.csv"));
            assert_eq!(
                gaze.len(),
                3 * per_session,
                "merge keeps each extract's gaze.csv"
            );
            assert!(
                gaze.iter()
                    .all(|g| root.join(out).join(&g["image"]).is_file())
            );
        }
        ["dataset", "split", data, ..] => {
            assert!(
                said.contains("(1 groups)") && said.contains("(2 groups)"),
                "{said}"
            );
            // 0.2 of 3 recordings cannot be had: the split says what it did.
            assert!(said.contains("note: val holds 3"), "{said}");
            let side = |f: &str| -> Vec<String> {
                let text = std::fs::read_to_string(root.join(data).join(f)).unwrap();
                let mut v: Vec<String> = text
                    .lines()
                    .map(|l| l.split("__t").next().unwrap().to_string())
                    .collect();
                v.sort();
                v.dedup();
                v
            };
            let (train, val) = (side("train.txt"), side("val.txt"));
            assert_eq!((train.len(), val.len()), (2, 1), "{train:?} {val:?}");
            assert!(!train.contains(&val[0]));
        }
        ["dataset", "check", ..] => {
            // The folder stands for the split's split.yaml: a val split, no leak.
            assert!(said.contains("0 errors"), "{said}");
            assert!(
                !said.contains("in train and") && !said.contains("val split"),
                "{said}"
            );
        }
        ["train", ..] => {
            assert!(said.contains("start: fine-tuning yolov9t-gate"), "{said}");
            let run_dir = root.join("runs/train/exp");
            for f in [
                "weights/best.safetensors",
                "metrics.json",
                "confusion_matrix.png",
                "PR_curve.png",
                "F1_curve.png",
                "train_batch0.png",
                "val_batch0_labels.png",
                "val_batch0_pred.png",
            ] {
                assert!(run_dir.join(f).is_file(), "{f} in the run folder: {said}");
            }
            assert!(
                said.contains("macro average"),
                "the per-class table: {said}"
            );
        }
        ["eval", ..] => {
            let metrics: serde_json::Value = serde_json::from_slice(
                &std::fs::read(root.join("runs/eval/exp/metrics.json")).unwrap(),
            )
            .unwrap();
            assert_eq!(
                metrics["metrics"]["images"].as_u64(),
                Some(per_session as u64)
            );
        }
        ["export", .., "--out", out] => assert!(root.join(out).is_file()),
        other => panic!("the guide has a step the test does not check: {other:?}"),
    }
}

/// The served gate rises inside the Tobii session's recorded grasp.
fn check_replay(root: &Path, said: &str, events: &gazegate_controller::TaskEvents) {
    assert!(said.contains("Tobii Pro Glasses 3"), "{said}");
    let rows = csv_rows(&root.join("p01-timeline.csv"));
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
