//! The task-aligned assigner (TOOD, Feng et al. 2021, arXiv 2108.07755; Ultralytics
//! `utils/tal.py::TaskAlignedAssigner`, official `utils/tal/assigner.py`), run on plain host
//! arrays: no gradient flows through the assignment, and per-image loops over a few boxes and the
//! anchors inside them are cheaper than the dense `[B, M, A]` tensors of the reference.
//!
//! For every ground-truth box `g` and anchor `a` whose centre lies inside `g` (yolov9.md §5.2):
//!
//! ```text
//! u(g, a) = max(CIoU(g, pred_a), 0)          overlap
//! t(g, a) = s(g, a)^α · u(g, a)^β            alignment, s = sigmoid score of g's class at a
//! ```
//! Each box takes its `topk` anchors by `t`; an anchor taken by several boxes keeps the box with
//! the largest `u`. The positive anchor's target score for its box's class is
//! `t(g, a) · max_a' u(g, a') / (max_a' t(g, a') + eps)` over the box's positive anchors, so the
//! best-aligned anchor of each box is trained towards that box's best IoU.

/// Assigner hyperparameters (Ultralytics / official defaults, yolov9.md §5.2).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AssignerConfig {
    /// Anchors kept per box (`topk = 10`).
    pub topk: usize,
    /// Exponent of the class score in the alignment metric (`alpha = 0.5`).
    pub alpha: f32,
    /// Exponent of the IoU in the alignment metric (`beta = 6.0`).
    pub beta: f32,
    /// Guard in the normalisation (`eps = 1e-9`).
    pub eps: f32,
}

impl Default for AssignerConfig {
    fn default() -> Self {
        Self {
            topk: 10,
            alpha: 0.5,
            beta: 6.0,
            eps: 1e-9,
        }
    }
}

/// A ground-truth box in input pixels, corners `[x1, y1, x2, y2]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GtBox {
    /// Class index.
    pub class: usize,
    /// `[x1, y1, x2, y2]` in pixels.
    pub xyxy: [f32; 4],
}

/// The predictions of one image, detached, in the assigner's units (pixels).
#[derive(Debug, Clone, Copy)]
pub struct Predictions<'a> {
    /// Sigmoid class scores, class-major: `scores[c * anchors + a]`.
    pub scores: &'a [f32],
    /// Number of classes.
    pub nc: usize,
    /// Predicted boxes `[x1, y1, x2, y2]` in pixels, one per anchor.
    pub boxes: &'a [[f32; 4]],
    /// Anchor centres `[x, y]` in pixels, one per anchor.
    pub anchors: &'a [[f32; 2]],
}

/// One positive anchor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Positive {
    /// Anchor index.
    pub anchor: usize,
    /// Index of the assigned box in the image's box list.
    pub gt: usize,
    /// Target score for the box's class (the normalised alignment), in [0, 1].
    pub score: f32,
}

/// Result for one image: the positive anchors in increasing anchor order. Every other anchor is
/// background (target score 0 for every class).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Assignment {
    /// Positive anchors.
    pub positives: Vec<Positive>,
}

/// Complete IoU of two `[x1, y1, x2, y2]` boxes (Zheng et al. 2020, arXiv 1911.08287), as
/// Ultralytics `bbox_iou(..., CIoU=True)` computes it (eps 1e-7 on heights and the union):
///
/// ```text
/// CIoU = IoU − ρ²/c² − α·v,  v = 4/π² (atan(w2/h2) − atan(w1/h1))²,  α = v / (v − IoU + 1 + eps)
/// ```
pub fn ciou(b1: [f32; 4], b2: [f32; 4]) -> f32 {
    const EPS: f32 = 1e-7;
    let (w1, h1) = (b1[2] - b1[0], b1[3] - b1[1] + EPS);
    let (w2, h2) = (b2[2] - b2[0], b2[3] - b2[1] + EPS);
    let iw = (b1[2].min(b2[2]) - b1[0].max(b2[0])).max(0.0);
    let ih = (b1[3].min(b2[3]) - b1[1].max(b2[1])).max(0.0);
    let inter = iw * ih;
    let union = w1 * h1 + w2 * h2 - inter + EPS;
    let iou = inter / union;
    let cw = b1[2].max(b2[2]) - b1[0].min(b2[0]);
    let ch = b1[3].max(b2[3]) - b1[1].min(b2[1]);
    let c2 = cw * cw + ch * ch + EPS;
    let dx = b2[0] + b2[2] - b1[0] - b1[2];
    let dy = b2[1] + b2[3] - b1[1] - b1[3];
    let rho2 = (dx * dx + dy * dy) / 4.0;
    let v = 4.0 / (std::f32::consts::PI * std::f32::consts::PI)
        * ((w2 / h2).atan() - (w1 / h1).atan()).powi(2);
    let alpha = v / (v - iou + (1.0 + EPS));
    iou - (rho2 / c2 + v * alpha)
}

