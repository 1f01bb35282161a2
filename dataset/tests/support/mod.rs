//! Small real datasets built on disk for tests: JPEG/PNG images with one solid red object per
//! labelled box, so a test can check where the pixels of an object went.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};

/// The object colour.
pub const RED: [u8; 3] = [230, 20, 20];
/// The background colour (distinct from the 114 grey padding).
pub const BACKGROUND: [u8; 3] = [40, 90, 160];

/// An image of `w` x `h` with a red rectangle per pixel box `[x1, y1, x2, y2]`.
pub fn scene(w: u32, h: u32, boxes: &[[u32; 4]]) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        let inside = boxes
            .iter()
            .any(|b| x >= b[0] && x < b[2] && y >= b[1] && y < b[3]);
        Rgb(if inside { RED } else { BACKGROUND })
    })
}

/// The YOLO label line of a pixel box in a `w` x `h` image.
pub fn label_line(class: usize, b: [u32; 4], w: u32, h: u32) -> String {
    let (w, h) = (w as f32, h as f32);
    let (x1, y1, x2, y2) = (b[0] as f32, b[1] as f32, b[2] as f32, b[3] as f32);
    format!(
        "{class} {:.6} {:.6} {:.6} {:.6}",
        (x1 + x2) / 2.0 / w,
        (y1 + y2) / 2.0 / h,
        (x2 - x1) / w,
        (y2 - y1) / h
    )
}

/// Write `data.yaml` with the given names and `images/{train,val}` splits.
pub fn write_yaml(root: &Path, names: &[&str]) -> PathBuf {
    let yaml = root.join("data.yaml");
    let names = names
        .iter()
        .map(|n| format!("'{n}'"))
        .collect::<Vec<_>>()
        .join(", ");
    std::fs::write(
        &yaml,
        format!(
            "path: {}\ntrain: images/train\nval: images/val\nnames: [{names}]\n",
            root.display()
        ),
    )
    .unwrap();
    yaml
}

/// Save an image (PNG keeps colours exact) and its label file under `root/{images,labels}/split`.
pub fn add_image(
    root: &Path,
    split: &str,
    stem: &str,
    img: &RgbImage,
    labels: Option<&str>,
) -> PathBuf {
    let images = root.join("images").join(split);
    let label_dir = root.join("labels").join(split);
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(&label_dir).unwrap();
    let path = images.join(format!("{stem}.png"));
    img.save(&path).unwrap();
    if let Some(text) = labels {
        std::fs::write(label_dir.join(format!("{stem}.txt")), text).unwrap();
    }
    path
}

/// A clean dataset: `n` train and `n / 2 + 1` val images of 160x120 (and some 96x128), each with
/// one or two red boxes of class 0 or 1 at varied places.
pub fn clean_dataset(root: &Path, n: usize) -> PathBuf {
    let yaml = write_yaml(root, &["box-grasped", "box-not-grasped"]);
    for (split, count) in [("train", n), ("val", n / 2 + 1)] {
        for i in 0..count {
            let (w, h) = if i % 3 == 2 { (96, 128) } else { (160, 120) };
            let x = 8 + (i as u32 * 13) % (w - 48);
            let y = 6 + (i as u32 * 7) % (h - 40);
            let mut boxes = vec![[x, y, x + 30, y + 24]];
            if i % 2 == 0 {
                boxes.push([w - 26, h - 30, w - 6, h - 6]);
            }
            let text: Vec<String> = boxes
                .iter()
                .enumerate()
                .map(|(k, b)| label_line((i + k) % 2, *b, w, h))
                .collect();
            add_image(
                root,
                split,
                &format!("{split}_{i:03}"),
                &scene(w, h, &boxes),
                Some(&(text.join("\n") + "\n")),
            );
        }
    }
    yaml
}
