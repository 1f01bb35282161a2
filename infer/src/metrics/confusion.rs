//! The detection confusion matrix with a background row and column, following Ultralytics
//! `ConfusionMatrix.process_batch` (`utils/metrics.py`).

use serde::{Deserialize, Serialize};

use super::matching::GroundTruth;
use crate::postprocess::{Detection, iou};

/// Thresholds of the confusion matrix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConfusionConfig {
    /// Only predictions scoring strictly above this count. Ultralytics uses 0.25 (its
    /// `ConfusionMatrix` replaces the validation confidence 0.001 with 0.25).
    pub conf: f32,
    /// A prediction and a GT box pair up when their IoU is strictly above this (Ultralytics
    /// `iou_thres=0.45`), whatever their classes.
    pub iou: f32,
}

impl Default for ConfusionConfig {
    fn default() -> Self {
        Self {
            conf: 0.25,
            iou: 0.45,
        }
    }
}

/// Counts `[predicted][true]` over `nc + 1` classes, the last being background: column
/// `background` holds false positives (a prediction matching no GT), row `background` missed GT.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfusionMatrix {
    /// Its thresholds.
    pub config: ConfusionConfig,
    /// Number of classes (the matrix is `(nc + 1) x (nc + 1)`).
    pub classes: usize,
    /// `counts[predicted][true]`; index `classes` is background.
    pub counts: Vec<Vec<u64>>,
}

impl ConfusionMatrix {
    /// An empty matrix over `classes` classes.
    pub fn new(classes: usize, config: ConfusionConfig) -> Self {
        Self {
            config,
            classes,
            counts: vec![vec![0; classes + 1]; classes + 1],
        }
    }

    /// Add one image. Class indices must be below `classes` (checked by the caller).
    ///
    /// Ultralytics' rules: predictions above `conf`; candidate pairs with IoU above `iou`
    /// regardless of class, sorted by IoU (highest first); each prediction keeps its best pair,
    /// then (re-sorted by IoU) each GT keeps its best. A GT with a pair counts at
    /// `[predicted class][true class]`, else at `[background][true class]`; a prediction with no
    /// pair counts at `[predicted class][background]`.
    pub fn add(&mut self, predictions: &[Detection], truth: &[GroundTruth]) {
        let bg = self.classes;
        let preds: Vec<&Detection> = predictions
            .iter()
            .filter(|p| p.score > self.config.conf)
            .collect();
        let mut pairs: Vec<(usize, usize, f32)> = Vec::new();
        for (g, t) in truth.iter().enumerate() {
            for (p, d) in preds.iter().enumerate() {
                let v = iou(&t.bbox, &d.bbox);
                if v > self.config.iou {
                    pairs.push((g, p, v));
                }
            }
        }
        // Best pair per prediction, then best per GT (both by IoU; ties keep the earlier pair).
        pairs.sort_by(|a, b| b.2.total_cmp(&a.2));
        let mut pred_taken = vec![false; preds.len()];
        pairs.retain(|&(_, p, _)| !std::mem::replace(&mut pred_taken[p], true));
        let mut gt_pair: Vec<Option<usize>> = vec![None; truth.len()];
        for &(g, p, _) in &pairs {
            gt_pair[g].get_or_insert(p);
        }
        let mut pred_matched = vec![false; preds.len()];
        for (g, t) in truth.iter().enumerate() {
            match gt_pair[g] {
                Some(p) => {
                    pred_matched[p] = true;
                    self.counts[preds[p].class][t.class] += 1;
                }
                None => self.counts[bg][t.class] += 1,
            }
        }
        // Ultralytics counts a prediction as background only when it is in no kept pair at all;
        // a prediction whose pair lost at the per-GT step is in no kept pair either.
        for (p, d) in preds.iter().enumerate() {
            if !pred_matched[p] {
                self.counts[d.class][bg] += 1;
            }
        }
    }

    /// The matrix normalised per true class (each column sums to 1), as Ultralytics plots it.
    pub fn normalized(&self) -> Vec<Vec<f64>> {
        let n = self.classes + 1;
        let col: Vec<f64> = (0..n)
            .map(|t| self.counts.iter().map(|row| row[t] as f64).sum())
            .collect();
        self.counts
            .iter()
            .map(|row| {
                row.iter()
                    .zip(&col)
                    .map(|(&v, &s)| v as f64 / (s + 1e-9))
                    .collect()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gazegate_dataset::XyxyPx;

    fn b(x: f32) -> XyxyPx {
        XyxyPx {
            x1: x,
            y1: 0.0,
            x2: x + 10.0,
            y2: 10.0,
        }
    }

    #[test]
    fn matches_wrong_classes_misses_and_false_positives_land_in_their_cells() {
        let mut m = ConfusionMatrix::new(2, ConfusionConfig::default());
        let truth = [
            GroundTruth {
                bbox: b(0.0),
                class: 0,
            }, // found as class 0
            GroundTruth {
                bbox: b(100.0),
                class: 1,
            }, // found as class 0 (wrong class)
            GroundTruth {
                bbox: b(200.0),
                class: 1,
            }, // missed
        ];
        let preds = [
            Detection {
                bbox: b(1.0),
                score: 0.9,
                class: 0,
            },
            Detection {
                bbox: b(100.0),
                score: 0.8,
                class: 0,
            },
            Detection {
                bbox: b(300.0),
                score: 0.7,
                class: 1,
            }, // on nothing
            Detection {
                bbox: b(200.0),
                score: 0.2,
                class: 1,
            }, // below conf 0.25: ignored
        ];
        m.add(&preds, &truth);
        // rows predicted (0, 1, bg), columns true (0, 1, bg)
        assert_eq!(m.counts, vec![vec![1, 1, 0], vec![0, 0, 1], vec![0, 1, 0]]);
        let n = m.normalized();
        assert!(
            (n[0][1] - 0.5).abs() < 1e-6
                && (n[2][1] - 0.5).abs() < 1e-6
                && (n[0][0] - 1.0).abs() < 1e-6
        );
    }

    #[test]
    fn a_duplicate_is_a_false_positive_and_an_image_without_truth_only_adds_false_positives() {
        let mut m = ConfusionMatrix::new(1, ConfusionConfig::default());
        let preds = [
            Detection {
                bbox: b(0.0),
                score: 0.9,
                class: 0,
            },
            Detection {
                bbox: b(1.0),
                score: 0.8,
                class: 0,
            },
        ];
        m.add(
            &preds,
            &[GroundTruth {
                bbox: b(0.0),
                class: 0,
            }],
        );
        assert_eq!(m.counts, vec![vec![1, 1], vec![0, 0]]);
        m.add(&preds, &[]);
        assert_eq!(m.counts, vec![vec![1, 3], vec![0, 0]]);
        m.add(
            &[],
            &[GroundTruth {
                bbox: b(0.0),
                class: 0,
            }],
        );
        assert_eq!(m.counts, vec![vec![1, 3], vec![1, 0]]);
    }
}
