//! Matching of one image's predictions to its ground truth at the ten COCO IoU thresholds,
//! following Ultralytics `BaseValidator.match_predictions` (`engine/validator.py`, the non-SciPy
//! path; `shared/design/yolov9.md` §7.2).

use gazegate_dataset::XyxyPx;
use serde::{Deserialize, Serialize};

use crate::postprocess::{Detection, iou};

/// The IoU thresholds of mAP50-95: `linspace(0.5, 0.95, 10)`. Ultralytics keeps them as `f32`
/// (`torch.linspace`) and compares `f32` IoUs against them; so do we.
pub const IOU_THRESHOLDS: [f32; 10] = [0.50, 0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85, 0.90, 0.95];

/// One ground-truth object in the same pixels as the predictions it is scored against
/// (original image pixels, in `gazegate eval` and the trainer's validation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Box corners in pixels.
    pub bbox: XyxyPx,
    /// Class index.
    pub class: usize,
}

/// Whether a prediction is a true positive at each of the [`IOU_THRESHOLDS`]; bit `t` is
/// threshold `t`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TruePositives(pub u16);

impl TruePositives {
    /// True positive at threshold index `t`.
    pub fn at(self, t: usize) -> bool {
        self.0 >> t & 1 == 1
    }

    fn set(&mut self, t: usize) {
        self.0 |= 1 << t;
    }
}

/// For each prediction (in the order given), whether it is a true positive at each IoU threshold.
///
/// Ultralytics' rules, per threshold: the candidate pairs are (GT, prediction) with equal class
/// and `IoU >= threshold`, sorted by IoU, highest first; each prediction keeps its first (best)
/// pair; then each GT keeps, among the pairs left, the one of the **earliest prediction** (the
/// pairs are in prediction order after the first `np.unique`, and Ultralytics' re-sort by IoU at
/// that step is commented out). Predictions come from NMS highest score first, so the earliest is
/// the most confident. Greedy by IoU, then by confidence; not pycocotools' greedy by confidence.
/// Ties in IoU keep the lower GT index (numpy's order there is unspecified).
pub fn match_predictions(predictions: &[Detection], truth: &[GroundTruth]) -> Vec<TruePositives> {
    let mut correct = vec![TruePositives::default(); predictions.len()];
    if predictions.is_empty() || truth.is_empty() {
        return correct;
    }
    // IoU of every same-class pair (0 for different classes, as Ultralytics multiplies by the
    // class-match mask; every threshold is >= 0.5, so those never match).
    let ious: Vec<f32> = predictions
        .iter()
        .flat_map(|p| {
            truth.iter().map(move |g| {
                if g.class == p.class {
                    iou(&g.bbox, &p.bbox)
                } else {
                    0.0
                }
            })
        })
        .collect();
    let n_gt = truth.len();
    // Best GT of each prediction (highest IoU, lower index on ties). A prediction's best pair is
    // the same at every threshold it passes, so compute it once.
    let best: Vec<(usize, f32)> = ious
        .chunks_exact(n_gt)
        .map(|row| {
            row.iter()
                .enumerate()
                .fold(
                    (0, f32::NEG_INFINITY),
                    |acc, (g, &v)| if v > acc.1 { (g, v) } else { acc },
                )
        })
        .collect();
    let mut claimed = vec![false; n_gt];
    for (t, &thr) in IOU_THRESHOLDS.iter().enumerate() {
        claimed.fill(false);
        for (p, &(g, v)) in best.iter().enumerate() {
            // Predictions in order: the first to claim a GT keeps it.
            if v >= thr && !claimed[g] {
                claimed[g] = true;
                correct[p].set(t);
            }
        }
    }
    correct
}