/// Whether an anchor centre lies strictly inside a box (all four distances above 1e-9, as
/// `select_candidates_in_gts`).
fn inside(p: [f32; 2], b: [f32; 4]) -> bool {
    let d = (p[0] - b[0])
        .min(p[1] - b[1])
        .min(b[2] - p[0])
        .min(b[3] - p[1]);
    d > 1e-9
}

/// One candidate (box, anchor) pair.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    anchor: usize,
    align: f32,
    overlap: f32,
}

impl AssignerConfig {
    /// Assign the anchors of one image to its boxes.
    ///
    /// # Panics
    /// If a box's class is not below `pred.nc`, or the slices disagree in length.
    pub fn assign(&self, pred: Predictions<'_>, gts: &[GtBox]) -> Assignment {
        let n = pred.anchors.len();
        assert_eq!(pred.boxes.len(), n, "one predicted box per anchor");
        assert_eq!(pred.scores.len(), n * pred.nc, "nc scores per anchor");
        if gts.is_empty() {
            return Assignment::default();
        }
        // Candidates (anchors inside each box) with their overlap and alignment.
        let candidates: Vec<Vec<Candidate>> = gts
            .iter()
            .map(|g| {
                assert!(
                    g.class < pred.nc,
                    "class {} out of range (nc = {})",
                    g.class,
                    pred.nc
                );
                (0..n)
                    .filter(|&a| inside(pred.anchors[a], g.xyxy))
                    .map(|a| {
                        let overlap = ciou(g.xyxy, pred.boxes[a]).max(0.0);
                        let score = pred.scores[g.class * n + a];
                        Candidate {
                            anchor: a,
                            align: score.powf(self.alpha) * overlap.powf(self.beta),
                            overlap,
                        }
                    })
                    .collect()
            })
            .collect();
        // Top-k per box by alignment (ties: lower anchor index first, a stable order where
        // torch.topk leaves it unspecified).
        let mut claims: std::collections::BTreeMap<usize, Vec<usize>> =
            std::collections::BTreeMap::new();
        for (j, cands) in candidates.iter().enumerate() {
            let mut order: Vec<&Candidate> = cands.iter().collect();
            order.sort_by(|x, y| y.align.total_cmp(&x.align).then(x.anchor.cmp(&y.anchor)));
            for c in order.into_iter().take(self.topk) {
                claims.entry(c.anchor).or_default().push(j);
            }
        }
        // The overlap of box j at anchor a (0 when the anchor is outside the box).
        let overlap_of = |j: usize, a: usize| -> Option<&Candidate> {
            candidates[j]
                .binary_search_by_key(&a, |c| c.anchor)
                .ok()
                .map(|k| &candidates[j][k])
        };
        // One box per anchor: an anchor claimed by several boxes goes to the box with the largest
        // overlap over all boxes, 0 outside a box (`select_highest_overlaps`: argmax, first on
        // ties). When every claimant's overlap is 0 (CIoU clamped), that is box 0 even if the
        // anchor lies outside it; the pair then has alignment 0 and a target score of 0, as in
        // Ultralytics.
        let mut assigned: Vec<(usize, usize)> = Vec::with_capacity(claims.len());
        for (&a, owners) in &claims {
            let j = if owners.len() == 1 {
                owners[0]
            } else {
                let mut best = (0usize, f32::NEG_INFINITY);
                for j in 0..gts.len() {
                    let u = overlap_of(j, a).map_or(0.0, |c| c.overlap);
                    if u > best.1 {
                        best = (j, u);
                    }
                }
                best.0
            };
            assigned.push((a, j));
        }
        // Normalisation: per box, the largest alignment and overlap over its positive anchors.
        let mut max_align = vec![0f32; gts.len()];
        let mut max_overlap = vec![0f32; gts.len()];
        let align_overlap =
            |j: usize, a: usize| overlap_of(j, a).map_or((0.0, 0.0), |c| (c.align, c.overlap));
        for &(a, j) in &assigned {
            let (align, overlap) = align_overlap(j, a);
            max_align[j] = max_align[j].max(align);
            max_overlap[j] = max_overlap[j].max(overlap);
        }
        let positives = assigned
            .into_iter()
            .map(|(a, j)| Positive {
                anchor: a,
                gt: j,
                score: align_overlap(j, a).0 * max_overlap[j] / (max_align[j] + self.eps),
            })
            .collect();
        Assignment { positives }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ciou_of_identical_boxes_is_one_and_of_shifted_boxes_is_hand_computed() {
        let b = [0.0, 0.0, 2.0, 2.0];
        assert!((ciou(b, b) - 1.0).abs() < 1e-6);
        // b2 shifted by 1 in x: inter 2, union 6 → IoU 1/3; enclosing 3×2 → c² 13; centres 1
        // apart → ρ² 1; same aspect → v 0. CIoU = 1/3 − 1/13 = 0.256410.
        let shifted = ciou(b, [1.0, 0.0, 3.0, 2.0]);
        assert!(
            (shifted - (1.0 / 3.0 - 1.0 / 13.0)).abs() < 1e-5,
            "{shifted}"
        );
        // Disjoint, concentric-free boxes go negative (clamped to 0 by the assigner).
        assert!(ciou(b, [5.0, 5.0, 6.0, 6.0]) < 0.0);
        // Different aspect: b 2×2 vs [0,0,4,2] 4×2: inter 4, union 8 → 0.5; enclosing 4×2 → c² 20;
        // centres (1,1) vs (2,1) → ρ² 1; v = 4/π²·(atan 2 − atan 1)² = 0.041956;
        // α = v/(v − 0.5 + 1) = 0.077417; CIoU = 0.5 − 0.05 − 0.0032481 = 0.446752 (Python, f64).
        let wide = ciou(b, [0.0, 0.0, 4.0, 2.0]);
        assert!((wide - 0.446752).abs() < 1e-4, "{wide}");
    }

    /// A 4×1 row of anchors at x = 0.5 … 3.5 (stride-1 grid), y = 0.5.
    fn row(n: usize) -> Vec<[f32; 2]> {
        (0..n).map(|i| [i as f32 + 0.5, 0.5]).collect()
    }

    #[test]
    fn candidates_are_the_anchors_inside_the_box_and_scores_are_normalised_per_box() {
        let anchors = row(4);
        let gt = GtBox {
            class: 0,
            xyxy: [0.0, 0.0, 2.0, 1.0],
        };
        // Predictions: anchor 0 predicts the box exactly, anchor 1 a box half as wide, anchors 2
        // and 3 (outside the box) the box exactly — they must not be candidates.
        let boxes = [
            [0.0, 0.0, 2.0, 1.0],
            [0.0, 0.0, 1.0, 1.0],
            [0.0, 0.0, 2.0, 1.0],
            [0.0, 0.0, 2.0, 1.0],
        ];
        let scores = [0.25, 0.64, 0.9, 0.9];
        let cfg = AssignerConfig::default();
        let out = cfg.assign(
            Predictions {
                scores: &scores,
                nc: 1,
                boxes: &boxes,
                anchors: &anchors,
            },
            &[gt],
        );
        let got: Vec<usize> = out.positives.iter().map(|p| p.anchor).collect();
        assert_eq!(got, [0, 1]);
        // u0 = 1, t0 = 0.25^0.5 · 1 = 0.5. Anchor 1: IoU 0.5, enclosing 2×1 → c² 5, ρ² 0.25 → 0.05,
        // v = 0.041956, α = 0.077417 → CIoU = 0.446752 (as in the test above);
        // t1 = 0.64^0.5 · 0.446752^6 = 0.0063605. Normalised: s0 = 0.5 · 1 / 0.5 = 1;
        // s1 = 0.0063605 · 1 / 0.5 = 0.012721.
        assert!((out.positives[0].score - 1.0).abs() < 1e-6);
        assert!(
            (out.positives[1].score - 0.012721).abs() < 2e-5,
            "{}",
            out.positives[1].score
        );
    }

    #[test]
    fn top_k_keeps_the_best_aligned_anchors_and_a_shared_anchor_goes_to_the_larger_overlap() {
        let anchors = row(4);
        let cfg = AssignerConfig {
            topk: 1,
            ..Default::default()
        };
        // Box A covers anchors 0-1, box B anchors 1-3. Only anchor 1 predicts a box overlapping
        // either ([1,0,2,1]); the others predict boxes disjoint from the box containing them, so
        // their overlap is clamped to 0. Anchor 1 vs A: CIoU 0.446752 (see above); vs B [1,0,4,1]:
        // IoU 1/3, ρ² 1, c² 10, v = 4/π²(atan 3 − atan 1)² = 0.087124, α = 0.115581 → 0.223264.
        let gts = [
            GtBox {
                class: 0,
                xyxy: [0.0, 0.0, 2.0, 1.0],
            },
            GtBox {
                class: 0,
                xyxy: [1.0, 0.0, 4.0, 1.0],
            },
        ];
        let boxes = [
            [3.0, 0.0, 4.0, 1.0],
            [1.0, 0.0, 2.0, 1.0],
            [0.0, 0.0, 0.1, 1.0],
            [0.0, 0.0, 0.1, 1.0],
        ];
        let out = cfg.assign(
            Predictions {
                scores: &[1.0; 4],
                nc: 1,
                boxes: &boxes,
                anchors: &anchors,
            },
            &gts,
        );
        // Both boxes pick anchor 1; it goes to A (0.4468 > 0.2233) and B ends up with no positive.
        assert_eq!(out.positives.len(), 1);
        assert_eq!((out.positives[0].anchor, out.positives[0].gt), (1, 0));
        // Its target is A's best overlap: t · u_max / t_max = u = 0.446752.
        assert!(
            (out.positives[0].score - 0.446752).abs() < 1e-4,
            "{}",
            out.positives[0].score
        );
    }

    /// Found by a from-scratch run (epoch 11 of 40 panicked here): two boxes claim the same
    /// anchors, every prediction is so far off that all overlaps clamp to 0, and the argmax over
    /// all boxes picks box 0, which does not contain them. Ultralytics assigns them to box 0 with
    /// a target score of 0; so must we, without panicking.
    #[test]
    fn a_shared_anchor_with_zero_overlap_everywhere_goes_to_box_0_with_score_0() {
        let anchors = row(6);
        let cfg = AssignerConfig {
            topk: 2,
            ..Default::default()
        };
        // Box 0 holds anchors 0-1; boxes 1 and 2 both hold anchors 3-4. Every anchor predicts a
        // sliver far from all boxes, so every CIoU is negative and clamps to 0.
        let gts = [
            GtBox {
                class: 0,
                xyxy: [0.0, 0.0, 2.0, 1.0],
            },
            GtBox {
                class: 0,
                xyxy: [3.0, 0.0, 5.0, 1.0],
            },
            GtBox {
                class: 0,
                xyxy: [2.9, 0.0, 5.1, 1.0],
            },
        ];
        let boxes = [[50.0, 50.0, 50.1, 50.1]; 6];
        let out = cfg.assign(
            Predictions {
                scores: &[0.5; 6],
                nc: 1,
                boxes: &boxes,
                anchors: &anchors,
            },
            &gts,
        );
        let got: Vec<(usize, usize)> = out.positives.iter().map(|p| (p.anchor, p.gt)).collect();
        assert_eq!(got, [(0, 0), (1, 0), (3, 0), (4, 0)]);
        assert!(
            out.positives.iter().all(|p| p.score == 0.0),
            "{:?}",
            out.positives
        );
    }

    #[test]
    fn no_boxes_means_all_background() {
        let anchors = row(2);
        let out = AssignerConfig::default().assign(
            Predictions {
                scores: &[0.5; 2],
                nc: 1,
                boxes: &[[0.0; 4]; 2],
                anchors: &anchors,
            },
            &[],
        );
        assert!(out.positives.is_empty());
    }
}
