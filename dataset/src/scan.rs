//! One pass over a split: its images, their label files, and every problem found on the way.
//! `check`, `stats` and the loader all stand on it, so they agree on what a dataset holds.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::boxes::Label;
use crate::config::{DataConfig, Split};
use crate::error::Result;
use crate::labels::{LineFault, parse_labels};
use crate::layout::{image_files, is_image_path, label_dirs, label_path};

/// How bad a problem is: errors make `check` fail, warnings do not.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    /// Worth knowing; training proceeds the same way Ultralytics would (e.g. drops duplicates).
    Warning,
    /// The data is wrong; the image is left out of training.
    Error,
}

/// What is wrong.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "problem", rename_all = "snake_case")]
#[non_exhaustive]
pub enum ProblemKind {
    /// The image file cannot be used (unreadable, corrupt, truncated, tiny).
    Image {
        /// The decoder's reason.
        reason: String,
    },
    /// The label file exists but cannot be read as text.
    UnreadableLabel {
        /// The reason.
        reason: String,
    },
    /// A label line is wrong.
    Label {
        /// Why.
        #[serde(flatten)]
        fault: LineFault,
    },
    /// A label file with no image beside it.
    LabelWithoutImage,
    /// Frames of one recording in both train and val (they are near-duplicates: the validation
    /// scores would flatter the model; `dataset split --by recording` keeps them apart).
    RecordingOnBothSides {
        /// The recording's name (from the frame names).
        recording: String,
        /// Its frames in train.
        train: usize,
        /// Its frames in val.
        val: usize,
    },
    /// The val split holds no image: training would have nothing to validate on.
    NoValImages,
    /// The val split is the train split (a `dataset extract` folder before `dataset split`):
    /// validation would score the model on its own training images.
    ValIsTrain {
        /// The images in both.
        images: usize,
    },
}

/// One problem, located.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Problem {
    /// The file at fault.
    pub path: PathBuf,
    /// 1-based line, for label lines.
    pub line: Option<usize>,
    /// Error or warning.
    pub severity: Severity,
    /// What is wrong.
    #[serde(flatten)]
    pub kind: ProblemKind,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        let level = match self.severity {
            Severity::Error => "error",
            Severity::Warning => "warning",
        };
        match &self.kind {
            ProblemKind::Image { reason } => write!(f, ": {level}: {reason}"),
            ProblemKind::UnreadableLabel { reason } => {
                write!(f, ": {level}: unreadable label file: {reason}")
            }
            ProblemKind::Label { fault } => write!(f, ": {level}: {fault}"),
            ProblemKind::LabelWithoutImage => write!(f, ": {level}: label file without an image"),
            ProblemKind::RecordingOnBothSides {
                recording,
                train,
                val,
            } => write!(
                f,
                ": {level}: recording {recording} has {train} frames in train and {val} in val; neighbouring frames are near-duplicates, so split with `gazegate dataset split --by recording`"
            ),
            ProblemKind::NoValImages => write!(
                f,
                ": {level}: the val split has no images, so training has nothing to validate on; split the dataset with `gazegate dataset split` (or merge more sessions first)"
            ),
            ProblemKind::ValIsTrain { images } => write!(
                f,
                ": {level}: val and train are the same {images} images, so validation would score the model on its own training frames; split with `gazegate dataset split` and use its split.yaml"
            ),
        }
    }
}

/// One image and its labels.
#[derive(Debug, Clone)]
pub struct ImageRecord {
    /// The image file.
    pub image: PathBuf,
    /// Its label file (which may not exist).
    pub label_file: PathBuf,
    /// The good boxes.
    pub labels: Vec<Label>,
    /// Whether any label line was an error (the image is then not used for training).
    pub has_label_errors: bool,
}

impl ImageRecord {
    /// An image without boxes: no label file or an empty one.
    pub fn is_background(&self) -> bool {
        self.labels.is_empty() && !self.has_label_errors
    }
}

/// A split's images and the problems of its label files.
#[derive(Debug, Clone)]
pub struct SplitScan {
    /// Which split.
    pub split: Split,
    /// Every image, sorted by path.
    pub records: Vec<ImageRecord>,
    /// Problems with labels (image problems need decoding: see [`verify_images`]).
    pub problems: Vec<Problem>,
}

