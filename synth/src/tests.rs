//! Tests of the generator: determinism, label validity, class balance and the grasp cue.

use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use image::{GrayImage, Luma};
use imageproc::drawing::draw_polygon_mut;
use imageproc::point::Point;

use super::*;

/// Small frames keep each test to a second or two in a debug build.
fn small(images: usize, seed: u64) -> SynthConfig {
    SynthConfig {
        images,
        seed,
        width: 160,
        height: 120,
        val_fraction: 0.2,
        jpeg_quality: 90,
        randomize: None,
        randomize_share: 1.0,
        mix: SceneMix::Random,
        look: None,
    }
}

fn no_progress(_: usize) {}

/// Every file under `root`, relative path -> bytes.
fn tree(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for entry in walkdir::WalkDir::new(root) {
        let entry = entry.unwrap();
        if entry.file_type().is_file() {
            let rel = entry
                .path()
                .strip_prefix(root)
                .unwrap()
                .to_string_lossy()
                .into_owned();
            out.insert(rel, std::fs::read(entry.path()).unwrap());
        }
    }
    out
}

/// data.yaml names its own absolute folder; everything else must match byte for byte.
fn without_path_line(bytes: &[u8]) -> String {
    String::from_utf8(bytes.to_vec())
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with("path:"))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn a_randomize_share_restyles_that_share_of_the_images_and_leaves_the_rest_plain() {
    use super::randomize::Style;
    let dirs: Vec<_> = (0..3).map(|_| tempfile::tempdir().unwrap()).collect();
    let plain = small(12, 7);
    let wide = SynthConfig {
        randomize: Some(Style::Wide),
        ..plain.clone()
    };
    let half = SynthConfig {
        randomize_share: 0.5,
        ..wide.clone()
    };
    let out = |i: usize| dirs[i].path().join("out");
    for (i, c) in [&plain, &wide, &half].into_iter().enumerate() {
        synthesize(c, &out(i), &no_progress).unwrap();
    }
    let (p, w, h) = (tree(&out(0)), tree(&out(1)), tree(&out(2)));
    let jpgs = |t: &BTreeMap<String, Vec<u8>>| t.keys().filter(|n| n.ends_with(".jpg")).count();
    assert_eq!(jpgs(&h), 12);
    let (mut as_plain, mut as_wide) = (0, 0);
    for (name, bytes) in h.iter().filter(|(n, _)| n.ends_with(".jpg")) {
        as_plain += usize::from(bytes == &p[name]);
        as_wide += usize::from(bytes == &w[name]);
    }
    assert_eq!((as_plain, as_wide), (6, 6), "half restyled, half plain");
    let bad = SynthConfig {
        randomize_share: 0.0,
        ..wide
    };
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("randomize share"), "{err}");
}

#[test]
fn randomize_restyles_each_image_keeps_its_labels_in_frame_and_is_still_deterministic() {
    use super::randomize::Style;
    let dirs: Vec<_> = (0..4).map(|_| tempfile::tempdir().unwrap()).collect();
    let plain = small(12, 5);
    let styled = |style| SynthConfig {
        randomize: Some(style),
        ..plain.clone()
    };
    let out = |i: usize| dirs[i].path().join("out");
    synthesize(&plain, &out(0), &no_progress).unwrap();
    synthesize(&styled(Style::Wide), &out(1), &no_progress).unwrap();
    synthesize(&styled(Style::Wide), &out(2), &no_progress).unwrap();
    synthesize(&styled(Style::HeldOut), &out(3), &no_progress).unwrap();
    let (a, b, c, d) = (tree(&out(0)), tree(&out(1)), tree(&out(2)), tree(&out(3)));
    let (mut changed, mut quality, mut moved) = (0, std::collections::BTreeSet::new(), 0);
    for (name, bytes) in &a {
        if name.ends_with(".txt") && bytes != &b[name] {
            // Another camera height and a turn of the head move the boxes; they stay in frame.
            moved += 1;
            for line in std::str::from_utf8(&b[name]).unwrap().lines() {
                let v: Vec<f32> = line
                    .split(' ')
                    .skip(1)
                    .map(|x| x.parse().unwrap())
                    .collect();
                assert!(v.iter().all(|x| (0.0..=1.0).contains(x)), "{name}: {line}");
            }
        }
        if name.ends_with(".jpg") {
            changed += usize::from(bytes != &b[name] && b[name] != d[name]);
            let (pa, pb) = (
                image::load_from_memory(bytes).unwrap(),
                image::load_from_memory(&b[name]).unwrap(),
            );
            assert_eq!((pa.width(), pa.height()), (pb.width(), pb.height()));
            quality.insert(b[name].len() / 1000);
        }
    }
    assert!(moved > 0, "some frames' boxes moved");
    for (name, bytes) in &b {
        if name != "data.yaml" {
            assert!(
                bytes == &c[name],
                "{name}: the same seed restyles the same way"
            );
        }
    }
    assert_eq!(
        changed, 12,
        "every image is restyled, differently per style"
    );
    assert!(
        quality.len() > 3,
        "sizes vary with the drawn JPEG quality: {quality:?}"
    );
}

