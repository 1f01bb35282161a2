//! Issue 38's second pass over the way from a lab's own footage to a served gate, one test per
//! thing that broke, misled or was missing: a recording's frames each get their own outputs,
//! the embedded checkpoints by name, `train`'s start, a finished run's folder, the hints that
//! led to errors, the client's wait for the service, and the smaller items.

use std::path::Path;
use std::time::Instant;

use crate::support::{add_image, clean_dataset, label_line, scene};
use crate::util::{gazegate, gazegate_in, stderr, stdout};

fn ok(out: &std::process::Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what}: {}\n{}",
        stdout(out),
        stderr(out)
    );
    stdout(out) + &stderr(out)
}

/// `clean_dataset` in a new folder `dir`.
fn dataset(dir: &Path, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    clean_dataset(dir, n);
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn predict_on_a_whole_recording_names_every_frame_as_extract_does() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    ok(
        &gazegate_in(&["dataset", "record", "--out", "p02", "--seed", "1"], root),
        "record",
    );
    ok(
        &gazegate_in(
            &[
                "dataset",
                "extract",
                "p02",
                "--out",
                "all",
                "--every-s",
                "0",
            ],
            root,
        ),
        "extract",
    );
    let extracted = names(&root.join("all/images"));
    assert_eq!(extracted.len(), 247, "every frame of the 9.9 s at 25 fps");
    let args = [
        "predict",
        "p02",
        "--weights",
        "yolov9t-synth",
        "--imgsz",
        "96",
        "--batch",
        "8",
        "--save-txt",
        "pre",
        "--save",
        "ann",
    ];
    let said = ok(&gazegate_in(&args, root), "predict");
    assert!(said.contains("predicted 247 images"), "{said}");
    let stems = |dir: &str, ext: &str| -> Vec<String> {
        names(&root.join(dir))
            .iter()
            .map(|n| n.strip_suffix(ext).unwrap().to_string())
            .collect()
    };
    let want: Vec<String> = extracted
        .iter()
        .map(|n| n.strip_suffix(".jpg").unwrap().to_string())
        .collect();
    assert_eq!(
        stems("pre", ".txt"),
        want,
        "a label file per frame, named as extracted"
    );
    assert_eq!(stems("ann", ".jpg"), want, "an annotated copy per frame");
    // Milliseconds kept: two frames 40 ms apart never share a name.
    assert!(want.iter().any(|n| n.ends_with(".040")), "{:?}", &want[..3]);
}

#[test]
fn every_weights_takes_the_embedded_checkpoints_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let info = ok(&gazegate(&["model", "info", "--imgsz", "64"]), "model info");
    for name in [
        "yolov9t-gate ",
        "yolov9t-synth ",
        "yolov9t-synth-dr ",
        "yolov9t-gate-surfaces ",
    ] {
        assert!(info.contains(name), "model info lists {name}: {info}");
    }
    let info = ok(
        &gazegate(&["model", "info", "--weights", "yolov9t-synth-dr"]),
        "info",
    );
    assert!(info.contains("2,005,798 parameters"), "{info}");
    // Exported by name, with the class names the checkpoint now carries.
    let export = gazegate_in(
        &[
            "export",
            "--weights",
            "yolov9t-synth",
            "--imgsz",
            "64",
            "--out",
            "s.onnx",
        ],
        root,
    );
    let said = ok(&export, "export");
    assert!(
        said.contains("{0: 'box-grasped', 1: 'box-not-grasped'}"),
        "{said}"
    );
    dataset(&root.join("data"), 4);
    let eval = gazegate_in(
        &[
            "eval",
            "--weights",
            "yolov9t-synth-dr",
            "data",
            "--imgsz",
            "64",
            "--out",
            "e",
        ],
        root,
    );
    ok(&eval, "eval by name, data positional");
    let wrong = gazegate_in(
        &["predict", "data/images", "--weights", "yolov9t-sint"],
        root,
    );
    assert_eq!(wrong.status.code(), Some(2));
    let e = stderr(&wrong);
    assert!(
        e.contains("yolov9t-sint") && e.contains("yolov9t-synth-dr"),
        "{e}"
    );
}