/// List a split's images and read their labels.
pub fn scan_split(config: &DataConfig, split: Split) -> Result<Option<SplitScan>> {
    let Some(sources) = config.split(split) else {
        return Ok(None);
    };
    let images = image_files(sources)?;
    let nc = config.nc();
    let parsed: Vec<(ImageRecord, Vec<Problem>)> = images
        .par_iter()
        .map(|image| {
            let label_file = label_path(image);
            let mut problems = Vec::new();
            let mut labels = Vec::new();
            let mut has_label_errors = false;
            match gazegate_report::bounded::read(
                &label_file,
                gazegate_report::bounded::FileBound::SMALL,
            ) {
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => {
                    has_label_errors = true;
                    problems.push(unreadable(&label_file, e.to_string()));
                }
                Ok(bytes) => match String::from_utf8(bytes) {
                    Err(_) => {
                        has_label_errors = true;
                        problems.push(unreadable(&label_file, "not UTF-8 text".into()));
                    }
                    Ok(text) => {
                        let p = parse_labels(&text, nc);
                        for (line, fault) in p.faults.iter().cloned() {
                            let severity = match fault {
                                LineFault::Duplicate { .. } => Severity::Warning,
                                _ => Severity::Error,
                            };
                            has_label_errors |= severity == Severity::Error;
                            problems.push(Problem {
                                path: label_file.clone(),
                                line: Some(line),
                                severity,
                                kind: ProblemKind::Label { fault },
                            });
                        }
                        labels = p.boxes();
                    }
                },
            }
            (
                ImageRecord {
                    image: image.clone(),
                    label_file,
                    labels,
                    has_label_errors,
                },
                problems,
            )
        })
        .collect();

    let mut records = Vec::with_capacity(parsed.len());
    let mut problems = Vec::new();
    for (record, p) in parsed {
        records.push(record);
        problems.extend(p);
    }
    problems.extend(orphan_labels(sources, &records));
    Ok(Some(SplitScan {
        split,
        records,
        problems,
    }))
}

fn unreadable(path: &Path, reason: String) -> Problem {
    Problem {
        path: path.to_path_buf(),
        line: None,
        severity: Severity::Error,
        kind: ProblemKind::UnreadableLabel { reason },
    }
}

/// Label files in the split's label folders that belong to no image.
fn orphan_labels(sources: &[PathBuf], records: &[ImageRecord]) -> Vec<Problem> {
    let known: BTreeSet<&Path> = records.iter().map(|r| r.label_file.as_path()).collect();
    let mut out = Vec::new();
    for dir in label_dirs(sources) {
        for entry in walkdir::WalkDir::new(&dir)
            .into_iter()
            .filter_map(|e| e.ok())
        {
            let path = entry.path();
            if entry.file_type().is_file()
                && path.extension().is_some_and(|e| e == "txt")
                && !known.contains(path)
                && !is_image_path(path)
            {
                out.push(Problem {
                    path: path.to_path_buf(),
                    line: None,
                    severity: Severity::Warning,
                    kind: ProblemKind::LabelWithoutImage,
                });
            }
        }
    }
    out.sort_by(|a, b| a.path.cmp(&b.path));
    out
}

/// Decode every image (in parallel) and report those that cannot be used.
pub fn verify_images(records: &[ImageRecord]) -> Vec<Problem> {
    records
        .par_iter()
        .filter_map(|r| match crate::imageio::load_rgb(&r.image) {
            Ok(_) => None,
            Err(e) => Some(Problem {
                path: r.image.clone(),
                line: None,
                severity: Severity::Error,
                kind: ProblemKind::Image {
                    reason: image_reason(&e),
                },
            }),
        })
        .collect()
}

/// The reason of an image error without the path prefix (the problem carries the path).
pub(crate) fn image_reason(e: &crate::Error) -> String {
    match e {
        crate::Error::Image { message, .. } => message.clone(),
        crate::Error::Io { source, .. } => source.to_string(),
        other => other.to_string(),
    }
}