#[test]
fn a_head_turn_fills_the_frame_and_moves_the_centre_the_way_it_turns() {
    use super::randomize::HeadTurn;
    let (w, h) = (320, 240);
    assert!(HeadTurn::default().projection(w, h).is_none());
    let turn = |roll_deg, pitch_deg, yaw_deg| {
        HeadTurn {
            roll_deg,
            pitch_deg,
            yaw_deg,
        }
        .projection(w, h)
        .unwrap()
    };
    for p in [
        turn(8.0, 0.0, 0.0),
        turn(-8.0, 8.0, -8.0),
        turn(0.0, -8.0, 8.0),
    ] {
        // Every output corner comes from inside the source picture: no empty corners.
        let back = p.invert();
        for c in [(0.0, 0.0), (320.0, 0.0), (0.0, 240.0), (320.0, 240.0)] {
            let (x, y) = back * c;
            assert!(
                (-0.5..=320.5).contains(&x) && (-0.5..=240.5).contains(&y),
                "{c:?} <- {x},{y}"
            );
        }
    }
    // Looking up moves what was at the centre down the frame; looking right moves it left.
    let centre = (160.0, 120.0);
    let (_, y_up) = turn(0.0, 6.0, 0.0) * centre;
    let (x_right, _) = turn(0.0, 0.0, 6.0) * centre;
    assert!(y_up > 130.0, "{y_up}");
    assert!(x_right < 150.0, "{x_right}");
}

#[test]
fn the_same_seed_gives_byte_identical_output_on_one_thread_and_many() {
    let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    let config = small(24, 7);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let a = one
        .install(|| synthesize(&config, &dirs[0].path().join("out"), &no_progress))
        .unwrap();
    let b = synthesize(&config, &dirs[1].path().join("out"), &no_progress).unwrap();
    assert_eq!(a, b);
    let (ta, tb) = (
        tree(&dirs[0].path().join("out")),
        tree(&dirs[1].path().join("out")),
    );
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    // 24 images + 24 label files + gaze.csv + data.yaml.
    assert_eq!(ta.len(), 50);
    for (name, bytes) in &ta {
        if name == "data.yaml" {
            assert_eq!(without_path_line(bytes), without_path_line(&tb[name]));
        } else {
            assert!(bytes == &tb[name], "{name} differs between runs");
        }
    }
}

#[test]
fn a_different_seed_gives_different_scenes() {
    let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    synthesize(&small(6, 1), &dirs[0].path().join("o"), &no_progress).unwrap();
    synthesize(&small(6, 2), &dirs[1].path().join("o"), &no_progress).unwrap();
    let (ta, tb) = (
        tree(&dirs[0].path().join("o")),
        tree(&dirs[1].path().join("o")),
    );
    assert_ne!(ta["gaze.csv"], tb["gaze.csv"]);
    let differing = ta
        .iter()
        .filter(|(k, v)| k.ends_with(".jpg") && tb[*k] != **v)
        .count();
    assert_eq!(differing, 6);
}

