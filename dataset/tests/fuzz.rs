//! Fuzzing of the dataset parsers through the entry points the CLI uses (`parse_labels` inside
//! `dataset check` / `stats`, `DataConfig::load`, `import_coco`): arbitrary bytes and mutations of
//! valid files. Every outcome must be a value or an error naming the file; a panic fails the
//! property. `GAZEGATE_FUZZ_CASES=10000` for the long run (docs/hardening.md, "Hardening:
//! parsers").

use std::path::Path;

use gazegate_dataset::{
    DataConfig, ImageCheck, LineFault, MAX_CLASSES, ProblemKind, Split, check_dataset, import_coco,
    parse_labels,
};
use gazegate_fuzz::{mutated, mutated_json, noise};
use proptest::prelude::*;

const LABELS: &str =
    "0 0.5 0.5 0.2 0.3\n1 0.25 0.75 0.1 0.1\n\n1 0.1 0.2 0.5 0.2 0.5 0.6 0.1 0.6\n";

const YAML_LIST: &str = "path: .\ntrain: images/train\nval: [images/val, list.txt]\nnc: 2\nnames: [box-grasped, box-not-grasped]\n";
const YAML_MAP: &str = "train: ../train/images\nvalidation: images/val\ntest: images/test\nnames:\n  0: a\n  1: 'b c'\n";

fn coco_json() -> serde_json::Value {
    serde_json::json!({
        "images": [
            {"id": 1, "file_name": "a.jpg", "width": 640, "height": 480},
            {"id": 2, "file_name": "sub/b.jpg", "width": 320, "height": 240}
        ],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 3, "bbox": [10, 20, 100, 50], "iscrowd": 0},
            {"id": 2, "image_id": 2, "category_id": 5, "bbox": [0, 0, 320, 240]},
            {"id": 3, "image_id": 1, "category_id": 5, "bbox": [600, 400, 100, 100], "iscrowd": 1}
        ],
        "categories": [{"id": 3, "name": "box"}, {"id": 5, "name": "hand"}]
    })
}

/// Every non-blank line is a label or a fault, and every label is a real box of a real class.
fn labels_hold(text: &str, nc: usize) -> Result<(), TestCaseError> {
    let parsed = parse_labels(text, nc);
    let lines = text.lines().filter(|l| !l.trim().is_empty()).count();
    prop_assert_eq!(parsed.labels.len() + parsed.faults.len(), lines);
    for (_, l) in &parsed.labels {
        let b = l.bbox;
        prop_assert!(l.class < nc, "class {} of {nc}", l.class);
        prop_assert!(
            b.w > 0.0 && b.h > 0.0 && (0.0..=1.0).contains(&b.cx) && (0.0..=1.0).contains(&b.cy),
            "{b:?}"
        );
    }
    Ok(())
}

/// A parsed `data.yaml` has 1 to MAX_CLASSES classes and both required splits; a refused one
/// names the file.
fn yaml_holds(text: &str) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    let yaml = dir.path().join("data.yaml");
    match DataConfig::parse(text, &yaml) {
        Ok(c) => {
            prop_assert!((1..=MAX_CLASSES).contains(&c.nc()), "{} classes", c.nc());
            prop_assert!(c.split(Split::Train).is_some() && c.split(Split::Val).is_some());
        }
        Err(e) => prop_assert!(e.to_string().contains(&yaml.display().to_string()), "{e}"),
    }
    Ok(())
}

/// `dataset stats` on one image whose label file holds `bytes`: every problem is that file's,
/// and the boxes counted are the good lines.
fn label_file_holds(bytes: &[u8]) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    for sub in ["images/train", "labels/train", "images/val"] {
        std::fs::create_dir_all(root.join(sub)).unwrap();
    }
    std::fs::write(root.join("images/train/a.jpg"), b"not decoded by stats").unwrap();
    // A val image too: an empty val split is a warning of its own.
    std::fs::write(root.join("images/val/b.jpg"), b"not decoded by stats").unwrap();
    std::fs::write(root.join("labels/train/a.txt"), bytes).unwrap();
    std::fs::write(
        root.join("data.yaml"),
        "train: images/train\nval: images/val\nnames: [x, y]\n",
    )
    .unwrap();
    let report = check_dataset(
        &DataConfig::load(root.join("data.yaml")).unwrap(),
        ImageCheck::Skip,
    )
    .unwrap();
    for p in &report.problems {
        prop_assert_eq!(&p.path, &root.join("labels/train/a.txt"));
    }
    // A label file over its 16 MiB bound is a problem, read no further (issue 37).
    let over = bytes.len() as u64 > gazegate_report::bounded::FileBound::SMALL.bytes;
    prop_assert!(
        !over || report.errors() == 1,
        "an oversize label file is one problem"
    );
    let good = match std::str::from_utf8(bytes) {
        Ok(t) if !over => parse_labels(t, 2).labels.len(),
        _ => 0,
    };
    prop_assert_eq!(report.total().boxes, good);
    Ok(())
}

