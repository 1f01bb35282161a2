//! Detection metrics over a data set, as Ultralytics' `DetectionValidator` computes them
//! (`shared/design/yolov9.md` §7.2-7.3): predictions matched to ground truth at the ten IoU
//! thresholds 0.50:0.05:0.95, 101-point interpolated AP per class, P / R / F1 curves over 1000
//! confidences and the confidence that maximizes the (smoothed) mean F1, and a confusion matrix.
//!
//! Pure: no Burn, no ONNX Runtime. The trainer's per-epoch validation and `gazegate eval` both
//! feed a [`DetectionMetrics`] one image at a time and call [`DetectionMetrics::finish`].
//!
//! The paper's table is [`MetricsReport::classes`] (per class precision, recall, F1) and
//! [`MetricsReport::mean`] (their macro average), all taken at [`MetricsReport::best_confidence`].
//!
//! ```
//! use gazegate_infer::metrics::{DetectionMetrics, GroundTruth};
//! use gazegate_infer::{Detection, XyxyPx};
//!
//! let bbox = XyxyPx { x1: 0.0, y1: 0.0, x2: 10.0, y2: 10.0 };
//! let mut metrics = DetectionMetrics::new(vec!["grasped".into(), "not_grasped".into()]);
//! metrics.add(&[Detection { bbox, score: 0.9, class: 0 }], &[GroundTruth { bbox, class: 0 }]).unwrap();
//! let report = metrics.finish();
//! // A perfect detection scores 0.995, not 1: Ultralytics' interpolation ends at (1, 0).
//! assert!((report.mean.map50_95 - 0.995).abs() < 1e-9);
//! assert_eq!((report.mean.precision, report.mean.recall), (1.0, 1.0));
//! ```

mod ap;
mod confusion;
mod matching;

use gazegate_dataset::{Batch, Letterbox, XywhNorm};
use serde::{Deserialize, Serialize};

pub use ap::{
    AP_RECALL_POINTS, ApConvention, CURVE_POINTS, F1_SMOOTHING_FRACTION, compute_ap, interp,
    linspace01, smooth,
};
pub use confusion::{ConfusionConfig, ConfusionMatrix};
pub use matching::{
    GroundTruth, IOU_THRESHOLDS, TruePositives, match_predictions, match_predictions_coco,
};

use crate::{Detection, Error};

/// Accumulates matched predictions over a data set; [`Self::finish`] computes the metrics.
#[derive(Debug, Clone)]
pub struct DetectionMetrics {
    names: Vec<String>,
    scored: Vec<ap::Scored>,
    instances: Vec<usize>,
    images_with: Vec<usize>,
    images: usize,
    confusion: ConfusionMatrix,
    convention: ApConvention,
    order: Vec<usize>,
    sorted: Vec<Detection>,
}

impl DetectionMetrics {
    /// An empty accumulator over the classes `names` (index = class id), with Ultralytics'
    /// confusion-matrix thresholds.
    pub fn new(names: Vec<String>) -> Self {
        Self::with_confusion(names, ConfusionConfig::default())
    }

    /// As [`Self::new`] with other confusion-matrix thresholds.
    pub fn with_confusion(names: Vec<String>, confusion: ConfusionConfig) -> Self {
        let nc = names.len();
        Self {
            scored: Vec::new(),
            instances: vec![0; nc],
            images_with: vec![0; nc],
            images: 0,
            confusion: ConfusionMatrix::new(nc, confusion),
            convention: ApConvention::default(),
            order: Vec::new(),
            sorted: Vec::new(),
            names,
        }
    }

    /// With another AP convention (the default follows Ultralytics 8.4).
    pub fn with_convention(self, convention: ApConvention) -> Self {
        Self { convention, ..self }
    }

    /// Images added so far.
    pub fn images(&self) -> usize {
        self.images
    }