/// Parse one label file the way a strict checker would; returns the classes.
fn parse_labels(name: &str, text: &str) -> Vec<usize> {
    let mut seen = HashSet::new();
    let mut classes = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let fields: Vec<&str> = line.split(' ').collect();
        assert_eq!(fields.len(), 5, "{name}:{}: {line}", i + 1);
        let class: usize = fields[0].parse().unwrap();
        assert!(class < 2, "{name}:{}: class {class}", i + 1);
        for f in &fields[1..] {
            assert_eq!(
                f.split('.').nth(1).map(str::len),
                Some(6),
                "{name}:{}: {f} not 6 decimals",
                i + 1
            );
        }
        let v: Vec<f64> = fields[1..].iter().map(|f| f.parse().unwrap()).collect();
        assert!(
            v.iter().all(|x| (0.0..=1.0).contains(x)),
            "{name}:{}: {line}",
            i + 1
        );
        assert!(v[2] > 0.0 && v[3] > 0.0, "{name}:{}: zero-area box", i + 1);
        // Corners inside the image, within the rounding of 6 decimals.
        let eps = 2e-6;
        assert!(
            v[0] - v[2] / 2.0 >= -eps && v[0] + v[2] / 2.0 <= 1.0 + eps,
            "{name}:{}: {line}",
            i + 1
        );
        assert!(
            v[1] - v[3] / 2.0 >= -eps && v[1] + v[3] / 2.0 <= 1.0 + eps,
            "{name}:{}: {line}",
            i + 1
        );
        assert!(
            seen.insert(fields[1..].join(" ")),
            "{name}:{}: duplicate box",
            i + 1
        );
        classes.push(class);
    }
    classes
}

#[test]
fn a_sixty_image_run_has_valid_labels_both_classes_and_one_gaze_row_per_image() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("synth");
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let last = std::sync::atomic::AtomicUsize::new(0);
    let progress = |n: usize| {
        calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let before = last.swap(n, std::sync::atomic::Ordering::SeqCst);
        assert!(n > before, "progress went from {before} to {n}");
    };
    let summary = synthesize(&small(60, 3), &out, &progress).unwrap();
    assert_eq!(calls.into_inner(), 60);
    assert_eq!((summary.train_images, summary.val_images), (48, 12));

    let files = tree(&out);
    let mut per_class = [0usize; 2];
    let mut backgrounds = 0;
    let mut lines_per_image = BTreeMap::new();
    for split in ["train", "val"] {
        let range = if split == "train" { 0..48 } else { 48..60 };
        for i in range {
            let image = format!("images/{split}/synth_{i:06}.jpg");
            assert!(files.contains_key(&image), "missing {image}");
            let decoded = image::load_from_memory(&files[&image]).unwrap();
            assert_eq!((decoded.width(), decoded.height()), (160, 120));
            let name = format!("labels/{split}/synth_{i:06}.txt");
            let classes = parse_labels(&name, std::str::from_utf8(&files[&name]).unwrap());
            backgrounds += usize::from(classes.is_empty());
            for c in &classes {
                per_class[*c] += 1;
            }
            lines_per_image.insert(image, classes.len());
        }
    }
    assert!(
        per_class[0] > 0 && per_class[1] > 0,
        "classes {per_class:?}"
    );
    assert_eq!(summary.boxes_per_class, per_class);
    assert_eq!(summary.background_images, backgrounds);

    let csv = std::str::from_utf8(&files["gaze.csv"]).unwrap();
    let mut rows = csv.lines();
    assert_eq!(rows.next(), Some("image,gx,gy,box"));
    let mut on_box = 0;
    let mut count = 0;
    for row in rows {
        count += 1;
        let f: Vec<&str> = row.split(',').collect();
        assert_eq!(f.len(), 4, "{row}");
        let lines = lines_per_image[f[0]];
        let (gx, gy): (f32, f32) = (f[1].parse().unwrap(), f[2].parse().unwrap());
        assert!(
            (0.0..=1.0).contains(&gx) && (0.0..=1.0).contains(&gy),
            "{row}"
        );
        if !f[3].is_empty() {
            let b: usize = f[3].parse().unwrap();
            assert!(b < lines, "{row}: box {b} of {lines}");
            on_box += 1;
        }
    }
    assert_eq!(count, 60);
    assert_eq!(summary.gaze_on_box, on_box);

    let yaml = std::str::from_utf8(&files["data.yaml"]).unwrap();
    assert!(
        yaml.contains(
            "\ntrain: images/train\nval: images/val\nnc: 2\nnames: [box-grasped, box-not-grasped]\n"
        ),
        "{yaml}"
    );
    assert!(
        yaml.contains(&format!(
            "path: {}",
            serde_json::to_string(&out.to_string_lossy()).unwrap()
        )),
        "{yaml}"
    );
    // Nothing left behind next to the output.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

