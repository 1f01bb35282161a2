//! End-to-end tests through the `gazegate` binary, each in a fresh temporary folder.

mod architecture;
mod balance;
mod controller;
mod demo;
mod eval;
mod figures;
mod gate;
mod infer;
mod model;
mod own_footage;
mod quantize;
mod realtime;
mod remote;
mod replay;
mod server;
mod server_hardening;
#[path = "../dataset/tests/support/mod.rs"]
mod support;
mod train;
mod util;
mod workflow;

use std::path::Path;

use util::{gazegate_in as gazegate, stderr, stdout};

/// A dataset with each fault `check` knows exactly once.
fn broken_dataset(root: &Path) -> std::path::PathBuf {
    use support::{add_image, label_line, scene};
    let yaml = support::write_yaml(root, &["box-grasped", "box-not-grasped"]);
    let img = scene(64, 48, &[[10, 10, 30, 30]]);
    let good = label_line(0, [10, 10, 30, 30], 64, 48);
    add_image(root, "train", "a_good", &img, Some(&format!("{good}\n")));
    add_image(root, "train", "b_background", &img, None);
    add_image(
        root,
        "train",
        "c_field_count",
        &img,
        Some(&format!("{good}\n0 0.5 0.5 0.1\n")),
    );
    add_image(
        root,
        "train",
        "d_not_numeric",
        &img,
        Some("1 0.5 0.5 zero 0.1\n"),
    );
    add_image(
        root,
        "train",
        "e_class",
        &img,
        Some(&format!("{good}\n7 0.5 0.5 0.1 0.1\n")),
    );
    add_image(
        root,
        "train",
        "f_outside",
        &img,
        Some("0 1.5 0.5 0.1 0.1\n"),
    );
    add_image(
        root,
        "train",
        "g_zero_area",
        &img,
        Some("1 0.5 0.5 0.0 0.1\n"),
    );
    add_image(
        root,
        "val",
        "h_duplicate",
        &img,
        Some(&format!("{good}\n{good}\n")),
    );
    add_image(root, "val", "i_good", &img, Some(&format!("{good}\n")));
    // unreadable and truncated images
    std::fs::write(
        root.join("images/val/j_unreadable.png"),
        b"this is not a png",
    )
    .unwrap();
    std::fs::write(
        root.join("labels/val/j_unreadable.txt"),
        format!("{good}\n"),
    )
    .unwrap();
    let mut jpeg = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut jpeg),
        image::ImageFormat::Jpeg,
    )
    .unwrap();
    std::fs::write(
        root.join("images/val/k_truncated.jpg"),
        &jpeg[..jpeg.len() * 2 / 3],
    )
    .unwrap();
    // a label that belongs to no image
    std::fs::write(root.join("labels/train/z_orphan.txt"), format!("{good}\n")).unwrap();
    yaml
}

