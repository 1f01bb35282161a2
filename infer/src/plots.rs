//! The evaluation plots, drawn like Ultralytics' (`utils/metrics.py`: `plot_pr_curve`,
//! `plot_mc_curve`, `ConfusionMatrix.plot`) and written as PNG through
//! [`gazegate_report::render_png`] (atomic, embedded font).

use std::path::{Path, PathBuf};

use gazegate_report::plotters::prelude::*;
use gazegate_report::plotters::style::text_anchor::{HPos, Pos, VPos};
use gazegate_report::{FONT_FAMILY, render_png};

use crate::Error;
use crate::metrics::{ClassCurve, MetricsReport};

/// Per-class line colours (matplotlib's tab10, the look of Ultralytics' plots).
const COLOURS: [RGBColor; 10] = gazegate_report::chart::TAB10;

/// The thick "all classes" line.
const MEAN_COLOUR: RGBColor = RGBColor(0, 0, 255);

/// Above this many classes the per-class lines are grey and unlabelled (Ultralytics: 21).
const MAX_LEGEND_CLASSES: usize = 20;

/// Which curve over confidence to draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfidenceCurve {
    /// F1 over confidence.
    F1,
    /// Precision over confidence.
    Precision,
    /// Recall over confidence.
    Recall,
}

impl ConfidenceCurve {
    fn label(self) -> &'static str {
        match self {
            Self::F1 => "F1",
            Self::Precision => "Precision",
            Self::Recall => "Recall",
        }
    }
}

/// Counts or per-true-class fractions in the confusion matrix plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfusionScale {
    /// Raw counts.
    Counts,
    /// Each true-class column divided by its sum.
    Normalized,
}

type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Every plot of a report into `dir`, under Ultralytics' file names; returns the files written.
pub fn write_plots(report: &MetricsReport, dir: &Path) -> Result<Vec<PathBuf>, Error> {
    let files = [
        ("PR_curve.png", Plot::Pr),
        ("F1_curve.png", Plot::Confidence(ConfidenceCurve::F1)),
        ("P_curve.png", Plot::Confidence(ConfidenceCurve::Precision)),
        ("R_curve.png", Plot::Confidence(ConfidenceCurve::Recall)),
        (
            "confusion_matrix.png",
            Plot::Confusion(ConfusionScale::Counts),
        ),
        (
            "confusion_matrix_normalized.png",
            Plot::Confusion(ConfusionScale::Normalized),
        ),
    ];
    let mut written = Vec::with_capacity(files.len());
    for (name, plot) in files {
        let dest = dir.join(name);
        match plot {
            Plot::Pr => plot_pr_curve(report, &dest)?,
            Plot::Confidence(c) => plot_confidence_curve(report, c, &dest)?,
            Plot::Confusion(s) => plot_confusion_matrix(report, s, &dest)?,
        }
        written.push(dest);
    }
    Ok(written)
}

enum Plot {
    Pr,
    Confidence(ConfidenceCurve),
    Confusion(ConfusionScale),
}

/// Per-class lines plus a thick mean line on the unit square.
fn line_plot(
    dest: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    grid: &[f64],
    classes: &[(String, &[f64])],
    mean: (String, &[f64]),
) -> Result<(), Error> {
    render_png(dest, 900, 600, |root| -> DrawResult {
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FONT_FAMILY, 20))
            .margin(16)
            .x_label_area_size(gazegate_report::chart::x_label_area(14))
            .y_label_area_size(gazegate_report::chart::y_label_area(14, 3))
            .build_cartesian_2d(0.0..1.0f64, 0.0..1.0f64)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style((FONT_FAMILY, 14))
            .draw()?;
        let labelled = classes.len() <= MAX_LEGEND_CLASSES;
        for (i, (name, values)) in classes.iter().enumerate() {
            let colour = if labelled {
                COLOURS[i % COLOURS.len()]
            } else {
                RGBColor(128, 128, 128)
            };
            let series = chart.draw_series(LineSeries::new(
                grid.iter().copied().zip(values.iter().copied()),
                colour.stroke_width(1),
            ))?;
            if labelled {
                series.label(name.as_str()).legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2))
                });
            }
        }
        chart
            .draw_series(LineSeries::new(
                grid.iter().copied().zip(mean.1.iter().copied()),
                MEAN_COLOUR.stroke_width(3),
            ))?
            .label(mean.0.as_str())
            .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], MEAN_COLOUR.stroke_width(3)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT_FAMILY, 14))
            .draw()?;
        Ok(())
    })?;
    Ok(())
}

