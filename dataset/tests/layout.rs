//! Split sources as Ultralytics accepts them: a folder, a list of folders, a `.txt` list of
//! image paths (relative lines taken from the list's folder).

mod support;

use gazegate_dataset::{DataConfig, ImageCheck, Split, check_dataset};

#[test]
fn splits_may_be_folder_lists_and_txt_image_lists() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let img = support::scene(64, 48, &[[4, 4, 20, 20]]);
    let line = support::label_line(1, [4, 4, 20, 20], 64, 48) + "\n";
    for (split, stem) in [
        ("a", "a0"),
        ("a", "a1"),
        ("b", "b0"),
        ("v", "v0"),
        ("v", "v1"),
        ("v", "v2"),
    ] {
        support::add_image(root, split, stem, &img, Some(&line));
    }
    // val as a list file: one relative, one absolute, one with ./ (blank lines ignored)
    let list = format!(
        "./images/v/v0.png\n\n{}\nimages/v/v2.png\n",
        root.join("images/v/v1.png").display()
    );
    std::fs::write(root.join("val.txt"), list).unwrap();
    std::fs::write(
        root.join("data.yaml"),
        "train: [images/a, images/b]\nval: val.txt\nnames: [g, n]\n",
    )
    .unwrap();
    let data = DataConfig::load(root.join("data.yaml")).unwrap();
    let report = check_dataset(&data, ImageCheck::Decode).unwrap();
    let counts: Vec<_> = report
        .splits
        .iter()
        .map(|s| (s.split, s.images, s.boxes_per_class.clone()))
        .collect();
    assert_eq!(
        counts,
        [(Split::Train, 3, vec![0, 3]), (Split::Val, 3, vec![0, 3])]
    );
    assert_eq!(report.errors(), 0, "{:?}", report.problems);
}

#[test]
fn a_missing_split_folder_is_named() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("data.yaml"),
        "train: images/train\nval: images/val\nnames: [g]\n",
    )
    .unwrap();
    let data = DataConfig::load(dir.path().join("data.yaml")).unwrap();
    let err = check_dataset(&data, ImageCheck::Skip)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("images/train") && err.contains("does not exist"),
        "{err}"
    );
}
