//! Datasets for the grasp detector (SPEC section 1).
//!
//! - [`DataConfig`] reads an Ultralytics / Roboflow `data.yaml` and resolves its splits into image
//!   and label paths exactly as Ultralytics does ([`image_files`], [`label_path`]).
//! - [`check_dataset`] lists every problem with `file:line: reason` and counts images and boxes per
//!   class and split (`check` decodes every image, `stats` does not).
//! - [`import_coco`] converts a COCO instances JSON into the YOLO layout; [`split_dataset`] splits
//!   by recording, [`merge_datasets`] merges datasets with class-name mapping.
//! - the synthetic scene generator lives in its own crate, `gazegate-synth`.
//! - [`Loader`] letterboxes, augments (HSV, flip, affine, mosaic) and batches images on worker
//!   threads, identically for identical seeds whatever the thread count.
//!
//! Box conventions live in type names: [`XywhNorm`] (YOLO labels) and [`XyxyPx`].
//!
//! ```no_run
//! use gazegate_dataset::{DataConfig, Loader, LoaderConfig, Mosaic, Split};
//! let data = DataConfig::load("data.yaml")?;
//! let (loader, skipped) = Loader::from_split(&data, Split::Train, LoaderConfig { imgsz: 320, ..Default::default() })?;
//! for batch in loader.epoch(0, Mosaic::On) {
//!     let batch = batch?; // batch.images: [N, 3, 320, 320], batch.targets: [i, class, cx, cy, w, h]
//! }
//! # Ok::<(), gazegate_dataset::Error>(())
//! ```
#![deny(missing_docs)]

mod boxes;
mod check;
mod coco;
mod config;
mod draw;
mod error;
mod imageio;
mod labels;
mod layout;
mod loader;
mod merge;
mod preview;
mod scan;
mod split;

use std::path::Path;

pub use boxes::{Label, XywhNorm, XyxyPx};
pub use check::{
    CheckReport, ImageCheck, SIZE_BIN_EDGES, SplitSummary, check_dataset, size_histogram_text,
    summary_table,
};
pub use coco::{CategoryMapping, CocoImport, import_coco};
pub use config::{DataConfig, MAX_CLASSES, Split};
pub use draw::{class_colour, draw_box, grid};
pub use error::{Error, Result, io as io_error};
pub use imageio::{decode_rgb, load_rgb};
pub use labels::{LineFault, ParsedLabels, format_labels, parse_labels};
pub use layout::{IMAGE_EXTENSIONS, image_files, is_image_path, label_path};
pub use loader::{
    AugmentConfig, Batch, Cache, EpochBatches, Letterbox, Loader, LoaderConfig, Mosaic, PAD_VALUE,
    Sample, Skipped, fit_size, letterbox_image, letterbox_planar, planar_into,
};
pub use merge::{MergeConfig, MergeOutcome, merge_datasets};
pub use preview::{annotate_sample, write_grid, write_preview};
pub use scan::{ImageRecord, Problem, ProblemKind, Severity, SplitScan, scan_split, verify_images};
pub use split::{
    FRAME_TIME_SEPARATOR, SPLIT_YAML, SplitBy, SplitConfig, SplitOutcome, recording_of,
    recordings_on_both_sides, split_dataset,
};

/// Class index of a carton held in one or two hands (`names[0]` of gazegate's datasets).
pub const CLASS_GRASPED: usize = 0;
/// Class index of every other carton (`names[1]`).
pub const CLASS_NOT_GRASPED: usize = 1;

/// Refuse to write into a folder that already holds something: a user's data is never
/// overwritten. A missing folder is created.
pub fn ensure_empty_dir(dir: &Path) -> Result<()> {
    if dir.exists() {
        let mut entries = std::fs::read_dir(dir).map_err(error::io(dir))?;
        if entries.next().is_some() {
            return Err(Error::Invalid {
                name: "output folder",
                message: format!(
                    "{} exists and is not empty; choose a new folder",
                    dir.display()
                ),
            });
        }
    }
    std::fs::create_dir_all(dir).map_err(error::io(dir))
}

/// Write a `data.yaml` (atomically) in the form Ultralytics writes: absolute `path`, split folders
/// relative to it, `nc` and `names` as a list.
pub fn write_data_yaml(
    dest: &Path,
    root: &Path,
    train: &str,
    val: &str,
    names: &[String],
) -> Result<()> {
    let text = data_yaml_text(dest, root, train, val, names)?;
    gazegate_report::write_atomic(dest, text).map_err(Error::from)
}

/// The text [`write_data_yaml`] writes to `dest`.
pub fn data_yaml_text(
    dest: &Path,
    root: &Path,
    train: &str,
    val: &str,
    names: &[String],
) -> Result<String> {
    #[derive(serde::Serialize)]
    struct DataYaml<'a> {
        path: String,
        train: &'a str,
        val: &'a str,
        nc: usize,
        names: &'a [String],
    }
    let root = std::path::absolute(root).map_err(error::io(root))?;
    let doc = DataYaml {
        path: root.display().to_string(),
        train,
        val,
        nc: names.len(),
        names,
    };
    serde_norway::to_string(&doc).map_err(|e| Error::Yaml {
        path: dest.to_path_buf(),
        message: e.to_string(),
    })
}