fn named<'a>(
    report: &MetricsReport,
    curves: &'a [ClassCurve],
    label: impl Fn(usize) -> String,
) -> Vec<(String, &'a [f64])> {
    curves
        .iter()
        .enumerate()
        .map(|(i, c)| {
            (
                format!("{} {}", report.names[c.class], label(i)),
                c.values.as_slice(),
            )
        })
        .collect()
}

/// Precision over recall at IoU 0.5, per class (with its AP50) and averaged (with mAP50).
pub fn plot_pr_curve(report: &MetricsReport, dest: &Path) -> Result<(), Error> {
    let classes = named(report, &report.curves.precision_at_recall, |i| {
        format!("{:.3}", report.classes[i].ap50)
    });
    let mean = (
        format!("all classes {:.3} mAP@0.5", report.mean.map50),
        report.curves.mean_precision_at_recall.as_slice(),
    );
    line_plot(
        dest,
        "Precision-Recall Curve",
        "Recall",
        "Precision",
        &report.curves.grid,
        &classes,
        mean,
    )
}

/// A metric over confidence, per class and averaged; the mean line is the smoothed one for F1
/// (whose maximum picks the reported confidence) and the plain mean otherwise.
pub fn plot_confidence_curve(
    report: &MetricsReport,
    curve: ConfidenceCurve,
    dest: &Path,
) -> Result<(), Error> {
    let source = match curve {
        ConfidenceCurve::F1 => &report.curves.f1,
        ConfidenceCurve::Precision => &report.curves.precision,
        ConfidenceCurve::Recall => &report.curves.recall,
    };
    let mean: Vec<f64> = match curve {
        ConfidenceCurve::F1 => report.curves.mean_f1_smoothed.clone(),
        _ => {
            let n = source.len().max(1) as f64;
            (0..report.curves.grid.len())
                .map(|k| source.iter().map(|c| c.values[k]).sum::<f64>() / n)
                .collect()
        }
    };
    let k = (report.best_confidence * (report.curves.grid.len().saturating_sub(1)) as f64).round()
        as usize;
    let at_best = mean.get(k).copied().unwrap_or(0.0);
    let classes = named(report, source, |_| String::new());
    let label = format!("all classes {at_best:.2} at {:.3}", report.best_confidence);
    let title = format!("{}-Confidence Curve", curve.label());
    line_plot(
        dest,
        &title,
        "Confidence",
        curve.label(),
        &report.curves.grid,
        &classes,
        (label, &mean),
    )
}

/// matplotlib's "Blues" colour map, from white to dark blue, at `t` in [0, 1].
fn blues(t: f64) -> RGBColor {
    let (lo, hi) = ((247.0, 251.0, 255.0), (8.0, 48.0, 107.0));
    let t = t.clamp(0.0, 1.0);
    let mix = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    RGBColor(mix(lo.0, hi.0), mix(lo.1, hi.1), mix(lo.2, hi.2))
}

/// Where the confusion matrix plot puts things, in pixels: the matrix fills most of the canvas
/// (cells of up to 200 px), each axis title sits just outside its tick labels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConfusionLayout {
    /// Canvas width and height.
    pub canvas: (u32, u32),
    /// The matrix's top-left corner.
    pub origin: (i32, i32),
    /// One cell's side.
    pub cell: u32,
    /// Rows and columns (the classes and background).
    pub n: usize,
    /// Where the axis titles are centred: "True" below, "Predicted" left of the matrix.
    pub x_title: (i32, i32),
    /// See `x_title`.
    pub y_title: (i32, i32),
}

const CM_TITLE_PX: i32 = 22;
const CM_TICK_PX: u32 = 14;
const CM_AXIS_PX: i32 = 16;
const CM_GAP: i32 = 8;