fn mask_of(polys: &[Vec<Pt>], w: u32, h: u32) -> GrayImage {
    let mut m = GrayImage::new(w, h);
    for poly in polys {
        let mut pts: Vec<Point<i32>> = poly
            .iter()
            .map(|p| Point::new(p.x.round() as i32, p.y.round() as i32))
            .collect();
        pts.dedup();
        if pts.len() >= 3 && pts.first() != pts.last() {
            draw_polygon_mut(&mut m, &pts, Luma([255]));
        }
    }
    m
}

fn overlap_pixels(a: &GrayImage, b: &GrayImage) -> usize {
    a.pixels()
        .zip(b.pixels())
        .filter(|(p, q)| p[0] > 0 && q[0] > 0)
        .count()
}

#[test]
fn held_boxes_have_hand_pixels_on_them_and_resting_boxes_have_none() {
    let (w, h) = (200, 150);
    let (mut held, mut resting, mut reached) = (0, 0, 0);
    for i in 0..200 {
        let scene = Scene::random(&mut image_rng(11, i), w, h);
        for (ci, carton) in scene.cartons.iter().enumerate() {
            let outline = mask_of(&[carton.solid.silhouette()], w, h);
            let hands: Vec<&Hand> = scene.hands.iter().collect();
            match carton.grasp {
                Grasp::Held(_) => {
                    held += 1;
                    let holders: Vec<&&Hand> = hands
                        .iter()
                        .filter(|h| h.role == HandRole::Holding(ci))
                        .collect();
                    assert!(
                        !holders.is_empty(),
                        "scene {i}: held carton without a holding hand"
                    );
                    for hand in holders {
                        let palm_and_fingers: Vec<Vec<Pt>> = hand
                            .parts()
                            .into_iter()
                            .filter(|p| {
                                matches!(
                                    p.kind,
                                    HandPartKind::Palm | HandPartKind::Finger | HandPartKind::Thumb
                                )
                            })
                            .map(|p| p.shape)
                            .collect();
                        let on_box = overlap_pixels(&mask_of(&palm_and_fingers, w, h), &outline);
                        assert!(
                            on_box > 10,
                            "scene {i}: holding hand covers only {on_box} px of the box"
                        );
                    }
                }
                Grasp::Resting(_) => {
                    resting += 1;
                    reached += usize::from(hands.iter().any(|h| h.role == HandRole::Reaching(ci)));
                    let all_parts: Vec<Vec<Pt>> = hands
                        .iter()
                        .flat_map(|h| h.parts())
                        .map(|p| p.shape)
                        .collect();
                    let touching = overlap_pixels(&mask_of(&all_parts, w, h), &outline);
                    assert_eq!(touching, 0, "scene {i}: a hand touches resting carton {ci}");
                }
            }
        }
    }
    assert!(held > 40 && resting > 80, "held {held}, resting {resting}");
    // Hands near but not on boxes must be common, or "hand present" alone would give the class.
    assert!(
        reached * 10 > resting,
        "only {reached} of {resting} resting cartons have a hand reaching for them"
    );
}

