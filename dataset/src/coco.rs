//! COCO instances JSON -> YOLO layout (`gazegate dataset import-coco`).
//!
//! COCO boxes are `[x, y, w, h]` in pixels from the top-left corner; category ids are arbitrary
//! (COCO's own run 1..90 with gaps). Categories are sorted by id and numbered 0..n, and the mapping
//! is written to `category_map.json` so predictions can be translated back. Crowd annotations are
//! skipped (as Ultralytics' converter does). Source images are copied, never moved or changed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::boxes::{Label, XyxyPx};
use crate::config::{MAX_CLASSES, Split};
use crate::error::{Error, Result, io};
use crate::labels::format_labels;

#[derive(Deserialize)]
struct CocoFile {
    images: Vec<CocoImage>,
    #[serde(default)]
    annotations: Vec<CocoAnnotation>,
    categories: Vec<CocoCategory>,
}

#[derive(Deserialize)]
struct CocoImage {
    id: u64,
    file_name: String,
    width: f64,
    height: f64,
}

#[derive(Deserialize)]
struct CocoAnnotation {
    image_id: u64,
    category_id: u64,
    bbox: [f64; 4],
    #[serde(default)]
    iscrowd: u8,
}

#[derive(Deserialize)]
struct CocoCategory {
    id: u64,
    name: String,
}

/// One row of `category_map.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CategoryMapping {
    /// The COCO category id.
    pub coco_id: u64,
    /// The YOLO class index it became.
    pub class: usize,
    /// Its name.
    pub name: String,
}

/// What an import did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CocoImport {
    /// The `data.yaml` written.
    pub data_yaml: PathBuf,
    /// Images copied.
    pub images: usize,
    /// Boxes written.
    pub boxes: usize,
    /// Crowd annotations left out.
    pub skipped_crowd: usize,
    /// Annotations left out because their box had no area inside the image.
    pub skipped_empty: usize,
    /// The id remapping.
    pub categories: Vec<CategoryMapping>,
}

