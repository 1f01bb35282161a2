//! `extract` writes its folder whole or not at all: a recording whose frames stop decoding
//! part-way leaves no `images/` behind, so the same command runs again once the recording is
//! mended.

use std::path::Path;

use gazegate_recording::extract::{ExtractOptions, extract};

/// A `dataset synth`-layout recording of `n` frames (one a broken JPEG when `broken` is given).
fn synth_folder(dir: &Path, n: usize, broken: Option<usize>) {
    std::fs::create_dir_all(dir.join("images")).unwrap();
    let mut csv = String::from("image,gx,gy,box\n");
    for i in 0..n {
        let file = format!("images/f{i:03}.jpg");
        let img = image::RgbImage::from_pixel(32, 24, image::Rgb([(i * 20) as u8, 90, 40]));
        let mut bytes = gazegate_recording::encode_jpeg(&img, 90).unwrap();
        if broken == Some(i) {
            bytes.truncate(40);
        }
        std::fs::write(dir.join(&file), bytes).unwrap();
        csv.push_str(&format!("{file},0.5,0.5,\n"));
    }
    std::fs::write(dir.join("gaze.csv"), csv).unwrap();
}

#[test]
fn a_failed_extract_leaves_nothing_and_the_rerun_succeeds() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("session");
    synth_folder(&rec, 8, Some(5));
    let out = dir.path().join("ds");
    let options = ExtractOptions {
        every_s: 0.0,
        ..ExtractOptions::default()
    };
    let recording = gazegate_recording::open(&rec).unwrap();
    let err = extract(&recording, &out, &options, &|_| {}).unwrap_err();
    assert!(err.to_string().contains("f005.jpg"), "{err}");
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, ["session"], "no output and no hidden folder left");

    // An empty folder given as --out works the same, and is left empty on failure.
    std::fs::create_dir(&out).unwrap();
    assert!(extract(&recording, &out, &options, &|_| {}).is_err());
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0);

    synth_folder(&rec, 8, None);
    let recording = gazegate_recording::open(&rec).unwrap();
    let done = extract(&recording, &out, &options, &|_| {}).unwrap();
    assert_eq!(done.extracted, 8);
    assert_eq!(std::fs::read_dir(out.join("images")).unwrap().count(), 8);
    assert!(
        done.images
            .iter()
            .all(|p| p.starts_with(&out) && p.is_file())
    );
    assert!(out.join("gaze.csv").is_file() && out.join("labels").is_dir());
    let again = extract(&recording, &out, &options, &|_| {}).unwrap_err();
    assert!(again.to_string().contains("not an empty folder"), "{again}");
}
