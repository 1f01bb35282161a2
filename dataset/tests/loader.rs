//! The loader on real image files: boxes stay on their objects through letterbox, affine, flip
//! and mosaic; batches are deterministic whatever the thread count; bad input is reported.

mod support;

use gazegate_dataset::{AugmentConfig, DataConfig, Loader, LoaderConfig, Mosaic, Sample, Split};
use support::{RED, clean_dataset};

fn loader(
    yaml: &std::path::Path,
    split: Split,
    augment: Option<AugmentConfig>,
    workers: usize,
    seed: u64,
) -> Loader {
    let data = DataConfig::load(yaml).unwrap();
    let config = LoaderConfig {
        imgsz: 128,
        batch_size: 4,
        seed,
        workers,
        prefetch: 2,
        augment,
        ..Default::default()
    };
    Loader::from_split(&data, split, config).unwrap().0
}

fn is_red(p: &image::Rgb<u8>) -> bool {
    p.0[0] > 150 && p.0[1] < 90 && p.0[2] < 90
}

/// Every labelled box is (almost) all red inside, and almost no red lies outside the boxes.
fn assert_boxes_cover_objects(sample: &Sample, what: &str) {
    let (w, h) = (sample.image.width() as f32, sample.image.height() as f32);
    let boxes: Vec<_> = sample
        .labels
        .iter()
        .map(|l| l.bbox.to_xyxy_px(w, h))
        .collect();
    for b in &boxes {
        // shrink by a pixel: bilinear resampling blends the edge pixels
        let (x1, y1, x2, y2) = (
            b.x1.ceil() as u32 + 1,
            b.y1.ceil() as u32 + 1,
            b.x2.floor() as u32 - 1,
            b.y2.floor() as u32 - 1,
        );
        if x2 <= x1 || y2 <= y1 {
            continue;
        }
        let total = ((x2 - x1) * (y2 - y1)) as f32;
        let red = (y1..y2)
            .flat_map(|y| (x1..x2).map(move |x| (x, y)))
            .filter(|&(x, y)| is_red(sample.image.get_pixel(x, y)))
            .count();
        assert!(
            red as f32 / total > 0.9,
            "{what}: box {b:?} is only {red}/{total} red"
        );
    }
    let outside = sample
        .image
        .enumerate_pixels()
        .filter(|(x, y, p)| {
            is_red(p) && !boxes.iter().any(|b| b.contains(*x as f32, *y as f32, 2.0))
        })
        .count();
    let all_red = sample.image.pixels().filter(|p| is_red(p)).count().max(1);
    assert!(
        outside * 50 < all_red.max(50),
        "{what}: {outside} of {all_red} red pixels have no box"
    );
}

fn no_colour_jitter() -> AugmentConfig {
    AugmentConfig {
        hsv_h: 0.0,
        hsv_s: 0.0,
        hsv_v: 0.0,
        ..Default::default()
    }
}

#[test]
fn grayscale_turns_that_share_of_the_samples_grey_and_zero_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 12);
    let grey = |p: f32| AugmentConfig {
        grayscale: p,
        ..no_colour_jitter()
    };
    let is_grey = |s: &Sample| s.image.pixels().all(|p| p[0] == p[1] && p[1] == p[2]);
    let (all, none, plain) = (
        loader(&yaml, Split::Train, Some(grey(1.0)), 1, 0),
        loader(&yaml, Split::Train, Some(grey(0.0)), 1, 0),
        loader(&yaml, Split::Train, Some(no_colour_jitter()), 1, 0),
    );
    for p in 0..all.len() {
        assert!(
            is_grey(&all.sample(0, p, Mosaic::Off).unwrap()),
            "sample {p}"
        );
        let (a, b) = (
            none.sample(0, p, Mosaic::Off).unwrap(),
            plain.sample(0, p, Mosaic::Off).unwrap(),
        );
        assert!(
            !is_grey(&a) && a.image == b.image,
            "sample {p}: 0 leaves it as it was"
        );
    }
}

