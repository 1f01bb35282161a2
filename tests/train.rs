//! `gazegate train` through the binary: a kill -9 in the middle of an epoch, then `--resume`;
//! bad input named before training.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

use crate::util::{gazegate_in, stderr, stdout};

/// 16 synthetic 96×72 scenes through `gazegate dataset synth` (13 train, 3 val: 4 batches of 4).
fn synth(root: &Path) {
    let out = gazegate_in(
        &[
            "dataset", "synth", "--out", "data", "--images", "16", "--seed", "3", "--imgsz",
            "96,72",
        ],
        root,
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

const TINY: [&str; 12] = [
    "--imgsz",
    "64",
    "--batch",
    "4",
    "--workers",
    "1",
    "--close-mosaic",
    "1",
    "--project",
    "runs",
    "--name",
    "r",
];

/// Every checkpoint file in `weights/` parses completely (temporary `.name.pid.tmp` files of an
/// interrupted write are not checkpoints).
fn checkpoints_are_whole(weights: &Path) -> usize {
    let mut n = 0;
    for entry in std::fs::read_dir(weights).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        if name.ends_with(".state.safetensors") {
            gazegate_train::state::TrainState::load(&path)
                .unwrap_or_else(|e| panic!("{name}: {e}"));
        } else {
            gazegate_models::read_checkpoint(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        n += 1;
    }
    n
}

#[test]
fn a_kill_9_mid_epoch_then_resume_loses_no_finished_epoch() {
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path());
    let mut args = vec!["train", "data/data.yaml", "--epochs", "3"];
    args.extend(TINY);
    let mut child = Command::new(env!("CARGO_BIN_EXE_gazegate"))
        .args(&args)
        .current_dir(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait for epoch 2 to start: epoch 1 is finished and saved by then.
    let mut seen = String::new();
    for line in BufReader::new(child.stdout.take().unwrap()).lines() {
        let line = line.unwrap();
        seen.push_str(&line);
        seen.push('\n');
        if line.starts_with("epoch 2/3:") {
            break;
        }
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    // A kill during a checkpoint write leaves the killed run's temporary file behind.
    let stale = dir.path().join(format!(
        "runs/r/weights/.last.safetensors.{}.tmp",
        child.id()
    ));
    std::fs::write(&stale, b"half a checkpoint").unwrap();
    assert!(seen.contains("epoch 1 done"), "{seen}");
    let run = dir.path().join("runs/r");
    assert!(
        checkpoints_are_whole(&run.join("weights")) >= 4,
        "last and best, model and state"
    );
    let csv = std::fs::read_to_string(run.join("results.csv")).unwrap();
    assert!(
        csv.lines().nth(1).is_some_and(|l| l.starts_with("1,")),
        "{csv}"
    );

    let out = gazegate_in(&["train", "--resume", "runs/r", "--profile"], dir.path());
    assert!(out.status.success(), "{}\n{}", stdout(&out), stderr(&out));
    let said = stdout(&out);
    // --profile: where the resumed epochs' time went, every phase with a share.
    for phase in [
        "loader wait",
        "forward",
        "assignment + loss",
        "backward",
        "optimizer",
        "EMA",
        "validation",
    ] {
        let line = said
            .lines()
            .find(|l| l.starts_with(phase))
            .unwrap_or_else(|| panic!("{phase}: {said}"));
        assert!(line.ends_with('%'), "{line}");
    }
    let forward: f64 = said
        .lines()
        .find(|l| l.starts_with("forward"))
        .unwrap()
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(forward > 0.0, "{said}");
    assert!(
        said.contains(" batches, ") && said.contains(" images)"),
        "{said}"
    );
    assert!(
        said.contains("threads ") && said.contains(" compute (rayon"),
        "{said}"
    );
    assert!(
        said.contains("resuming") && said.contains("at epoch 2"),
        "{said}"
    );
    assert!(said.contains("finished 3 epochs"), "{said}");
    let csv = std::fs::read_to_string(run.join("results.csv")).unwrap();
    let epochs: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(epochs, ["1", "2", "3"], "{csv}");
    checkpoints_are_whole(&run.join("weights"));
    assert!(
        !stale.exists(),
        "the resumed run swept the killed run's temporary file"
    );
}

#[test]
fn bad_train_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path());
    let odd = gazegate_in(&["train", "data/data.yaml", "--imgsz", "100"], dir.path());
    assert_eq!(odd.status.code(), Some(2));
    assert!(
        stderr(&odd).contains("imgsz: 100 is not a positive multiple of 32"),
        "{}",
        stderr(&odd)
    );
    let nc = gazegate_in(
        &["train", "data/data.yaml", "--nc", "3", "--imgsz", "64"],
        dir.path(),
    );
    assert_eq!(nc.status.code(), Some(2));
    assert!(
        stderr(&nc)
            .contains("data.yaml: has 2 classes (box-grasped, box-not-grasped) but --nc is 3"),
        "{}",
        stderr(&nc)
    );
    let resume = gazegate_in(&["train", "--resume", "data"], dir.path());
    assert_eq!(resume.status.code(), Some(2));
    assert!(
        stderr(&resume).contains("not a gazegate train run folder"),
        "{}",
        stderr(&resume)
    );
    let weights = gazegate_in(
        &[
            "train",
            "data/data.yaml",
            "--imgsz",
            "64",
            "--weights",
            "data/data.yaml",
        ],
        dir.path(),
    );
    assert_eq!(weights.status.code(), Some(2));
    assert!(
        stderr(&weights).contains("data.yaml"),
        "{}",
        stderr(&weights)
    );
    // A missing data file: named, and no run folder announced or made.
    let missing = gazegate_in(&["train", "nope/data.yaml", "--imgsz", "64"], dir.path());
    assert_eq!(missing.status.code(), Some(2));
    assert!(
        stderr(&missing).contains("nope/data.yaml"),
        "{}",
        stderr(&missing)
    );
    assert!(
        !stdout(&missing).contains("run folder"),
        "{}",
        stdout(&missing)
    );
    // An unknown wait policy: named with its variable, before any run folder.
    let policy = Command::new(env!("CARGO_BIN_EXE_gazegate"))
        .args(["train", "data/data.yaml", "--imgsz", "64"])
        .env("GAZEGATE_WAIT_POLICY", "spin")
        .current_dir(dir.path())
        .output()
        .expect("run gazegate");
    assert_eq!(policy.status.code(), Some(2));
    assert!(
        stderr(&policy).contains(
            "GAZEGATE_WAIT_POLICY: \"spin\" is not a wait policy (expected active or passive)"
        ),
        "{}",
        stderr(&policy)
    );
    assert!(!dir.path().join("runs").exists());
}

#[test]
fn ctrl_c_finishes_the_step_saves_and_resume_continues_at_the_next_batch() {
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path());
    let mut args = vec![
        "train",
        "data/data.yaml",
        "--epochs",
        "2",
        "--log-every-s",
        "0",
    ];
    args.extend(TINY);
    let mut child = Command::new(env!("CARGO_BIN_EXE_gazegate"))
        .args(&args)
        .current_dir(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut reader = BufReader::new(child.stdout.take().unwrap());
    let mut seen = String::new();
    let mut line = String::new();
    while reader.read_line(&mut line).unwrap() > 0 {
        seen.push_str(&line);
        if line.starts_with("  epoch 1/2 batch 1/") {
            let sent = Command::new("kill")
                .args(["-INT", &child.id().to_string()])
                .status()
                .unwrap();
            assert!(sent.success());
        }
        line.clear();
    }
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130), "{seen}");
    assert!(seen.contains("interrupted; state saved"), "{seen}");
    let state = gazegate_train::state::TrainState::load(
        &dir.path().join("runs/r/weights/last.state.safetensors"),
    )
    .unwrap();
    let (epoch, batch) = (state.counters.epoch, state.counters.batch);
    assert!(
        epoch == 0 && (1..4).contains(&batch),
        "saved inside epoch 1 after a finished step: epoch {epoch} batch {batch}"
    );
    let out = gazegate_in(&["train", "--resume", "runs/r"], dir.path());
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains(&format!("resuming runs/r at epoch 1, batch {batch}")),
        "{}",
        stdout(&out)
    );
    assert!(
        stdout(&out).contains("finished 2 epochs"),
        "{}",
        stdout(&out)
    );
}