/// Convert a COCO instances file whose `file_name`s are relative to `images_dir` into a YOLO
/// dataset at `out` (split `split`; the others point at the same images so the result trains).
/// `out` must not exist yet or be empty.
pub fn import_coco(json: &Path, images_dir: &Path, out: &Path, split: Split) -> Result<CocoImport> {
    // COCO 2017's largest annotation file is under 500 MB.
    let text = gazegate_report::bounded::read_to_string(
        json,
        gazegate_report::bounded::FileBound::of(2 << 30),
    )
    .map_err(io(json))?;
    let coco: CocoFile = serde_json::from_str(&text).map_err(|e| Error::Json {
        path: json.to_path_buf(),
        message: format!(
            "not a COCO instances file: {e} (line {}, column {})",
            e.line(),
            e.column()
        ),
    })?;

    let mut cats: Vec<&CocoCategory> = coco.categories.iter().collect();
    cats.sort_by_key(|c| c.id);
    let categories: Vec<CategoryMapping> = cats
        .iter()
        .enumerate()
        .map(|(class, c)| CategoryMapping {
            coco_id: c.id,
            class,
            name: c.name.clone(),
        })
        .collect();
    let class_of: BTreeMap<u64, usize> = categories.iter().map(|m| (m.coco_id, m.class)).collect();
    if class_of.len() != categories.len() {
        return Err(Error::Json {
            path: json.to_path_buf(),
            message: "two categories share one id".into(),
        });
    }
    if categories.is_empty() || categories.len() > MAX_CLASSES {
        let message = format!(
            "{} categories; a data set needs 1 to {MAX_CLASSES}",
            categories.len()
        );
        return Err(Error::Json {
            path: json.to_path_buf(),
            message,
        });
    }

    let mut per_image: BTreeMap<u64, Vec<Label>> = BTreeMap::new();
    let sizes = image_sizes(json, &coco.images)?;
    let sources = image_sources(json, images_dir, &coco.images)?;
    let (mut boxes, mut skipped_crowd, mut skipped_empty) = (0, 0, 0);
    for (n, a) in coco.annotations.iter().enumerate() {
        let bad = |message: String| Error::Json {
            path: json.to_path_buf(),
            message: format!("annotation {n}: {message}"),
        };
        if a.iscrowd != 0 {
            skipped_crowd += 1;
            continue;
        }
        let class = *class_of
            .get(&a.category_id)
            .ok_or_else(|| bad(format!("unknown category_id {}", a.category_id)))?;
        let &(w, h) = sizes
            .get(&a.image_id)
            .ok_or_else(|| bad(format!("unknown image_id {}", a.image_id)))?;
        let [x, y, bw, bh] = a.bbox;
        let px = XyxyPx {
            x1: x as f32,
            y1: y as f32,
            x2: (x + bw) as f32,
            y2: (y + bh) as f32,
        }
        .clip(w as f32, h as f32);
        let bbox = px.to_xywh_norm(w as f32, h as f32);
        // Below 1e-6 the label file's 6 decimals would write a zero-area box.
        if px.area() <= 0.0 || bbox.w < 1e-6 || bbox.h < 1e-6 {
            skipped_empty += 1;
            continue;
        }
        per_image
            .entry(a.image_id)
            .or_default()
            .push(Label { class, bbox });
        boxes += 1;
    }

    // Checked only now, so a file that does not convert leaves no folder behind.
    crate::ensure_empty_dir(out)?;
    let images_out = out.join("images").join(split.key());
    let labels_out = out.join("labels").join(split.key());
    for dir in [&images_out, &labels_out] {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    for (img, (src, flat)) in coco.images.iter().zip(&sources) {
        let dest = images_out.join(flat);
        std::fs::copy(src, &dest).map_err(io(src))?;
        let labels = per_image.get(&img.id).map(Vec::as_slice).unwrap_or(&[]);
        let label_file = labels_out.join(Path::new(&flat).with_extension("txt"));
        gazegate_report::write_atomic(&label_file, format_labels(labels)).map_err(Error::from)?;
    }

    let names: Vec<String> = categories.iter().map(|c| c.name.clone()).collect();
    let rel = format!("images/{}", split.key());
    let data_yaml = out.join("data.yaml");
    crate::write_data_yaml(&data_yaml, out, &rel, &rel, &names)?;
    let map = serde_json::to_string_pretty(&categories).expect("mappings serialize");
    gazegate_report::write_atomic(out.join("category_map.json"), map).map_err(Error::from)?;
    Ok(CocoImport {
        data_yaml,
        images: coco.images.len(),
        boxes,
        skipped_crowd,
        skipped_empty,
        categories,
    })
}

/// Each image's size, refused unless positive: a clip to a negative width would panic, and a
/// zero one would divide by zero.
fn image_sizes(json: &Path, images: &[CocoImage]) -> Result<BTreeMap<u64, (f64, f64)>> {
    let mut sizes = BTreeMap::new();
    for img in images {
        let (w, h) = (img.width, img.height);
        // At least a pixel; and f32 is what boxes are clipped in, past its range a size is
        // infinite.
        let usable = |v: f64| (1.0..=f32::MAX as f64).contains(&v);
        if !(usable(w) && usable(h)) {
            return Err(image_err(
                json,
                img,
                format!("size {w} x {h} is not a positive image size"),
            ));
        }
        if sizes.insert(img.id, (w, h)).is_some() {
            return Err(image_err(json, img, "another image has the same id".into()));
        }
    }
    Ok(sizes)
}

/// Each image's source file under `images_dir` and its flat name in the output, refusing a
/// `file_name` that leads outside `images_dir` and two images that would land on one file.
fn image_sources(
    json: &Path,
    images_dir: &Path,
    images: &[CocoImage],
) -> Result<Vec<(PathBuf, String)>> {
    let mut taken = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(images.len());
    for img in images {
        let src =
            gazegate_report::paths::join_inside(images_dir, &img.file_name).map_err(|reason| {
                Error::OutsideFolder {
                    file: json.to_path_buf(),
                    named: img.file_name.clone(),
                    folder: images_dir.to_path_buf(),
                    reason,
                }
            })?;
        // Keep sub-folders of file_name flat but unique.
        let flat = img.file_name.replace(['/', '\\'], "_");
        let label = Path::new(&flat).with_extension("txt");
        if !taken.insert(label.clone()) {
            return Err(image_err(
                json,
                img,
                format!("another image's label file is also `{}`", label.display()),
            ));
        }
        out.push((src, flat));
    }
    Ok(out)
}

fn image_err(json: &Path, img: &CocoImage, message: String) -> Error {
    Error::Json {
        path: json.to_path_buf(),
        message: format!("image {} (`{}`): {message}", img.id, img.file_name),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A COCO file of one 640x480 image `file_name` (whose bytes exist as `a.jpg`) with one box.
    fn import(images: &str) -> (tempfile::TempDir, Result<CocoImport>) {
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("src");
        std::fs::create_dir(&src).unwrap();
        std::fs::write(src.join("a.jpg"), b"jpeg bytes").unwrap();
        let json = dir.path().join("instances.json");
        let text = format!(
            r#"{{"images": {images}, "annotations": [{{"image_id": 1, "category_id": 7, "bbox": [10, 20, 30, 40]}}], "categories": [{{"id": 7, "name": "box"}}]}}"#
        );
        std::fs::write(&json, text).unwrap();
        let result = import_coco(&json, &src, &dir.path().join("out"), Split::Train);
        (dir, result)
    }

    #[test]
    fn a_valid_file_converts() {
        let (dir, done) =
            import(r#"[{"id": 1, "file_name": "a.jpg", "width": 640, "height": 480}]"#);
        let done = done.unwrap();
        assert_eq!((done.images, done.boxes), (1, 1));
        let label = std::fs::read_to_string(dir.path().join("out/labels/train/a.txt")).unwrap();
        assert_eq!(label, "0 0.039062 0.083333 0.046875 0.083333\n");
    }

    #[test]
    fn a_negative_or_zero_image_size_is_refused_not_a_panic() {
        // Regression: `"width": -1` made the box clip `clamp(0, -1)`, which panics.
        for (w, h) in [
            ("-1", "480"),
            ("640", "0"),
            ("640", "1e-300"),
            ("1e300", "480"),
        ] {
            let (dir, err) = import(&format!(
                r#"[{{"id": 1, "file_name": "a.jpg", "width": {w}, "height": {h}}}]"#
            ));
            let err = err.unwrap_err().to_string();
            assert!(
                err.contains("instances.json: image 1 (`a.jpg`): size")
                    && err.contains("not a positive image size"),
                "{err}"
            );
            assert!(
                !dir.path().join("out").exists(),
                "a refused file leaves no output folder"
            );
        }
    }

    #[test]
    fn a_file_name_outside_the_image_folder_is_refused() {
        for name in ["../instances.json", "/etc/passwd", "sub/../../x.jpg", ""] {
            let (dir, err) = import(&format!(
                r#"[{{"id": 1, "file_name": "{name}", "width": 640, "height": 480}}]"#
            ));
            let err = err.unwrap_err();
            assert!(matches!(err, Error::OutsideFolder { .. }), "{name}: {err}");
            let msg = err.to_string();
            assert!(
                msg.starts_with(&format!(
                    "{}: names `{name}`, which ",
                    dir.path().join("instances.json").display()
                )),
                "{msg}"
            );
            assert!(
                msg.ends_with(&dir.path().join("src").display().to_string()),
                "{msg}"
            );
            assert!(!dir.path().join("out").exists());
        }
    }

    #[test]
    fn two_images_written_to_one_file_are_refused() {
        let (_dir, err) = import(
            r#"[{"id": 1, "file_name": "a.jpg", "width": 640, "height": 480}, {"id": 2, "file_name": "a.png", "width": 640, "height": 480}]"#,
        );
        let err = err.unwrap_err().to_string();
        assert!(
            err.contains("image 2 (`a.png`): another image's label file is also `a.txt`"),
            "{err}"
        );
    }
}