impl ConfusionLayout {
    /// The layout for `labels` (the classes and "background").
    pub fn new(labels: &[String]) -> Self {
        let n = labels.len().max(1);
        let cell = (640 / n as u32).clamp(60, 200);
        // Tick labels at about 0.55 em per character of the 14 px font.
        let widest = labels.iter().map(|l| l.chars().count()).max().unwrap_or(4) as u32;
        let tick_w = (widest * CM_TICK_PX * 11 / 20) as i32;
        let left = 12 + CM_AXIS_PX + CM_GAP + tick_w + CM_GAP;
        let top = 14 + CM_TITLE_PX + 14;
        let side = (n as u32 * cell) as i32;
        let bottom = top + side;
        let x_title = (
            left + side / 2,
            bottom + CM_GAP + CM_TICK_PX as i32 + CM_GAP + 10,
        );
        let y_title = (12 + CM_AXIS_PX / 2, top + side / 2);
        Self {
            canvas: ((left + side + 20) as u32, (x_title.1 + 10 + 14) as u32),
            origin: (left, top),
            cell,
            n,
            x_title,
            y_title,
        }
    }

    /// The pixel rectangle of the cell at `row` (predicted class, top first) and `col` (true
    /// class).
    pub fn cell_rect(&self, row: usize, col: usize) -> [(i32, i32); 2] {
        let c = self.cell as i32;
        let (x, y) = (
            self.origin.0 + col as i32 * c,
            self.origin.1 + row as i32 * c,
        );
        [(x, y), (x + c, y + c)]
    }
}

