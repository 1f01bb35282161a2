//! `gazegate dataset check` and `gazegate dataset stats`: what a dataset holds and what is wrong
//! with it. Nothing here writes to the dataset.

use crate::config::{DataConfig, Split};
use crate::error::Result;
use crate::scan::{Problem, ProblemKind, Severity, SplitScan, scan_split, verify_images};
use crate::split::recordings_on_both_sides;

/// Counts for one split.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SplitSummary {
    /// Which split.
    pub split: Split,
    /// Image files found.
    pub images: usize,
    /// Images usable for training (decodable, no label errors).
    pub usable_images: usize,
    /// Images without boxes (no label file or an empty one).
    pub background_images: usize,
    /// Boxes, total.
    pub boxes: usize,
    /// Boxes per class, index = class id.
    pub boxes_per_class: Vec<usize>,
    /// Box sizes: counts per bin of sqrt(w * h) (normalised), edges in [`SIZE_BIN_EDGES`].
    pub size_histogram: Vec<usize>,
}

impl SplitSummary {
    fn empty(split: Split, nc: usize) -> Self {
        Self {
            split,
            images: 0,
            usable_images: 0,
            background_images: 0,
            boxes: 0,
            boxes_per_class: vec![0; nc],
            size_histogram: vec![0; SIZE_BIN_EDGES.len() - 1],
        }
    }
}

/// Edges of the box-size histogram bins, as sqrt of the normalised box area.
pub const SIZE_BIN_EDGES: [f32; 9] = [0.0, 0.02, 0.04, 0.08, 0.16, 0.32, 0.5, 0.75, 1.0001];

/// The outcome of `check`: per-split counts and every problem.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CheckReport {
    /// Class names.
    pub names: Vec<String>,
    /// Per split.
    pub splits: Vec<SplitSummary>,
    /// Every problem, errors and warnings, sorted by file and line.
    pub problems: Vec<Problem>,
}

impl CheckReport {
    /// Number of problems that are errors.
    pub fn errors(&self) -> usize {
        self.problems
            .iter()
            .filter(|p| p.severity == Severity::Error)
            .count()
    }

    /// Number of problems that are warnings.
    pub fn warnings(&self) -> usize {
        self.problems
            .iter()
            .filter(|p| p.severity == Severity::Warning)
            .count()
    }

    /// All splits added up.
    pub fn total(&self) -> SplitSummary {
        let nc = self.names.len();
        let mut t = SplitSummary::empty(Split::Train, nc);
        for s in &self.splits {
            t.images += s.images;
            t.usable_images += s.usable_images;
            t.background_images += s.background_images;
            t.boxes += s.boxes;
            t.boxes_per_class
                .iter_mut()
                .zip(&s.boxes_per_class)
                .for_each(|(a, b)| *a += b);
            t.size_histogram
                .iter_mut()
                .zip(&s.size_histogram)
                .for_each(|(a, b)| *a += b);
        }
        t
    }
}

/// How thoroughly to look at images.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageCheck {
    /// Decode every image (what `check` does).
    Decode,
    /// Trust the image files (what `stats` does: fast).
    Skip,
}

/// A val split that cannot grade the model: empty, or the train split itself (`sides`: the
/// images of train and val).
fn val_split_problem(
    config: &DataConfig,
    sides: &[Vec<std::path::PathBuf>; 2],
) -> Option<ProblemKind> {
    let [train, val] = sides;
    if config.split(Split::Val).is_none() || val.is_empty() {
        return Some(ProblemKind::NoValImages);
    }
    let mut t = train.clone();
    let mut v = val.clone();
    t.sort();
    v.sort();
    (t == v).then_some(ProblemKind::ValIsTrain { images: v.len() })
}