#[test]
fn validation_samples_letterbox_boxes_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 6);
    let l = loader(&yaml, Split::Val, None, 1, 0);
    for p in 0..l.len() {
        let s = l.sample(0, p, Mosaic::On).unwrap();
        let lb = s
            .letterbox
            .expect("validation samples carry their letterbox");
        // direct computation: the label file's pixel box through scale + pad
        let record = l.records().iter().find(|r| r.image == s.source).unwrap();
        for (orig, got) in record.labels.iter().zip(&s.labels) {
            let expect = lb.forward(
                orig.bbox
                    .to_xyxy_px(lb.orig_width as f32, lb.orig_height as f32),
            );
            let got = got.bbox.to_xyxy_px(128.0, 128.0);
            for (e, g) in [
                (expect.x1, got.x1),
                (expect.y1, got.y1),
                (expect.x2, got.x2),
                (expect.y2, got.y2),
            ] {
                assert!((e - g).abs() < 0.05, "{expect:?} vs {got:?}");
            }
        }
        assert_boxes_cover_objects(&s, "letterbox");
    }
}

#[test]
fn augmented_boxes_stay_on_their_objects() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 12);
    let l = loader(&yaml, Split::Train, Some(no_colour_jitter()), 2, 3);
    let (mut mosaic_boxes, mut single_boxes) = (0, 0);
    for epoch in 0..3 {
        for p in 0..l.len() {
            let m = l.sample(epoch, p, Mosaic::On).unwrap();
            assert_boxes_cover_objects(&m, "mosaic");
            mosaic_boxes += m.labels.len();
            let s = l.sample(epoch, p, Mosaic::Off).unwrap();
            assert_boxes_cover_objects(&s, "affine + flip");
            single_boxes += s.labels.len();
        }
    }
    // 36 samples of 1.5 boxes each on average: a mosaic holds several images' boxes
    assert!(
        mosaic_boxes > 60 && single_boxes > 30,
        "{mosaic_boxes} mosaic / {single_boxes} single boxes"
    );
}

#[test]
fn a_flip_mirrors_the_labels_of_the_unflipped_sample() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 4);
    let base = AugmentConfig {
        scale: 0.0,
        translate: 0.0,
        mosaic: 0.0,
        ..no_colour_jitter()
    };
    let plain = loader(
        &yaml,
        Split::Train,
        Some(AugmentConfig {
            fliplr: 0.0,
            ..base.clone()
        }),
        1,
        9,
    );
    let flipped = loader(
        &yaml,
        Split::Train,
        Some(AugmentConfig {
            fliplr: 1.0,
            ..base
        }),
        1,
        9,
    );
    for p in 0..plain.len() {
        let a = plain.sample(0, p, Mosaic::Off).unwrap();
        let b = flipped.sample(0, p, Mosaic::Off).unwrap();
        assert_eq!(a.source, b.source);
        assert_eq!(a.labels.len(), b.labels.len());
        for (la, lb) in a.labels.iter().zip(&b.labels) {
            assert!(
                (la.bbox.cx - (1.0 - lb.bbox.cx)).abs() < 1e-5
                    && (la.bbox.cy - lb.bbox.cy).abs() < 1e-5
            );
            assert_eq!(la.class, lb.class);
        }
        assert_eq!(a.image.get_pixel(0, 64), b.image.get_pixel(127, 64));
    }
}

#[test]
fn labels_never_leave_the_unit_square_under_strong_augmentation() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 10);
    let strong = AugmentConfig {
        scale: 0.9,
        translate: 0.4,
        ..Default::default()
    };
    let l = loader(&yaml, Split::Train, Some(strong), 2, 1);
    let mut boxes = 0;
    for epoch in 0..4 {
        for batch in l.epoch(epoch, Mosaic::On) {
            let batch = batch.unwrap();
            for t in &batch.targets {
                boxes += 1;
                let [_, _, cx, cy, w, h] = *t;
                assert!(w > 0.0 && h > 0.0, "{t:?}");
                assert!(cx - w / 2.0 >= -1e-6 && cx + w / 2.0 <= 1.0 + 1e-6, "{t:?}");
                assert!(cy - h / 2.0 >= -1e-6 && cy + h / 2.0 <= 1.0 + 1e-6, "{t:?}");
            }
        }
    }
    assert!(boxes > 40, "augmentation kept {boxes} boxes");
}

