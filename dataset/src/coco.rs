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
use crate::config::Split;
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
    let text = std::fs::read_to_string(json).map_err(io(json))?;
    let coco: CocoFile = serde_json::from_str(&text).map_err(|e| Error::Json {
        path: json.to_path_buf(),
        message: format!("not a COCO instances file: {e} (line {}, column {})", e.line(), e.column()),
    })?;
    crate::ensure_empty_dir(out)?;

    let mut cats: Vec<&CocoCategory> = coco.categories.iter().collect();
    cats.sort_by_key(|c| c.id);
    let categories: Vec<CategoryMapping> = cats
        .iter()
        .enumerate()
        .map(|(class, c)| CategoryMapping { coco_id: c.id, class, name: c.name.clone() })
        .collect();
    let class_of: BTreeMap<u64, usize> = categories.iter().map(|m| (m.coco_id, m.class)).collect();
    if class_of.len() != categories.len() {
        return Err(Error::Json { path: json.to_path_buf(), message: "two categories share one id".into() });
    }

    let mut per_image: BTreeMap<u64, Vec<Label>> = BTreeMap::new();
    let sizes: BTreeMap<u64, (f64, f64)> = coco.images.iter().map(|i| (i.id, (i.width, i.height))).collect();
    let (mut boxes, mut skipped_crowd, mut skipped_empty) = (0, 0, 0);
    for (n, a) in coco.annotations.iter().enumerate() {
        let bad = |message: String| Error::Json { path: json.to_path_buf(), message: format!("annotation {n}: {message}") };
        if a.iscrowd != 0 {
            skipped_crowd += 1;
            continue;
        }
        let class = *class_of.get(&a.category_id).ok_or_else(|| bad(format!("unknown category_id {}", a.category_id)))?;
        let &(w, h) = sizes.get(&a.image_id).ok_or_else(|| bad(format!("unknown image_id {}", a.image_id)))?;
        let [x, y, bw, bh] = a.bbox;
        let px = XyxyPx { x1: x as f32, y1: y as f32, x2: (x + bw) as f32, y2: (y + bh) as f32 }.clip(w as f32, h as f32);
        if px.area() <= 0.0 {
            skipped_empty += 1;
            continue;
        }
        per_image.entry(a.image_id).or_default().push(Label { class, bbox: px.to_xywh_norm(w as f32, h as f32) });
        boxes += 1;
    }

    let images_out = out.join("images").join(split.key());
    let labels_out = out.join("labels").join(split.key());
    for dir in [&images_out, &labels_out] {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    for img in &coco.images {
        let src = images_dir.join(&img.file_name);
        // Keep sub-folders of file_name flat but unique.
        let flat = img.file_name.replace(['/', '\\'], "_");
        let dest = images_out.join(&flat);
        std::fs::copy(&src, &dest).map_err(io(&src))?;
        let labels = per_image.get(&img.id).map(Vec::as_slice).unwrap_or(&[]);
        let label_file = labels_out.join(Path::new(&flat).with_extension("txt"));
        gazegate_report::write_atomic(&label_file, format_labels(labels)).map_err(report_err)?;
    }

    let names: Vec<String> = categories.iter().map(|c| c.name.clone()).collect();
    let rel = format!("images/{}", split.key());
    let data_yaml = out.join("data.yaml");
    crate::write_data_yaml(&data_yaml, out, &rel, &rel, &names)?;
    let map = serde_json::to_string_pretty(&categories).expect("mappings serialize");
    gazegate_report::write_atomic(out.join("category_map.json"), map).map_err(report_err)?;
    Ok(CocoImport { data_yaml, images: coco.images.len(), boxes, skipped_crowd, skipped_empty, categories })
}

pub(crate) fn report_err(e: gazegate_report::Error) -> Error {
    match e {
        gazegate_report::Error::Io { path, source } => Error::Io { path, source },
        other => Error::Invalid { name: "output", message: other.to_string() },
    }
}