/// Scan every split of a dataset, optionally decoding every image.
pub fn check_dataset(config: &DataConfig, images: ImageCheck) -> Result<CheckReport> {
    let mut splits = Vec::new();
    let mut problems = Vec::new();
    let mut sides: [Vec<std::path::PathBuf>; 2] = Default::default();
    for split in Split::ALL {
        let Some(scan) = scan_split(config, split)? else {
            continue;
        };
        let side = match split {
            Split::Train => Some(0),
            Split::Val => Some(1),
            _ => None,
        };
        if let Some(side) = side {
            sides[side].extend(scan.records.iter().map(|r| r.image.clone()));
        }
        let image_problems = match images {
            ImageCheck::Decode => verify_images(&scan.records),
            ImageCheck::Skip => Vec::new(),
        };
        splits.push(summarize(&scan, &image_problems, config.nc()));
        problems.extend(scan.problems);
        problems.extend(image_problems);
    }
    if let Some(kind) = val_split_problem(config, &sides) {
        problems.push(Problem {
            path: config.yaml.clone(),
            line: None,
            severity: Severity::Warning,
            kind,
        });
    }
    for (recording, train, val) in recordings_on_both_sides(&sides[0], &sides[1]) {
        problems.push(Problem {
            path: config.yaml.clone(),
            line: None,
            severity: Severity::Warning,
            kind: ProblemKind::RecordingOnBothSides {
                recording,
                train,
                val,
            },
        });
    }
    problems.sort_by(|a, b| (&a.path, a.line).cmp(&(&b.path, b.line)));
    problems.dedup();
    Ok(CheckReport {
        names: config.names.clone(),
        splits,
        problems,
    })
}

fn summarize(scan: &SplitScan, image_problems: &[Problem], nc: usize) -> SplitSummary {
    let bad_images: std::collections::BTreeSet<_> =
        image_problems.iter().map(|p| p.path.as_path()).collect();
    let mut s = SplitSummary {
        images: scan.records.len(),
        ..SplitSummary::empty(scan.split, nc)
    };
    for r in &scan.records {
        if !r.has_label_errors && !bad_images.contains(r.image.as_path()) {
            s.usable_images += 1;
        }
        if r.is_background() {
            s.background_images += 1;
        }
        for l in &r.labels {
            s.boxes += 1;
            s.boxes_per_class[l.class] += 1;
            let size = (l.bbox.w * l.bbox.h).sqrt();
            let bin = SIZE_BIN_EDGES
                .windows(2)
                .position(|e| size >= e[0] && size < e[1])
                .unwrap_or(SIZE_BIN_EDGES.len() - 2);
            s.size_histogram[bin] += 1;
        }
    }
    s
}

/// A text table of the per-class, per-split counts (the paper's summary: images, boxes, grasped,
/// not grasped).
pub fn summary_table(report: &CheckReport) -> String {
    let mut rows: Vec<(String, SplitSummary)> = report
        .splits
        .iter()
        .map(|s| (s.split.to_string(), s.clone()))
        .collect();
    rows.push(("all".into(), report.total()));
    let mut header = vec![
        "split".to_string(),
        "images".into(),
        "background".into(),
        "boxes".into(),
    ];
    header.extend(report.names.iter().cloned());
    let body: Vec<Vec<String>> = rows
        .iter()
        .map(|(name, s)| {
            let mut r = vec![
                name.clone(),
                s.images.to_string(),
                s.background_images.to_string(),
                s.boxes.to_string(),
            ];
            r.extend(s.boxes_per_class.iter().map(|n| n.to_string()));
            r
        })
        .collect();
    text_table(&header, &body)
}

/// A text histogram of box sizes over all splits.
pub fn size_histogram_text(report: &CheckReport) -> String {
    let total = report.total();
    let max = total
        .size_histogram
        .iter()
        .copied()
        .max()
        .unwrap_or(0)
        .max(1);
    let mut out = String::from("box size sqrt(w*h), normalised\n");
    for (i, n) in total.size_histogram.iter().enumerate() {
        let bar = "#".repeat((n * 40).div_ceil(max));
        let hi = SIZE_BIN_EDGES[i + 1].min(1.0);
        out.push_str(&format!(
            "  {:.2}-{:.2} {:>7} {bar}\n",
            SIZE_BIN_EDGES[i], hi, n
        ));
    }
    out
}

/// Left-aligned first column, right-aligned numbers.
fn text_table(header: &[String], rows: &[Vec<String>]) -> String {
    let cols = header.len();
    let widths: Vec<usize> = (0..cols)
        .map(|c| {
            rows.iter()
                .map(|r| r[c].len())
                .chain([header[c].len()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |cells: &[String]| {
        let mut s = String::new();
        for (c, cell) in cells.iter().enumerate() {
            if c == 0 {
                s.push_str(&format!("{:<w$}", cell, w = widths[c]));
            } else {
                s.push_str(&format!("  {:>w$}", cell, w = widths[c]));
            }
        }
        s.push('\n');
        s
    };
    let mut out = line(header);
    for r in rows {
        out.push_str(&line(r));
    }
    out
}