/// [`match_predictions`] as pycocotools' `COCOeval.evaluateImg` matches: predictions in the
/// given order (highest confidence first); at each threshold a prediction takes the free ground
/// truth of its class with the highest IoU at or above the threshold (the first on ties), so a
/// prediction whose best ground truth is taken falls back to the next best.
pub fn match_predictions_coco(
    predictions: &[Detection],
    truth: &[GroundTruth],
) -> Vec<TruePositives> {
    let mut correct = vec![TruePositives::default(); predictions.len()];
    let mut claimed = vec![false; truth.len()];
    for (t, &thr) in IOU_THRESHOLDS.iter().enumerate() {
        claimed.fill(false);
        for (p, pred) in predictions.iter().enumerate() {
            let mut best: Option<(usize, f32)> = None;
            for (g, gt) in truth.iter().enumerate() {
                if claimed[g] || gt.class != pred.class {
                    continue;
                }
                let v = iou(&gt.bbox, &pred.bbox);
                if v >= thr && best.is_none_or(|(_, b)| v > b) {
                    best = Some((g, v));
                }
            }
            if let Some((g, _)) = best {
                claimed[g] = true;
                correct[p].set(t);
            }
        }
    }
    correct
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x: f32, size: f32) -> XyxyPx {
        XyxyPx {
            x1: x,
            y1: 0.0,
            x2: x + size,
            y2: size,
        }
    }

    fn det(bbox: XyxyPx, score: f32, class: usize) -> Detection {
        Detection { bbox, score, class }
    }

    fn bits(tp: &[TruePositives]) -> Vec<u16> {
        tp.iter().map(|t| t.0).collect()
    }

    #[test]
    fn a_perfect_prediction_is_correct_at_every_threshold() {
        let g = [GroundTruth {
            bbox: square(0.0, 10.0),
            class: 0,
        }];
        assert_eq!(
            bits(&match_predictions(&[det(square(0.0, 10.0), 0.9, 0)], &g)),
            vec![0b11_1111_1111]
        );
    }

    #[test]
    fn a_wrong_class_is_never_correct() {
        let g = [GroundTruth {
            bbox: square(0.0, 10.0),
            class: 0,
        }];
        assert_eq!(
            bits(&match_predictions(&[det(square(0.0, 10.0), 0.9, 1)], &g)),
            vec![0]
        );
    }

    #[test]
    fn a_shifted_box_is_correct_up_to_its_iou() {
        // 10x10 box shifted by 2 px: IoU = 80 / 120 = 0.667 -> thresholds 0.50, 0.55, 0.60, 0.65.
        let g = [GroundTruth {
            bbox: square(0.0, 10.0),
            class: 0,
        }];
        assert_eq!(
            bits(&match_predictions(&[det(square(2.0, 10.0), 0.9, 0)], &g)),
            vec![0b1111]
        );
    }

    #[test]
    fn a_duplicate_is_a_false_positive_and_the_earlier_prediction_wins() {
        // Both predictions overlap the GT with IoU 0.667 (shift 2) and 0.818 (shift 1). After
        // each prediction keeps its best GT, the GT keeps the earliest prediction (the more
        // confident), even though the later one has the higher IoU: Ultralytics' rule.
        let g = [GroundTruth {
            bbox: square(0.0, 10.0),
            class: 0,
        }];
        let p = [
            det(square(2.0, 10.0), 0.9, 0),
            det(square(1.0, 10.0), 0.8, 0),
        ];
        // Thresholds 0.50-0.65: prediction 0 wins; 0.70-0.80: only prediction 1 passes.
        assert_eq!(
            bits(&match_predictions(&p, &g)),
            vec![0b0000_1111, 0b0111_0000]
        );
    }

    #[test]
    fn crowded_boxes_each_take_their_best_ground_truth() {
        // GTs at x = 0 and x = 6 (10x10). Prediction A at x = 1: IoU 90/110 = 0.818 with GT0,
        // 50/150 = 0.333 with GT1. Prediction B at x = 4: 60/140 = 0.429 with GT0, 80/120 = 0.667
        // with GT1. A -> GT0 at 0.50..0.80 (7 thresholds); B -> GT1 at 0.50..0.65 (4).
        let g = [
            GroundTruth {
                bbox: square(0.0, 10.0),
                class: 0,
            },
            GroundTruth {
                bbox: square(6.0, 10.0),
                class: 0,
            },
        ];
        let p = [
            det(square(1.0, 10.0), 0.5, 0),
            det(square(4.0, 10.0), 0.9, 0),
        ];
        assert_eq!(bits(&match_predictions(&p, &g)), vec![0b111_1111, 0b1111]);
    }

    #[test]
    fn a_prediction_whose_best_ground_truth_is_taken_falls_back_only_under_coco() {
        // GTs at x = 0 and x = 3. P0 at x = 0: IoU 1.0 with GT0, 70/130 = 0.538 with GT1. P1 at
        // x = 1: 90/110 = 0.818 with GT0, 80/120 = 0.667 with GT1. Both prefer GT0; P0 (earlier)
        // keeps it and P1 is a false positive everywhere, although GT1 would match it at 0.50-0.65:
        // Ultralytics keeps only each prediction's best pair before the per-GT step.
        let g = [
            GroundTruth {
                bbox: square(0.0, 10.0),
                class: 0,
            },
            GroundTruth {
                bbox: square(3.0, 10.0),
                class: 0,
            },
        ];
        let p = [
            det(square(0.0, 10.0), 0.9, 0),
            det(square(1.0, 10.0), 0.8, 0),
        ];
        assert_eq!(bits(&match_predictions(&p, &g)), vec![0b11_1111_1111, 0]);
        // COCOeval's rule lets P1 fall back to the free GT1 at the thresholds 0.50-0.65.
        assert_eq!(
            bits(&match_predictions_coco(&p, &g)),
            vec![0b11_1111_1111, 0b1111]
        );
    }

    #[test]
    fn nothing_to_match_gives_no_true_positives() {
        let p = [det(square(0.0, 10.0), 0.9, 0)];
        assert_eq!(bits(&match_predictions(&p, &[])), vec![0]);
        assert!(
            match_predictions(
                &[],
                &[GroundTruth {
                    bbox: square(0.0, 10.0),
                    class: 0
                }]
            )
            .is_empty()
        );
    }
}