    /// Add one image: its predictions (any order; they are matched highest score first, the
    /// order NMS produces) and its ground truth, in the same pixels.
    ///
    /// # Errors
    /// [`Error::ClassOutOfRange`] when a prediction or GT class is not below `names.len()`; the
    /// accumulator is left unchanged.
    pub fn add(&mut self, predictions: &[Detection], truth: &[GroundTruth]) -> Result<(), Error> {
        let nc = self.names.len();
        let bad = predictions
            .iter()
            .map(|p| (p.class, "prediction"))
            .chain(truth.iter().map(|g| (g.class, "ground truth")))
            .find(|&(c, _)| c >= nc);
        if let Some((class, what)) = bad {
            return Err(Error::ClassOutOfRange {
                what,
                class,
                classes: nc,
            });
        }
        self.order.clear();
        self.order.extend(0..predictions.len());
        // Stable: equal scores keep their given order.
        self.order
            .sort_by(|&a, &b| predictions[b].score.total_cmp(&predictions[a].score));
        self.sorted.clear();
        self.sorted
            .extend(self.order.iter().map(|&i| predictions[i]));
        let tp = if self.convention == ApConvention::Coco {
            match_predictions_coco(&self.sorted, truth)
        } else {
            match_predictions(&self.sorted, truth)
        };
        self.scored
            .extend(self.sorted.iter().zip(tp).map(|(p, tp)| ap::Scored {
                score: p.score,
                class: p.class,
                tp,
            }));
        let mut seen = vec![false; nc];
        for g in truth {
            self.instances[g.class] += 1;
            seen[g.class] = true;
        }
        for (c, s) in seen.into_iter().enumerate() {
            self.images_with[c] += s as usize;
        }
        self.confusion.add(&self.sorted, truth);
        self.images += 1;
        Ok(())
    }

    /// The metrics over everything added (an empty data set gives zeros).
    pub fn finish(&self) -> MetricsReport {
        let mut scored = self.scored.clone();
        let r = ap::ap_per_class(&mut scored, &self.instances, self.convention);
        let grid = linspace01(CURVE_POINTS);
        let best = r.best;
        let classes: Vec<ClassMetrics> = r
            .classes
            .iter()
            .enumerate()
            .map(|(ci, &c)| {
                let (p, rec) = (r.precision[ci][best], r.recall[ci][best]);
                // Ultralytics' TP / FP counts at the best confidence, recovered from P and R.
                let tp = (rec * r.instances[ci] as f64).round();
                let fp = (tp / (p + 1e-16) - tp).round();
                let ap = r.ap[ci];
                ClassMetrics {
                    class: c,
                    name: self.names[c].clone(),
                    images: self.images_with[c],
                    instances: r.instances[ci],
                    precision: p,
                    recall: rec,
                    f1: r.f1[ci][best],
                    true_positives: tp as u64,
                    false_positives: fp as u64,
                    ap50: ap[0],
                    ap50_95: ap.iter().sum::<f64>() / ap.len() as f64,
                    ap,
                }
            })
            .collect();
        let mean_of = |f: fn(&ClassMetrics) -> f64| {
            if classes.is_empty() {
                0.0
            } else {
                classes.iter().map(f).sum::<f64>() / classes.len() as f64
            }
        };
        let mean = MeanMetrics {
            precision: mean_of(|c| c.precision),
            recall: mean_of(|c| c.recall),
            f1: mean_of(|c| c.f1),
            map50: mean_of(|c| c.ap50),
            map50_95: mean_of(|c| c.ap50_95),
            fitness: 0.0,
        };
        let mean = MeanMetrics {
            fitness: 0.1 * mean.map50 + 0.9 * mean.map50_95,
            ..mean
        };
        let per_class_curve = |v: &Vec<Vec<f64>>| {
            r.classes
                .iter()
                .zip(v)
                .map(|(&c, y)| ClassCurve {
                    class: c,
                    values: y.clone(),
                })
                .collect()
        };
        let mean_curve = |v: &Vec<Vec<f64>>| {
            (0..CURVE_POINTS)
                .map(|k| {
                    if v.is_empty() {
                        0.0
                    } else {
                        v.iter().map(|y| y[k]).sum::<f64>() / v.len() as f64
                    }
                })
                .collect::<Vec<f64>>()
        };
        MetricsReport {
            images: self.images,
            instances: self.instances.iter().sum(),
            convention: self.convention,
            names: self.names.clone(),
            classes_without_labels: (0..self.names.len())
                .filter(|&c| self.instances[c] == 0)
                .collect(),
            best_confidence: if r.classes.is_empty() {
                0.0
            } else {
                grid[best]
            },
            mean,
            classes,
            confusion: self.confusion.clone(),
            curves: Curves {
                mean_f1_smoothed: smooth(&mean_curve(&r.f1), F1_SMOOTHING_FRACTION),
                mean_precision_at_recall: mean_curve(&r.precision_at_recall),
                precision: per_class_curve(&r.precision),
                recall: per_class_curve(&r.recall),
                f1: per_class_curve(&r.f1),
                precision_at_recall: per_class_curve(&r.precision_at_recall),
                grid,
            },
        }
    }
}