#[test]
fn class_balance_backgrounds_kinds_and_gaze_follow_the_design() {
    let mut per_class = [0usize; 2];
    let (mut backgrounds, mut gaze_on_box, mut gaze_on_held, mut frames_with_held) = (0, 0, 0, 0);
    let mut kinds = HashSet::new();
    let n = 400;
    for i in 0..n {
        let scene = Scene::random(&mut image_rng(5, i), 320, 240);
        let labels = scene.labels();
        backgrounds += usize::from(labels.is_empty());
        for l in &labels {
            per_class[l.class] += 1;
        }
        for c in &scene.cartons {
            kinds.insert(format!("{:?}", c.kind));
        }
        let gb = scene.gaze_box();
        gaze_on_box += usize::from(gb.is_some());
        if let Some(held) = labels.iter().position(|l| l.class == CLASS_GRASPED) {
            frames_with_held += 1;
            gaze_on_held += usize::from(gb == Some(held));
        }
    }
    // Design targets (not measurements): about 1 grasped : 2 not grasped (the paper's 622 : 1360),
    // a few percent background frames, gaze on a box about 70% of the time.
    let ratio = per_class[1] as f64 / per_class[0] as f64;
    assert!(
        (1.5..3.0).contains(&ratio),
        "not-grasped / grasped = {ratio:.2} ({per_class:?})"
    );
    assert!(
        (4..=40).contains(&backgrounds),
        "{backgrounds} background frames of {n}"
    );
    let on_box = gaze_on_box as f64 / n as f64;
    assert!(
        (0.55..0.85).contains(&on_box),
        "gaze on a box in {on_box:.2} of frames"
    );
    assert!(
        gaze_on_held * 2 > frames_with_held,
        "gaze on the held box in {gaze_on_held} of {frames_with_held}"
    );
    assert_eq!(kinds.len(), BoxKind::ALL.len(), "kinds seen: {kinds:?}");
}