/// `import_coco` of `json` over two source images: a success writes a data set that loads and
/// checks without errors; a refusal names a file of the case; the sources are never changed.
fn coco_holds(json: &[u8]) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    let (src, out, path) = (
        dir.path().join("src"),
        dir.path().join("out"),
        dir.path().join("instances.json"),
    );
    std::fs::create_dir_all(src.join("sub")).unwrap();
    std::fs::write(src.join("a.jpg"), b"image a").unwrap();
    std::fs::write(src.join("sub/b.jpg"), b"image b").unwrap();
    std::fs::write(&path, json).unwrap();
    match import_coco(&path, &src, &out, Split::Train) {
        Ok(done) => {
            let data = DataConfig::load(&done.data_yaml).unwrap();
            prop_assert_eq!(data.nc(), done.categories.len());
            let report = check_dataset(&data, ImageCheck::Skip).unwrap();
            prop_assert_eq!(report.errors(), 0, "{:?}", report.problems);
            // A repeated COCO annotation is written as it is; check warns of it and counts it once.
            let repeats = report
                .problems
                .iter()
                .filter(|p| {
                    matches!(
                        &p.kind,
                        ProblemKind::Label {
                            fault: LineFault::Duplicate { .. }
                        }
                    )
                })
                .count();
            prop_assert_eq!(report.splits[0].boxes + repeats, done.boxes);
        }
        Err(e) => prop_assert!(
            e.to_string().contains(&dir.path().display().to_string()),
            "{e}"
        ),
    }
    prop_assert_eq!(std::fs::read(src.join("a.jpg")).unwrap(), b"image a");
    prop_assert_eq!(std::fs::read(src.join("sub/b.jpg")).unwrap(), b"image b");
    Ok(())
}

proptest! {
    #![proptest_config(gazegate_fuzz::config())]

    #[test]
    fn label_text_noise(bytes in noise(2048), nc in 0usize..4) {
        labels_hold(&String::from_utf8_lossy(&bytes), nc)?;
    }

    #[test]
    fn label_text_mutations(text in mutated(LABELS.to_string(), ' '), nc in 0usize..4) {
        labels_hold(&text, nc)?;
    }

    #[test]
    fn label_files_through_stats(bytes in prop_oneof![noise(1024), mutated(LABELS.to_string(), ' ').prop_map(String::into_bytes)]) {
        label_file_holds(&bytes)?;
    }

    #[test]
    fn data_yaml_noise(bytes in noise(1024)) {
        yaml_holds(&String::from_utf8_lossy(&bytes))?;
    }

    #[test]
    fn data_yaml_mutations(text in prop_oneof![mutated(YAML_LIST.to_string(), ' '), mutated(YAML_MAP.to_string(), ' ')]) {
        yaml_holds(&text)?;
    }

    #[test]
    fn coco_noise(bytes in noise(1024)) {
        coco_holds(&bytes)?;
    }

    #[test]
    fn coco_mutations(text in mutated_json(coco_json())) {
        coco_holds(text.as_bytes())?;
    }
}

#[test]
fn the_valid_inputs_pass_unmutated() {
    // The mutations start from inputs that parse: otherwise every case would stop at the first
    // check.
    assert_eq!(parse_labels(LABELS, 2).labels.len(), 3);
    for yaml in [YAML_LIST, YAML_MAP] {
        DataConfig::parse(yaml, Path::new("/d/data.yaml")).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    std::fs::create_dir_all(src.join("sub")).unwrap();
    std::fs::write(src.join("a.jpg"), b"a").unwrap();
    std::fs::write(src.join("sub/b.jpg"), b"b").unwrap();
    std::fs::write(dir.path().join("c.json"), coco_json().to_string()).unwrap();
    let done = import_coco(
        &dir.path().join("c.json"),
        &src,
        &dir.path().join("out"),
        Split::Val,
    )
    .unwrap();
    assert_eq!((done.images, done.boxes, done.skipped_crowd), (2, 2, 1));
}