/// Metrics of one class with ground truth, at the best-F1 confidence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassMetrics {
    /// Class index.
    pub class: usize,
    /// Class name.
    pub name: String,
    /// Images with at least one GT instance of the class.
    pub images: usize,
    /// GT instances.
    pub instances: usize,
    /// Precision at [`MetricsReport::best_confidence`] (IoU 0.5).
    pub precision: f64,
    /// Recall there.
    pub recall: f64,
    /// F1 there: `2PR / (P + R)`.
    pub f1: f64,
    /// True positives there, `round(R * instances)` (Ultralytics).
    pub true_positives: u64,
    /// False positives there, `round(TP / P - TP)` (Ultralytics).
    pub false_positives: u64,
    /// AP at IoU 0.5.
    pub ap50: f64,
    /// Mean AP over the ten IoU thresholds.
    pub ap50_95: f64,
    /// AP at each of [`IOU_THRESHOLDS`].
    pub ap: [f64; 10],
}

/// Macro averages over the classes with ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanMetrics {
    /// Mean precision at the best-F1 confidence.
    pub precision: f64,
    /// Mean recall there.
    pub recall: f64,
    /// Mean of the per-class F1 there (the paper's macro F1).
    pub f1: f64,
    /// mAP at IoU 0.5.
    pub map50: f64,
    /// mAP over IoU 0.50:0.05:0.95.
    pub map50_95: f64,
    /// Ultralytics' model-selection fitness, `0.1 * mAP50 + 0.9 * mAP50-95`.
    pub fitness: f64,
}

/// One class's curve sampled on [`Curves::grid`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClassCurve {
    /// Class index.
    pub class: usize,
    /// `CURVE_POINTS` values.
    pub values: Vec<f64>,
}

/// Curves for the plots, on a 1000-point grid of `[0, 1]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curves {
    /// The grid: confidence for `precision`, `recall`, `f1`; recall for `precision_at_recall`.
    pub grid: Vec<f64>,
    /// Precision over confidence, per class.
    pub precision: Vec<ClassCurve>,
    /// Recall over confidence, per class.
    pub recall: Vec<ClassCurve>,
    /// F1 over confidence, per class.
    pub f1: Vec<ClassCurve>,
    /// Mean F1 over confidence after the box filter whose argmax is the best confidence.
    pub mean_f1_smoothed: Vec<f64>,
    /// Precision over recall at IoU 0.5 (the interpolated envelope), per class.
    pub precision_at_recall: Vec<ClassCurve>,
    /// Mean over classes of `precision_at_recall`.
    pub mean_precision_at_recall: Vec<f64>,
}

/// Everything `gazegate eval` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsReport {
    /// Images scored.
    pub images: usize,
    /// GT instances.
    pub instances: usize,
    /// How AP treats recall beyond the highest reached.
    pub convention: ApConvention,
    /// Class names, index = class id.
    pub names: Vec<String>,
    /// Classes with no GT instance: left out of `classes` and of every mean (Ultralytics).
    pub classes_without_labels: Vec<usize>,
    /// The confidence (on the 1000-point grid) that maximizes the smoothed mean F1; the
    /// per-class P / R / F1 are taken there. 0 when there is no ground truth.
    pub best_confidence: f64,
    /// Macro averages.
    pub mean: MeanMetrics,
    /// Per class with ground truth, ascending class id.
    pub classes: Vec<ClassMetrics>,
    /// The confusion matrix.
    pub confusion: ConfusionMatrix,
    /// Curves for the plots.
    pub curves: Curves,
}

/// Ground truth of image `index` of a validation batch, in original image pixels when the batch
/// recorded the image's letterbox (the loader's validation mode does), else in input pixels.
/// Boxes are the loader's targets (`[image, class, cx, cy, w, h]`, normalised to the input),
/// mapped back as Ultralytics maps labels (`scale_boxes`), so they meet predictions
/// un-letterboxed by [`crate::Postprocessor`] in the same pixels.
pub fn batch_ground_truth(batch: &Batch, index: usize) -> Vec<GroundTruth> {
    let [_, _, h, w] = batch.shape;
    let lb: Option<&Letterbox> = batch.letterboxes.get(index).and_then(Option::as_ref);
    batch
        .targets
        .iter()
        .filter(|t| t[0] as usize == index)
        .map(|t| {
            let input = XywhNorm {
                cx: t[2],
                cy: t[3],
                w: t[4],
                h: t[5],
            }
            .to_xyxy_px(w as f32, h as f32);
            GroundTruth {
                bbox: lb.map_or(input, |lb| lb.inverse(input)),
                class: t[1] as usize,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests;