/// The confusion matrix as a heat map (Ultralytics' layout): true class along x, predicted
/// class along y, the last row and column "background"; every cell carries its value, zeros
/// included.
pub fn plot_confusion_matrix(
    report: &MetricsReport,
    scale: ConfusionScale,
    dest: &Path,
) -> Result<(), Error> {
    let cm = &report.confusion;
    let values: Vec<Vec<f64>> = match scale {
        ConfusionScale::Counts => cm
            .counts
            .iter()
            .map(|r| r.iter().map(|&v| v as f64).collect())
            .collect(),
        ConfusionScale::Normalized => cm.normalized(),
    };
    let max = values.iter().flatten().copied().fold(0.0, f64::max);
    let top = match scale {
        ConfusionScale::Counts => max.max(1.0),
        ConfusionScale::Normalized => 1.0,
    };
    let labels: Vec<String> = report
        .names
        .iter()
        .cloned()
        .chain(std::iter::once("background".to_string()))
        .collect();
    let layout = ConfusionLayout::new(&labels);
    let title = match scale {
        ConfusionScale::Counts => "Confusion Matrix",
        ConfusionScale::Normalized => "Confusion Matrix Normalized",
    };
    let (w, h) = layout.canvas;
    render_png(dest, w, h, |root| -> DrawResult {
        root.fill(&WHITE)?;
        let centred = Pos::new(HPos::Center, VPos::Center);
        root.draw(&Text::new(
            title,
            (
                layout.origin.0 + (layout.n as u32 * layout.cell) as i32 / 2,
                14 + CM_TITLE_PX / 2,
            ),
            TextStyle::from((FONT_FAMILY, CM_TITLE_PX)).pos(centred),
        ))?;
        let cell_font = (FONT_FAMILY, (layout.cell as i32 / 6).clamp(11, 22));
        for (row, r) in values.iter().enumerate() {
            for (col, &v) in r.iter().enumerate() {
                let rect = layout.cell_rect(row, col);
                root.draw(&Rectangle::new(rect, blues(v / top).filled()))?;
                let text = match scale {
                    ConfusionScale::Counts => format!("{}", v as u64),
                    ConfusionScale::Normalized => format!("{v:.2}"),
                };
                let colour = if v / top > 0.45 { WHITE } else { BLACK };
                let mid = ((rect[0].0 + rect[1].0) / 2, (rect[0].1 + rect[1].1) / 2);
                root.draw(&Text::new(
                    text,
                    mid,
                    TextStyle::from(cell_font).color(&colour).pos(centred),
                ))?;
            }
        }
        let tick = TextStyle::from((FONT_FAMILY, CM_TICK_PX as i32));
        let bottom = layout.origin.1 + (layout.n as u32 * layout.cell) as i32;
        for (i, l) in labels.iter().enumerate() {
            let [(x0, y0), (x1, y1)] = layout.cell_rect(i, i);
            root.draw(&Text::new(
                l.clone(),
                ((x0 + x1) / 2, bottom + CM_GAP),
                tick.clone().pos(Pos::new(HPos::Center, VPos::Top)),
            ))?;
            root.draw(&Text::new(
                l.clone(),
                (layout.origin.0 - CM_GAP, (y0 + y1) / 2),
                tick.clone().pos(Pos::new(HPos::Right, VPos::Center)),
            ))?;
        }
        let axis = TextStyle::from((FONT_FAMILY, CM_AXIS_PX)).pos(centred);
        root.draw(&Text::new("True", layout.x_title, axis.clone()))?;
        root.draw(&Text::new(
            "Predicted",
            layout.y_title,
            axis.transform(FontTransform::Rotate270),
        ))?;
        Ok(())
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Detection;
    use crate::metrics::{DetectionMetrics, GroundTruth};
    use gazegate_dataset::XyxyPx;

    fn report() -> MetricsReport {
        let b = |x: f32| XyxyPx {
            x1: x,
            y1: 0.0,
            x2: x + 10.0,
            y2: 10.0,
        };
        let mut m = DetectionMetrics::new(vec!["grasped".into(), "not_grasped".into()]);
        let preds = [
            Detection {
                bbox: b(0.0),
                score: 0.9,
                class: 0,
            },
            Detection {
                bbox: b(50.0),
                score: 0.6,
                class: 0,
            },
            Detection {
                bbox: b(100.0),
                score: 0.8,
                class: 1,
            },
        ];
        m.add(
            &preds,
            &[
                GroundTruth {
                    bbox: b(0.0),
                    class: 0,
                },
                GroundTruth {
                    bbox: b(50.0),
                    class: 1,
                },
                GroundTruth {
                    bbox: b(100.0),
                    class: 1,
                },
            ],
        )
        .unwrap();
        m.finish()
    }

    #[test]
    fn every_plot_is_written_as_a_png_with_the_class_colours() {
        let dir = tempfile::tempdir().unwrap();
        let files = write_plots(&report(), dir.path()).unwrap();
        assert_eq!(files.len(), 6);
        for f in &files {
            let img = image::open(f)
                .unwrap_or_else(|e| panic!("{}: {e}", f.display()))
                .to_rgb8();
            assert!(img.width() >= 480 && img.height() >= 480, "{}", f.display());
        }
        // The PR plot draws both class colours and the mean line.
        let pr = image::open(dir.path().join("PR_curve.png"))
            .unwrap()
            .to_rgb8();
        for colour in [COLOURS[0], COLOURS[1], MEAN_COLOUR] {
            let n = pr
                .pixels()
                .filter(|p| p.0 == [colour.0, colour.1, colour.2])
                .count();
            assert!(n > 100, "{colour:?}: {n} px");
        }
        // The matrix fills most of the canvas, its axis titles beside its tick labels, and
        // every cell carries its value: a zero cell has dark text on its pale blue.
        let labels: Vec<String> = ["grasped", "not_grasped", "background"]
            .map(String::from)
            .to_vec();
        let layout = ConfusionLayout::new(&labels);
        let side = layout.n as f64 * layout.cell as f64;
        let area = side * side / (layout.canvas.0 as f64 * layout.canvas.1 as f64);
        assert!(
            area > 0.55,
            "the matrix covers {:.0} % of the canvas",
            100.0 * area
        );
        let bottom = layout.origin.1 + side as i32;
        assert!(layout.x_title.1 - bottom < 50 && layout.origin.0 - layout.y_title.0 < 150);
        let r = report();
        let zero = (0..3)
            .flat_map(|row| (0..3).map(move |col| (row, col)))
            .find(|&(row, col)| r.confusion.counts[row][col] == 0)
            .expect("a zero cell");
        let cm = image::open(dir.path().join("confusion_matrix.png"))
            .unwrap()
            .to_rgb8();
        assert_eq!(cm.dimensions(), layout.canvas);
        let [(x0, y0), (x1, y1)] = layout.cell_rect(zero.0, zero.1);
        let ink = (x0..x1)
            .flat_map(|x| (y0..y1).map(move |y| (x, y)))
            .filter(|&(x, y)| cm.get_pixel(x as u32, y as u32).0.iter().all(|&c| c < 100))
            .count();
        assert!(
            ink > 10,
            "the zero cell {zero:?} shows its 0: {ink} dark px"
        );
        // The count matrix has its darkest cell (the maximum count) in full dark blue.
        let cm = image::open(dir.path().join("confusion_matrix.png"))
            .unwrap()
            .to_rgb8();
        let dark = blues(1.0);
        assert!(
            cm.pixels()
                .filter(|p| p.0 == [dark.0, dark.1, dark.2])
                .count()
                > 1000
        );
    }
}