#[test]
fn train_says_its_start_fine_tunes_by_default_and_warns_about_each_skipped_image() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let data = root.join("data");
    dataset(&data, 4);
    let img = scene(64, 48, &[[10, 10, 30, 30]]);
    let good = label_line(0, [10, 10, 30, 30], 64, 48);
    add_image(&data, "train", "bad_a", &img, Some("0 0.5 0.5 0.1\n"));
    add_image(
        &data,
        "train",
        "bad_b",
        &img,
        Some(&format!("{good} 0.93\n")),
    );
    let tiny = [
        "--imgsz",
        "64",
        "--batch",
        "4",
        "--epochs",
        "1",
        "--workers",
        "1",
        "--project",
        "runs",
    ];
    // --data as eval takes it; no --weights: the recommended embedded checkpoint.
    let said = ok(
        &gazegate_in(
            &[&["train", "--data", "data", "--name", "ft"][..], &tiny].concat(),
            root,
        ),
        "train",
    );
    let first = said.lines().next().unwrap_or_default();
    assert!(
        first.starts_with("start: fine-tuning yolov9t-gate"),
        "{said}"
    );
    for bad in ["bad_a.txt:1", "bad_b.txt:1"] {
        assert!(
            said.lines()
                .any(|l| l.contains("warning: train: skipped") && l.contains(bad)),
            "{bad}: {said}"
        );
    }
    assert!(
        said.contains("predict --save-conf"),
        "the 6-field line names its source: {said}"
    );
    // The finished run is complete: best validated, its table, plots and labelled batches.
    assert!(said.contains("macro average"), "{said}");
    let run = root.join("runs/ft");
    for f in [
        "metrics.json",
        "confusion_matrix.png",
        "confusion_matrix_normalized.png",
        "PR_curve.png",
        "F1_curve.png",
        "P_curve.png",
        "R_curve.png",
        "train_batch0.png",
        "train_batch1.png",
        "train_batch2.png",
        "val_batch0_labels.png",
        "val_batch0_pred.png",
    ] {
        assert!(run.join(f).is_file(), "{f}: {:?}", names(&run));
    }
    let scratch = gazegate_in(
        &[
            &["train", "data", "--from-scratch", "--name", "s"][..],
            &tiny,
        ]
        .concat(),
        root,
    );
    let said = ok(&scratch, "from scratch");
    assert!(said.starts_with("start: from scratch"), "{said}");
    let variant = gazegate_in(&["train", "data", "--variant", "s"], root);
    assert_eq!(
        variant.status.code(),
        Some(2),
        "--variant is for --from-scratch"
    );
    assert!(
        stderr(&variant).contains("--from-scratch"),
        "{}",
        stderr(&variant)
    );
}

#[test]
fn eval_and_predict_write_numbered_run_folders() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    dataset(&root.join("data"), 2);
    for _ in 0..2 {
        let eval = gazegate_in(
            &[
                "eval",
                "--weights",
                "yolov9t-synth",
                "--data",
                "data",
                "--imgsz",
                "64",
            ],
            root,
        );
        ok(&eval, "eval");
        let predict = gazegate_in(
            &[
                "predict",
                "data/images/val",
                "--weights",
                "yolov9t-synth",
                "--imgsz",
                "64",
                "--save",
            ],
            root,
        );
        ok(&predict, "predict");
    }
    assert_eq!(names(&root.join("runs/eval")), ["exp", "exp2"]);
    assert_eq!(names(&root.join("runs/predict")), ["exp", "exp2"]);
    assert!(root.join("runs/eval/exp2/metrics.json").is_file());
    assert_eq!(names(&root.join("runs/predict/exp2")).len(), 2);
}

#[test]
fn check_warns_when_val_cannot_grade_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    ok(
        &gazegate_in(&["dataset", "record", "--out", "rec"], root),
        "record",
    );
    ok(
        &gazegate_in(&["dataset", "extract", "rec", "--out", "ds"], root),
        "extract",
    );
    // An extract's own data.yaml names images/ for both splits.
    let same = ok(&gazegate_in(&["dataset", "check", "ds"], root), "check");
    assert!(
        same.contains("warning: val and train are the same 20 images"),
        "{same}"
    );
    // A dataset without val images.
    let data = root.join("noval");
    dataset(&data, 2);
    std::fs::remove_dir_all(data.join("images/val")).unwrap();
    std::fs::create_dir_all(data.join("images/val")).unwrap();
    let empty = gazegate_in(&["dataset", "check", "noval"], root);
    assert!(
        stdout(&empty).contains("warning: the val split has no images"),
        "{}",
        stdout(&empty)
    );
}

#[test]
fn a_client_waits_a_bounded_time_and_says_for_what() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    ok(
        &gazegate_in(&["dataset", "record", "--out", "rec"], root),
        "record",
    );
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let started = Instant::now();
    let url = format!("http://127.0.0.1:{port}");
    let out = gazegate_in(
        &["replay", "rec", "--server", &url, "--wait-s", "1.5"],
        root,
    );
    let took = started.elapsed().as_secs_f64();
    assert_eq!(out.status.code(), Some(2));
    let e = stderr(&out);
    assert!(e.contains("waiting up to 2 s for the gate service"), "{e}");
    assert!(
        e.contains("no gate service became ready") && e.contains("gazegate serve"),
        "{e}"
    );
    assert!((1.4..10.0).contains(&took), "bounded: {took:.1} s");
}

#[test]
fn help_lists_every_subcommand_and_the_release_build_carries_no_debug_info() {
    let top = stdout(&gazegate(&["--help"]));
    let dataset = stdout(&gazegate(&["dataset", "--help"]));
    let commands: Vec<&str> = dataset
        .split_once("Commands:")
        .unwrap()
        .1
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .take_while(|w| !w.ends_with(':'))
        .filter(|w| *w != "help")
        .collect();
    assert!(commands.len() >= 9, "{commands:?}");
    for c in commands {
        assert!(
            top.contains(c),
            "`gazegate --help` names `dataset {c}`: {top}"
        );
    }
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml"));
    let manifest: toml::Table = toml::from_str(&text.unwrap()).unwrap();
    let release = &manifest["profile"]["release"];
    let strip = release.get("strip").and_then(|s| s.as_str());
    let split = release.get("split-debuginfo").and_then(|s| s.as_str());
    assert!(
        matches!(strip, Some("debuginfo" | "symbols"))
            || matches!(split, Some("packed" | "unpacked")),
        "release builds strip or split their debug info: {release}"
    );
}