#[test]
fn check_lists_each_fault_once_at_its_line_and_exits_1() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = broken_dataset(dir.path());
    let before = snapshot(dir.path());
    let out = gazegate(&["dataset", "check", yaml.to_str().unwrap()], dir.path());
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}{}",
        stdout(&out),
        stderr(&out)
    );
    let text = stdout(&out);
    let root = dir.path().display().to_string();
    let expected = [
        format!("{root}/labels/train/c_field_count.txt:2: error: wrong field count: 4 fields"),
        format!("{root}/labels/train/d_not_numeric.txt:1: error: field 4 is not a number: `zero`"),
        format!("{root}/labels/train/e_class.txt:2: error: class 7 out of range (nc = 2)"),
        format!("{root}/labels/train/f_outside.txt:1: error: field 2 = 1.5 outside [0, 1]"),
        format!("{root}/labels/train/g_zero_area.txt:1: error: zero-area box"),
        format!("{root}/labels/train/z_orphan.txt: warning: label file without an image"),
        format!("{root}/labels/val/h_duplicate.txt:2: warning: duplicate box (same as line 1)"),
        format!("{root}/images/val/j_unreadable.png: error: unreadable image"),
        format!("{root}/images/val/k_truncated.jpg: error: truncated JPEG"),
    ];
    for e in &expected {
        assert_eq!(
            text.lines().filter(|l| l.starts_with(e.as_str())).count(),
            1,
            "expected once: {e}\n---\n{text}"
        );
    }
    let problem_lines = text
        .lines()
        .filter(|l| l.contains(": error: ") || l.contains(": warning: "))
        .count();
    assert_eq!(problem_lines, expected.len(), "{text}");
    assert!(text.contains("7 errors, 2 warnings"), "{text}");
    // background image counted; per-split counts present
    assert!(
        text.lines()
            .any(|l| l.starts_with("train") && l.split_whitespace().nth(2) == Some("1")),
        "{text}"
    );
    assert_eq!(
        snapshot(dir.path()),
        before,
        "check must not modify the dataset"
    );

    let json = gazegate(
        &["dataset", "check", "--json", yaml.to_str().unwrap()],
        dir.path(),
    );
    assert_eq!(json.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(v["problems"].as_array().unwrap().len(), expected.len());
    let field_count = v["problems"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["kind"] == "field_count")
        .unwrap();
    assert_eq!(
        (
            field_count["line"].as_u64(),
            field_count["severity"].as_str()
        ),
        (Some(2), Some("error"))
    );
    assert!(
        field_count["path"]
            .as_str()
            .unwrap()
            .ends_with("labels/train/c_field_count.txt")
    );
}

/// Every file's path, size and modification time, to prove nothing was touched.
fn snapshot(root: &Path) -> Vec<(std::path::PathBuf, u64, std::time::SystemTime)> {
    let mut v: Vec<_> = walkdir::WalkDir::new(root)
        .into_iter()
        .filter_map(Result::ok)
        .filter(|e| e.file_type().is_file())
        .map(|e| {
            let m = e.metadata().unwrap();
            (e.into_path(), m.len(), m.modified().unwrap())
        })
        .collect();
    v.sort();
    v
}

#[test]
fn a_dataset_folder_stands_for_its_data_yaml() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = broken_dataset(dir.path());
    let by_file = gazegate(
        &["dataset", "check", "--json", yaml.to_str().unwrap()],
        dir.path(),
    );
    let by_folder = gazegate(
        &["dataset", "check", "--json", dir.path().to_str().unwrap()],
        dir.path(),
    );
    assert_eq!(by_folder.status.code(), Some(1), "{}", stderr(&by_folder));
    assert_eq!(
        by_folder.stdout, by_file.stdout,
        "the folder's data.yaml is the one checked"
    );
    let empty = tempfile::tempdir().unwrap();
    let none = gazegate(
        &["dataset", "check", empty.path().to_str().unwrap()],
        dir.path(),
    );
    assert_eq!(none.status.code(), Some(2));
    assert!(
        stderr(&none).contains("a folder without a data.yaml")
            && !stderr(&none).contains("Is a directory"),
        "{}",
        stderr(&none)
    );
}

#[test]
fn a_malformed_data_yaml_names_the_key_and_the_file() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("data.yaml"),
        "train: images/train\nval: images/val\nnames: [a, b]\nnc: 3\n",
    )
    .unwrap();
    let out = gazegate(&["dataset", "check", "data.yaml"], dir.path());
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("data.yaml: key `nc`: nc is 3 but `names` has 2 entries"),
        "{}",
        stderr(&out)
    );
    let missing = gazegate(&["dataset", "stats", "nope.yaml"], dir.path());
    assert_eq!(missing.status.code(), Some(2));
    assert!(
        stderr(&missing).contains("nope.yaml: No such file"),
        "{}",
        stderr(&missing)
    );
}

