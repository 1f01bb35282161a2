//! The run's results files, rewritten whole (atomically) after every epoch: `results.csv`
//! (Ultralytics' columns), `results.json` and `results.png` (loss and metric curves).

use std::path::Path;

use gazegate_report::plotters::prelude::*;
use gazegate_report::{FONT_FAMILY, render_png, write_atomic};

use crate::error::Result;
use crate::loss::LossParts;
use crate::val::ValMetrics;

/// One finished epoch (a `results.csv` row).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpochRow {
    /// Epoch, 1-based.
    pub epoch: usize,
    /// Seconds since the run started (training time, summed over resumes).
    pub time: f64,
    /// Mean training loss parts.
    pub train: LossParts,
    /// Validation metrics (EMA weights).
    pub metrics: ValMetrics,
    /// Learning rates at the end of the epoch: bias group, then the two weight groups.
    pub lr: [f64; 3],
    /// 0.1 · mAP50 + 0.9 · mAP50-95.
    pub fitness: f64,
}

/// Ultralytics' `results.csv` header.
pub const CSV_HEADER: &str = "epoch,time,train/box_loss,train/cls_loss,train/dfl_loss,metrics/precision(B),metrics/recall(B),metrics/mAP50(B),metrics/mAP50-95(B),val/box_loss,val/cls_loss,val/dfl_loss,lr/pg0,lr/pg1,lr/pg2";

/// The CSV text of the rows.
pub fn csv(rows: &[EpochRow]) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    for r in rows {
        let m = &r.metrics;
        out.push_str(&format!(
            "{},{:.3},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.6e},{:.6e},{:.6e}\n",
            r.epoch, r.time, r.train.box_loss, r.train.cls_loss, r.train.dfl_loss, m.precision, m.recall, m.map50, m.map50_95, m.loss.box_loss, m.loss.cls_loss, m.loss.dfl_loss, r.lr[0], r.lr[1], r.lr[2]
        ));
    }
    out
}

/// Write `results.csv`, `results.json` and `results.png` into the run folder.
pub fn write(dir: &Path, rows: &[EpochRow]) -> Result<()> {
    write_atomic(dir.join("results.csv"), csv(rows))?;
    write_atomic(
        dir.join("results.json"),
        serde_json::to_string_pretty(rows).expect("rows serialize"),
    )?;
    plot(&dir.join("results.png"), rows)?;
    Ok(())
}

type Pick = fn(&EpochRow) -> f64;

/// Whole epochs to label an axis from 1 to `last` with, at most 7 and evenly stepped (1, 2, 5,
/// 10, ... apart): an epoch is a count, never "2.5".
pub fn epoch_ticks(last: usize) -> Vec<f64> {
    let last = last.max(2);
    let span = last - 1;
    let step = [1usize, 2, 5]
        .iter()
        .flat_map(|&m| (0..8).map(move |p| m * 10usize.pow(p)))
        .filter(|s| span / s <= 6)
        .min()
        .unwrap_or(1);
    (1..=last).step_by(step).map(|e| e as f64).collect()
}

/// Ten panels as Ultralytics' `results.png`: train losses, P, R on top; val losses, mAPs below.
fn plot(dest: &Path, rows: &[EpochRow]) -> Result<()> {
    let panels: [(&str, Pick); 10] = [
        ("train/box_loss", |r| r.train.box_loss as f64),
        ("train/cls_loss", |r| r.train.cls_loss as f64),
        ("train/dfl_loss", |r| r.train.dfl_loss as f64),
        ("metrics/precision", |r| r.metrics.precision),
        ("metrics/recall", |r| r.metrics.recall),
        ("val/box_loss", |r| r.metrics.loss.box_loss as f64),
        ("val/cls_loss", |r| r.metrics.loss.cls_loss as f64),
        ("val/dfl_loss", |r| r.metrics.loss.dfl_loss as f64),
        ("metrics/mAP50", |r| r.metrics.map50),
        ("metrics/mAP50-95", |r| r.metrics.map50_95),
    ];
    render_png(dest, 1500, 600, |root| {
        root.fill(&WHITE)?;
        for (area, (title, pick)) in root.split_evenly((2, 5)).iter().zip(panels) {
            let ys: Vec<f64> = rows.iter().map(pick).filter(|v| v.is_finite()).collect();
            let (lo, hi) = ys
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                    (a.min(v), b.max(v))
                });
            let (lo, hi) = if lo.is_finite() {
                (lo, if hi > lo { hi } else { lo + 1.0 })
            } else {
                (0.0, 1.0)
            };
            let pad = (hi - lo) * 0.05;
            let last = rows.last().map_or(1, |r| r.epoch).max(2);
            let ticks = epoch_ticks(last);
            let mut chart = ChartBuilder::on(area)
                .caption(title, (FONT_FAMILY, 16))
                .margin(8)
                .x_label_area_size(24)
                .y_label_area_size(48)
                // Epochs on an integer axis: its labels are whole epochs.
                .build_cartesian_2d(1i32..last as i32, (lo - pad)..(hi + pad))?;
            chart
                .configure_mesh()
                .label_style((FONT_FAMILY, 11))
                // Every epoch a tick, the evenly stepped ones labelled.
                .x_labels(last)
                .x_label_formatter(&|e| {
                    if ticks.contains(&(*e as f64)) {
                        e.to_string()
                    } else {
                        String::new()
                    }
                })
                .y_labels(5)
                .draw()?;
            let points: Vec<(i32, f64)> = rows.iter().map(|r| (r.epoch as i32, pick(r))).collect();
            chart.draw_series(LineSeries::new(
                points.iter().copied(),
                BLUE.stroke_width(2),
            ))?;
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, BLUE.filled())))?;
        }
        Ok::<_, Box<dyn std::error::Error>>(())
    })?;
    Ok(())
}

#[cfg(test)]
mod tick_tests {
    use super::epoch_ticks;

    #[test]
    fn epoch_ticks_are_whole_epochs_from_the_first() {
        assert_eq!(epoch_ticks(2), [1.0, 2.0]);
        assert_eq!(epoch_ticks(5), [1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(epoch_ticks(10), [1.0, 3.0, 5.0, 7.0, 9.0]);
        assert_eq!(epoch_ticks(100), [1.0, 21.0, 41.0, 61.0, 81.0]);
        for last in 2..400 {
            let t = epoch_ticks(last);
            assert!(t.len() <= 7 && t[0] == 1.0, "{last}: {t:?}");
            assert!(t.iter().all(|x| x.fract() == 0.0 && *x <= last as f64));
        }
    }
}