#[test]
fn batches_are_identical_for_a_seed_whatever_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 10);
    let one = loader(&yaml, Split::Train, Some(AugmentConfig::default()), 1, 42);
    let two = loader(&yaml, Split::Train, Some(AugmentConfig::default()), 2, 42);
    let other = loader(&yaml, Split::Train, Some(AugmentConfig::default()), 2, 43);
    let a: Vec<_> = one.epoch(1, Mosaic::On).map(Result::unwrap).collect();
    let b: Vec<_> = two.epoch(1, Mosaic::On).map(Result::unwrap).collect();
    let c: Vec<_> = other.epoch(1, Mosaic::On).map(Result::unwrap).collect();
    assert_eq!(a.len(), 3, "10 images in batches of 4");
    assert_eq!(
        [a[0].shape, a[2].shape],
        [[4, 3, 128, 128], [2, 3, 128, 128]]
    );
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.images, y.images);
        assert_eq!(x.targets, y.targets);
        assert_eq!(x.sources, y.sources);
    }
    assert_ne!(a[0].images, c[0].images, "another seed gives other batches");
    // Resuming in the middle of an epoch gives the same remaining batches.
    let resumed: Vec<_> = two
        .epoch_from(1, 1, Mosaic::On)
        .map(Result::unwrap)
        .collect();
    assert_eq!(resumed.len(), 2);
    assert_eq!(resumed[0].images, a[1].images);
    // Every image of the epoch appears once.
    let mut seen: Vec<_> = a.iter().flat_map(|b| b.sources.clone()).collect();
    seen.sort();
    seen.dedup();
    assert_eq!(seen.len(), 10);
}

#[test]
fn images_come_out_as_rgb_in_unit_range_nchw() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 2);
    let l = loader(&yaml, Split::Val, None, 1, 0);
    let batch = l.batch(0, 0, Mosaic::Off).unwrap();
    let plane = 128 * 128;
    // centre pixel of the first sample: background blue or red object, never padding grey
    let idx = 64 * 128 + 64;
    let rgb = [
        batch.images[idx],
        batch.images[plane + idx],
        batch.images[2 * plane + idx],
    ];
    assert!(batch.images.iter().all(|v| (0.0..=1.0).contains(v)));
    let expect_bg = support::BACKGROUND.map(|c| c as f32 / 255.0);
    let expect_red = RED.map(|c| c as f32 / 255.0);
    let close = |e: [f32; 3]| (0..3).all(|c| (rgb[c] - e[c]).abs() < 0.02);
    assert!(close(expect_bg) || close(expect_red), "{rgb:?}");
    // the top rows of a 160x120 image letterboxed to 128 are padding
    assert!((batch.images[0] - 114.0 / 255.0).abs() < 1e-6);
}

#[test]
fn a_broken_image_is_reported_and_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 4);
    std::fs::write(
        dir.path().join("images/train/broken.jpg"),
        b"\xFF\xD8\xFF\xE0 not really",
    )
    .unwrap();
    let data = DataConfig::load(&yaml).unwrap();
    let (l, skipped) = Loader::from_split(
        &data,
        Split::Train,
        LoaderConfig {
            imgsz: 64,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(l.len(), 4);
    assert_eq!(skipped.len(), 1);
    assert!(
        skipped[0].to_string().contains("broken.jpg"),
        "{}",
        skipped[0]
    );
}

#[test]
fn a_split_without_usable_images_is_an_error_that_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = support::write_yaml(dir.path(), &["a"]);
    std::fs::create_dir_all(dir.path().join("images/train")).unwrap();
    std::fs::create_dir_all(dir.path().join("images/val")).unwrap();
    std::fs::write(dir.path().join("images/train/x.png"), b"garbage").unwrap();
    let data = DataConfig::load(&yaml).unwrap();
    let err = Loader::from_split(&data, Split::Train, LoaderConfig::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no usable images") && err.contains("train"),
        "{err}"
    );
}

#[test]
fn an_image_size_that_is_not_a_multiple_of_32_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let yaml = clean_dataset(dir.path(), 2);
    let data = DataConfig::load(&yaml).unwrap();
    let err = Loader::from_split(
        &data,
        Split::Train,
        LoaderConfig {
            imgsz: 100,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("imgsz: 100 is not a positive multiple of 32"),
        "{err}"
    );
}