#[test]
fn fine_tuning_an_80_class_checkpoint_reinitialises_the_class_branch() {
    // The fixture is Ultralytics' yolov9t layout with random weights and nc = 80 (it proves
    // loading, not pretraining); the synthetic set has 2 classes.
    let dir = tempfile::tempdir().unwrap();
    synth(dir.path());
    let weights = crate::util::fixture("yolov9t.pt");
    let mut args = vec![
        "train",
        "data/data.yaml",
        "--epochs",
        "1",
        "--weights",
        weights.to_str().unwrap(),
    ];
    args.extend(TINY);
    let out = gazegate_in(&args, dir.path());
    assert!(out.status.success(), "{}\n{}", stdout(&out), stderr(&out));
    let said = stdout(&out);
    assert!(
        said.contains("class branch re-initialised")
            && said.contains("checkpoint nc 80 → data set nc 2"),
        "{said}"
    );
    let (model, _) = gazegate_models::YoloV9::load(
        dir.path().join("runs/r/weights/last.safetensors"),
        &burn::prelude::Device::flex(),
    )
    .unwrap();
    assert_eq!(model.nc(), 2);

    // The trained checkpoint knows its classes and size: `export` without --names / --imgsz
    // takes them, and `eval` of the export on the same data.yaml agrees on the names.
    let best = dir.path().join("runs/r/weights/best.safetensors");
    let meta = gazegate_models::read_checkpoint(&best)
        .unwrap()
        .meta
        .unwrap();
    assert_eq!(
        (meta.names.as_slice(), meta.imgsz),
        (
            &["box-grasped".to_string(), "box-not-grasped".to_string()][..],
            64
        )
    );
    let export = gazegate_in(
        &[
            "export",
            "--weights",
            best.to_str().unwrap(),
            "--out",
            "best.onnx",
        ],
        dir.path(),
    );
    assert!(export.status.success(), "{}", stderr(&export));
    let said = stdout(&export);
    assert!(
        said.contains("images [1, 3, 64, 64]")
            && said.contains("names: {0: 'box-grasped', 1: 'box-not-grasped'}"),
        "{said}"
    );
    let eval = gazegate_in(
        &[
            "eval",
            "--model",
            "best.onnx",
            "--data",
            "data/data.yaml",
            "--json",
        ],
        dir.path(),
    );
    assert!(eval.status.success(), "{}", stderr(&eval));
}