#[test]
fn a_roboflow_export_reads_with_its_relative_split_paths() {
    // Roboflow: data.yaml beside train/ valid/ test/, each with images/ and labels/, and
    // `train: ../train/images` paths that only work after Ultralytics' `../` retry.
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::write(
        root.join("data.yaml"),
        "train: ../train/images\nval: ../valid/images\ntest: ../test/images\n\nnc: 2\nnames: ['box-grasped', 'box-not-grasped']\n\nroboflow:\n  workspace: lab\n  version: 3\n",
    )
    .unwrap();
    let img = support::scene(80, 60, &[[5, 5, 25, 35], [40, 10, 70, 50]]);
    let mut n = 0;
    for (split, count) in [("train", 3), ("valid", 2), ("test", 1)] {
        let (images, labels) = (
            root.join(split).join("images"),
            root.join(split).join("labels"),
        );
        std::fs::create_dir_all(&images).unwrap();
        std::fs::create_dir_all(&labels).unwrap();
        for i in 0..count {
            n += 1;
            img.save(images.join(format!("frame{i}_jpg.rf.abc{n}.jpg")))
                .unwrap();
            let lines = [
                support::label_line(0, [5, 5, 25, 35], 80, 60),
                support::label_line(1, [40, 10, 70, 50], 80, 60),
            ];
            std::fs::write(
                labels.join(format!("frame{i}_jpg.rf.abc{n}.txt")),
                lines.join("\n"),
            )
            .unwrap();
        }
    }
    let out = gazegate(&["dataset", "stats", "--json", "data.yaml"], root);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["total"]["images"], 6);
    assert_eq!(v["total"]["boxes_per_class"], serde_json::json!([6, 6]));
    let splits: Vec<_> = v["splits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["split"].clone(), s["images"].clone()))
        .collect();
    assert_eq!(
        splits,
        [
            ("train".into(), 3.into()),
            ("val".into(), 2.into()),
            ("test".into(), 1.into())
        ]
    );
    let check = gazegate(&["dataset", "check", "data.yaml"], root);
    assert!(check.status.success(), "{}", stdout(&check));
    assert!(
        stdout(&check).contains("0 errors, 0 warnings; 6 of 6 images usable"),
        "{}",
        stdout(&check)
    );
}

#[test]
fn a_coco_import_reads_back_with_the_right_boxes() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("coco");
    std::fs::create_dir_all(src.join("imgs")).unwrap();
    support::scene(200, 100, &[[20, 10, 60, 50]])
        .save(src.join("imgs/a.png"))
        .unwrap();
    support::scene(100, 100, &[])
        .save(src.join("imgs/b.png"))
        .unwrap();
    let json = serde_json::json!({
        "images": [
            {"id": 11, "file_name": "imgs/a.png", "width": 200, "height": 100},
            {"id": 12, "file_name": "imgs/b.png", "width": 100, "height": 100}
        ],
        "annotations": [
            {"id": 1, "image_id": 11, "category_id": 7, "bbox": [20, 10, 40, 40], "area": 1600, "iscrowd": 0},
            {"id": 2, "image_id": 11, "category_id": 3, "bbox": [150, 50, 60, 80], "area": 4800, "iscrowd": 0},
            {"id": 3, "image_id": 12, "category_id": 3, "bbox": [0, 0, 10, 10], "area": 100, "iscrowd": 1}
        ],
        "categories": [{"id": 7, "name": "box-not-grasped"}, {"id": 3, "name": "box-grasped"}]
    });
    std::fs::write(src.join("instances.json"), json.to_string()).unwrap();
    let before = snapshot(&src);
    let out = gazegate(
        &[
            "dataset",
            "import-coco",
            "--json",
            "coco/instances.json",
            "--images",
            "coco",
            "--out",
            "yolo",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("COCO category 3 -> class 0 (box-grasped)"),
        "{}",
        stdout(&out)
    );
    assert_eq!(snapshot(&src), before, "the COCO source is left untouched");
    let labels = std::fs::read_to_string(dir.path().join("yolo/labels/train/imgs_a.txt")).unwrap();
    // id 7 -> class 1: x 20..60 of 200, y 10..50 of 100; id 3 -> class 0, clipped to x 150..200, y
    // 50..100
    assert_eq!(
        labels,
        "1 0.200000 0.300000 0.200000 0.400000\n0 0.875000 0.750000 0.250000 0.500000\n"
    );
    assert_eq!(
        std::fs::read_to_string(dir.path().join("yolo/labels/train/imgs_b.txt")).unwrap(),
        "",
        "crowd skipped"
    );
    let map: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("yolo/category_map.json")).unwrap())
            .unwrap();
    assert_eq!(
        map[1],
        serde_json::json!({"coco_id": 7, "class": 1, "name": "box-not-grasped"})
    );
    let check = gazegate(&["dataset", "check", "yolo/data.yaml"], dir.path());
    assert!(check.status.success(), "{}", stdout(&check));
    // writing into a non-empty folder is refused
    let again = gazegate(
        &[
            "dataset",
            "import-coco",
            "--json",
            "coco/instances.json",
            "--images",
            "coco",
            "--out",
            "yolo",
        ],
        dir.path(),
    );
    assert_eq!(again.status.code(), Some(2));
    assert!(
        stderr(&again).contains("exists and is not empty"),
        "{}",
        stderr(&again)
    );
    let bad = gazegate(
        &[
            "dataset",
            "import-coco",
            "--json",
            "coco/imgs/a.png",
            "--images",
            "coco",
            "--out",
            "y2",
        ],
        dir.path(),
    );
    assert!(
        stderr(&bad).contains("a.png") && bad.status.code() == Some(2),
        "{}",
        stderr(&bad)
    );
}