#[test]
fn a_non_empty_output_folder_is_refused_and_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let keep = dir.path().join("mine.txt");
    std::fs::write(&keep, "user data").unwrap();
    let err = synthesize(&small(2, 0), dir.path(), &no_progress).unwrap_err();
    assert!(
        matches!(
            err,
            Error::Invalid {
                name: "output folder",
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("not empty"), "{err}");
    assert_eq!(std::fs::read_to_string(&keep).unwrap(), "user data");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    // An existing empty folder is fine.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let summary = synthesize(&small(2, 0), &empty, &no_progress).unwrap();
    assert_eq!(summary.images, 2);
    assert!(empty.join("data.yaml").is_file());
}

#[test]
fn settings_out_of_range_are_rejected_by_name() {
    let cases: [(SynthConfig, &str); 6] = [
        (
            SynthConfig {
                images: 0,
                ..SynthConfig::default()
            },
            "images",
        ),
        (
            SynthConfig {
                width: 63,
                ..SynthConfig::default()
            },
            "image size",
        ),
        (
            SynthConfig {
                height: 20000,
                ..SynthConfig::default()
            },
            "image size",
        ),
        (
            SynthConfig {
                val_fraction: 1.0,
                ..SynthConfig::default()
            },
            "val fraction",
        ),
        (
            SynthConfig {
                val_fraction: f32::NAN,
                ..SynthConfig::default()
            },
            "val fraction",
        ),
        (
            SynthConfig {
                jpeg_quality: 0,
                ..SynthConfig::default()
            },
            "jpeg quality",
        ),
    ];
    for (config, expected) in cases {
        match config.validate() {
            Err(Error::Invalid { name, .. }) => assert_eq!(name, expected),
            other => panic!("{config:?}: {other:?}"),
        }
    }
    assert!(SynthConfig::default().validate().is_ok());
    assert_eq!(
        SynthConfig {
            images: 7,
            val_fraction: 0.2,
            ..SynthConfig::default()
        }
        .val_images(),
        1
    );
}

#[test]
fn large_cartons_with_hands_approaching_appear_unheld_so_size_does_not_give_the_class() {
    let (w, h) = (320, 240);
    let (mut large_held, mut large_reached) = (0, 0);
    for i in 0..400 {
        let scene = Scene::random(&mut image_rng(17, i), w, h);
        for (ci, c) in scene.cartons.iter().enumerate() {
            if c.solid.bbox().clip(w as f32, h as f32).width() < 0.25 * w as f32 {
                continue;
            }
            match c.grasp {
                Grasp::Held(_) => large_held += 1,
                Grasp::Resting(_) => {
                    large_reached +=
                        usize::from(scene.hands.iter().any(|h| h.role == HandRole::Reaching(ci)))
                }
            }
        }
    }
    // P_PRE_GRASP = 0.6 of the unheld frames show a close carton with hands approaching (seed
    // 17 gives 99 such against 233 held); demand at least one for every four held.
    assert!(
        large_reached * 4 > large_held,
        "{large_reached} large approached cartons vs {large_held} large held"
    );
}

#[test]
fn the_painted_held_carton_fills_its_label_box() {
    let (w, h) = (160u32, 120u32);
    let mut checked = 0;
    for i in 0..60 {
        let mut scene = Scene::random(&mut image_rng(23, i), w, h);
        let Some(held) = scene
            .cartons
            .iter()
            .position(|c| c.class() == CLASS_GRASPED)
        else {
            continue;
        };
        // Noise-free, sharp frames, so that only the carton differs between the two renders.
        scene.lighting.noise_sigma = 0.0;
        scene.lighting.motion_blur = None;
        scene.lighting.defocus = 0;
        let with = scene.render(&mut image_rng(0, 0));
        let label = scene.labels()[held].bbox.to_xyxy_px(w as f32, h as f32);
        let mut without_scene = scene.clone();
        without_scene.cartons.remove(held);
        let without = without_scene.render(&mut image_rng(0, 0));
        let changed: Vec<(u32, u32)> = with
            .enumerate_pixels()
            .filter(|(x, y, p)| *p != without.get_pixel(*x, *y))
            .map(|(x, y, _)| (x, y))
            .collect();
        assert!(
            !changed.is_empty(),
            "scene {i}: the held carton is not painted"
        );
        let xs = changed.iter().map(|c| c.0 as f32);
        let ys = changed.iter().map(|c| c.1 as f32);
        let painted = gazegate_dataset::XyxyPx {
            x1: xs.clone().fold(f32::INFINITY, f32::min),
            y1: ys.clone().fold(f32::INFINITY, f32::min),
            x2: xs.fold(0.0, f32::max) + 1.0,
            y2: ys.fold(0.0, f32::max) + 1.0,
        };
        // Painted pixels lie inside the label (1 px for rounding of polygon edges) ...
        let tol = 1.5;
        assert!(
            painted.x1 >= label.x1 - tol
                && painted.y1 >= label.y1 - tol
                && painted.x2 <= label.x2 + tol
                && painted.y2 <= label.y2 + tol,
            "scene {i}: painted {painted:?} outside label {label:?}"
        );
        // ... and reach its edges, except where hands cover it.
        assert!(
            painted.area() >= 0.8 * label.area(),
            "scene {i}: painted {painted:?} fills too little of label {label:?}"
        );
        checked += 1;
    }
    assert!(checked >= 20, "only {checked} scenes with a held carton");
}

#[test]
fn the_recording_mix_draws_the_phases_scenes_gaze_on_a_carton_within_reach_mostly() {
    let dir = tempfile::tempdir().unwrap();
    let config = SynthConfig {
        mix: SceneMix::Recording,
        ..small(40, 11)
    };
    let summary = synthesize(&config, dir.path(), &no_progress).unwrap();
    // Every phase but looking around (a tenth) and holding while looking away (a tenth) fixates
    // a carton; no background frame is ever drawn.
    assert_eq!(summary.background_images, 0);
    assert!(summary.gaze_on_box >= 24, "{summary:?}");
    // Held in 40% of the phases: far more grasped boxes than the random mix's third.
    let [grasped, not] = summary.boxes_per_class;
    assert!(grasped >= 8 && not >= 8, "{summary:?}");
    // Deterministic like the random mix, and different from it.
    let again = tempfile::tempdir().unwrap();
    synthesize(&config, again.path(), &no_progress).unwrap();
    let random = tempfile::tempdir().unwrap();
    synthesize(&small(40, 11), random.path(), &no_progress).unwrap();
    let (a, b, c) = (tree(dir.path()), tree(again.path()), tree(random.path()));
    assert_eq!(
        a.get("labels/train/synth_000003.txt"),
        b.get("labels/train/synth_000003.txt")
    );
    assert_ne!(
        a.iter()
            .filter(|(k, _)| k.ends_with(".jpg"))
            .collect::<Vec<_>>(),
        c.iter()
            .filter(|(k, _)| k.ends_with(".jpg"))
            .collect::<Vec<_>>()
    );
}

#[test]
fn a_test_look_changes_every_image_reproducibly_and_the_lens_moves_the_boxes() {
    use super::looks::TestLook;
    let dirs: Vec<_> = (0..4).map(|_| tempfile::tempdir().unwrap()).collect();
    let plain = small(8, 9);
    let look = |look| SynthConfig {
        look: Some(look),
        ..plain.clone()
    };
    let out = |i: usize| dirs[i].path().join("out");
    synthesize(&plain, &out(0), &no_progress).unwrap();
    synthesize(&look(TestLook::Workshop), &out(1), &no_progress).unwrap();
    synthesize(&look(TestLook::Lens), &out(2), &no_progress).unwrap();
    synthesize(&look(TestLook::Lens), &out(3), &no_progress).unwrap();
    let (p, w, l, l2) = (tree(&out(0)), tree(&out(1)), tree(&out(2)), tree(&out(3)));
    for (name, bytes) in &l {
        // data.yaml names its own folder.
        if name != "data.yaml" {
            assert!(
                bytes == &l2[name],
                "{name}: a seed gives the same files, look and all"
            );
        }
    }
    let (mut moved, mut boxes) = (0, 0);
    for (name, bytes) in &p {
        if name.ends_with(".jpg") {
            assert_ne!(bytes, &w[name], "{name}: the workshop dresses every scene");
            assert_ne!(bytes, &l[name], "{name}: the lens sees every frame");
        }
        if name.ends_with(".txt") {
            // The workshop keeps the scene's boxes; the lens bends them towards the centre.
            assert_eq!(bytes, &w[name], "{name}");
            boxes += bytes.iter().filter(|&&b| b == b'\n').count();
            moved += usize::from(bytes != &l[name]);
        }
    }
    assert!(boxes > 0 && moved > 0, "{moved} of the label files moved");
    let mixed = SynthConfig {
        randomize: Some(super::randomize::Style::Wide),
        ..look(TestLook::Lens)
    };
    let err = mixed.validate().unwrap_err().to_string();
    assert!(err.contains("lens") && err.contains("--randomize"), "{err}");
}

#[test]
fn a_lens_recording_bends_its_truth_and_gaze_with_the_picture() {
    use super::looks::TestLook;
    use super::recording::{RecordingConfig, record};
    let dir = tempfile::tempdir().unwrap();
    let mut c = RecordingConfig::pick_and_place(0.4, 0.8, 1.2, 0.2);
    (c.width, c.height, c.fps, c.gaze_loss) = (96, 72, 5.0, 0.0);
    record(&c, &dir.path().join("plain"), &|_| {}).unwrap();
    c.look = Some(TestLook::Lens);
    record(&c, &dir.path().join("lens"), &|_| {}).unwrap();
    let read =
        |rec: &str, file: &str| std::fs::read_to_string(dir.path().join(rec).join(file)).unwrap();
    assert_ne!(read("plain", "truth.csv"), read("lens", "truth.csv"));
    assert_ne!(read("plain", "gaze.csv"), read("lens", "gaze.csv"));
    assert_eq!(read("plain", "frames.csv"), read("lens", "frames.csv"));
}
