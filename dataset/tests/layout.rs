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

#[test]
fn a_label_file_or_data_yaml_linked_to_a_device_is_a_named_problem_not_an_endless_read() {
    // A label file linked to /dev/zero used to be read until the memory limit (2.1 GB).
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let img = support::scene(64, 48, &[[4, 4, 20, 20]]);
    support::add_image(root, "t", "t0", &img, None);
    support::add_image(root, "v", "v0", &img, None);
    std::os::unix::fs::symlink("/dev/zero", root.join("labels/t/t0.txt")).unwrap();
    std::fs::write(
        root.join("data.yaml"),
        "train: images/t\nval: images/v\nnames: [g, n]\n",
    )
    .unwrap();
    let data = DataConfig::load(root.join("data.yaml")).unwrap();
    let report = check_dataset(&data, ImageCheck::Skip).unwrap();
    let problems = format!("{:?}", report.problems);
    assert!(
        report.errors() == 1
            && problems.contains("t0.txt")
            && problems.contains("not a regular file"),
        "{problems}"
    );
    // data.yaml itself: 16 MiB at most, from its size before reading.
    let yaml = root.join("big.yaml");
    std::fs::File::create(&yaml)
        .unwrap()
        .set_len((16 << 20) + 1)
        .unwrap();
    let e = DataConfig::load(&yaml).unwrap_err().to_string();
    assert!(
        e.contains("big.yaml") && e.contains("more than the 16777216 bytes"),
        "{e}"
    );
}