#[test]
fn preview_writes_a_grid_of_augmented_samples() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = support::clean_dataset(dir.path(), 6);
    let out = gazegate(
        &[
            "dataset",
            "preview",
            yaml.to_str().unwrap(),
            "--out",
            "p.png",
            "--imgsz",
            "96",
            "--count",
            "4",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let img = image::open(dir.path().join("p.png")).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (192, 192));
    // class colours of the drawn boxes are present
    let green = img.pixels().filter(|p| p.0 == [40, 200, 70]).count();
    let orange = img.pixels().filter(|p| p.0 == [255, 140, 0]).count();
    assert!(green > 20 && orange > 20, "green {green}, orange {orange}");
}

/// Every label file under `root`, by relative path, with its bytes.
fn label_files(root: &Path) -> Vec<(std::path::PathBuf, Vec<u8>)> {
    snapshot(&root.join("labels"))
        .into_iter()
        .map(|(p, _, _)| {
            (
                p.strip_prefix(root).unwrap().to_path_buf(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

#[test]
fn record_writes_a_recording_timed_like_the_simulated_task() {
    let dir = tempfile::tempdir().unwrap();
    let run = gazegate(
        &[
            "dataset",
            "record",
            "--out",
            "rec",
            "--imgsz",
            "96,72",
            "--fps",
            "10",
            "--gaze-hz",
            "20",
        ],
        dir.path(),
    );
    assert!(run.status.success(), "{}", stderr(&run));
    // The controller's default task lasts 9.9 s: 99 frames at 10 fps, 198 gaze samples at 20 Hz.
    assert!(
        stdout(&run).contains("wrote 99 frames and 198 gaze samples"),
        "{}",
        stdout(&run)
    );
    assert!(
        stdout(&run).contains("grasp at 2.60 s, release at 7.30 s"),
        "{}",
        stdout(&run)
    );
    let frames = std::fs::read_to_string(dir.path().join("rec/frames.csv")).unwrap();
    let held: Vec<f64> = frames
        .lines()
        .filter(|l| l.ends_with(",holding"))
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    // 2.6..7.3 s at 10 fps: 47 frames, 48 when the release instant rounds above 7.3.
    assert!((47..=48).contains(&held.len()), "{held:?}");
    assert!(
        held.iter().all(|t| (2.6 - 1e-9..=7.3 + 1e-9).contains(t)),
        "{held:?}"
    );
    let again = gazegate(&["dataset", "record", "--out", "rec"], dir.path());
    assert_eq!(again.status.code(), Some(2));
    assert!(stderr(&again).contains("not empty"), "{}", stderr(&again));
}

#[test]
fn synth_then_check_passes_with_the_per_class_counts_and_a_seed_repeats_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let synth = |out: &str, seed: &str| {
        gazegate(
            &[
                "dataset", "synth", "--out", out, "--images", "40", "--seed", seed, "--imgsz",
                "160,120",
            ],
            dir.path(),
        )
    };
    let run = synth("a", "5");
    assert!(run.status.success(), "{}", stderr(&run));
    let said = stdout(&run);
    let grasped: usize = said
        .split(" box-grasped")
        .next()
        .unwrap()
        .rsplit(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(said.contains("wrote 40 images (32 train, 8 val"), "{said}");

    let check = gazegate(&["dataset", "check", "a/data.yaml"], dir.path());
    assert!(check.status.success(), "{}", stdout(&check));
    let text = stdout(&check);
    assert!(
        text.contains("0 errors, 0 warnings; 40 of 40 images usable"),
        "{text}"
    );
    let all = text.lines().find(|l| l.starts_with("all")).unwrap();
    let cells: Vec<usize> = all
        .split_whitespace()
        .skip(1)
        .map(|c| c.parse().unwrap())
        .collect();
    assert_eq!(cells[0], 40);
    assert_eq!(
        cells[3], grasped,
        "check counts the grasped boxes synth wrote: {text}"
    );
    assert_eq!(cells[2], cells[3] + cells[4]);
    assert!(cells[3] > 0 && cells[4] > 0, "both classes present: {text}");

    assert!(synth("b", "5").status.success());
    assert!(synth("c", "6").status.success());
    let (a, b, c) = (
        label_files(&dir.path().join("a")),
        label_files(&dir.path().join("b")),
        label_files(&dir.path().join("c")),
    );
    assert_eq!(a.len(), 40);
    assert_eq!(a, b, "the same seed gives byte-identical labels");
    assert_ne!(a, c, "another seed gives other scenes");
    assert_eq!(
        std::fs::read(dir.path().join("a/gaze.csv")).unwrap(),
        std::fs::read(dir.path().join("b/gaze.csv")).unwrap()
    );

    // never into an existing dataset; bad sizes named
    let again = synth("a", "5");
    assert_eq!(again.status.code(), Some(2));
    assert!(stderr(&again).contains("not empty"), "{}", stderr(&again));
    let bad = gazegate(
        &["dataset", "synth", "--out", "d", "--imgsz", "wide"],
        dir.path(),
    );
    assert!(
        stderr(&bad).contains("`wide` is not W,H"),
        "{}",
        stderr(&bad)
    );
}

#[test]
fn bench_finetune_refuses_a_bad_nominal_batch_soup_and_checkpoint_by_their_flags() {
    let dir = tempfile::tempdir().unwrap();
    let nbs = gazegate(&["bench", "finetune", "--finetune-nbs", "0"], dir.path());
    assert_eq!(nbs.status.code(), Some(2), "{}", stderr(&nbs));
    assert!(
        stderr(&nbs).contains("--finetune-nbs 0: must be 1 to 1024"),
        "{}",
        stderr(&nbs)
    );
    let soup = gazegate(&["bench", "finetune", "--finetune-soup", "0"], dir.path());
    assert_eq!(soup.status.code(), Some(2), "{}", stderr(&soup));
    assert!(
        stderr(&soup).contains("--finetune-soup 0: must be 1 to 16 seeds"),
        "{}",
        stderr(&soup)
    );
    let weights = gazegate(
        &[
            "bench",
            "finetune",
            "--finetune-weights",
            "nope.safetensors",
        ],
        dir.path(),
    );
    assert_eq!(weights.status.code(), Some(2), "{}", stderr(&weights));
    let said = stderr(&weights);
    assert!(
        said.contains("--finetune-weights nope.safetensors: no such file")
            && said.contains("yolov9t-gate"),
        "{said}"
    );
    // Nothing was generated before the refusal.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
