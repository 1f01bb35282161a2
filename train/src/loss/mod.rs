//! The YOLOv9 / YOLOv8 detection loss (official `utils/loss_tal.py::ComputeLoss`, Ultralytics
//! `utils/loss.py::v8DetectionLoss`; yolov9.md §5):
//!
//! ```text
//! L = (7.5 · L_box + 0.5 · L_cls + 1.5 · L_dfl) · B
//! L_cls = Σ_{anchors, classes} BCE(logit, target_score) / S
//! L_box = Σ_{fg} (1 − CIoU(pred, target)) · w / S          w = Σ_c target_score (per anchor)
//! L_dfl = Σ_{fg} mean_side DFL(logits_side, target_side) · w / S
//! S = max(Σ target_score, 1)
//! ```
//! The assignment runs on detached host copies ([`assigner`]); every term above is a Burn tensor
//! operation, so gradients flow from `L` to the head's maps.

pub mod assigner;

use burn::prelude::*;
use burn::tensor::activation::{log_softmax, sigmoid};
use gazegate_models::{HeadMaps, REG_MAX, anchors, expected_distances};

pub use assigner::{AssignerConfig, Assignment, GtBox, Positive, Predictions, ciou};

/// Loss gains and the assigner (Ultralytics `default.yaml`: box 7.5, cls 0.5, dfl 1.5).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossConfig {
    /// Box (CIoU) gain.
    pub box_gain: f32,
    /// Classification (BCE) gain.
    pub cls_gain: f32,
    /// Distribution focal loss gain.
    pub dfl_gain: f32,
    /// The task-aligned assigner.
    pub assigner: AssignerConfig,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self {
            box_gain: 7.5,
            cls_gain: 0.5,
            dfl_gain: 1.5,
            assigner: AssignerConfig::default(),
        }
    }
}

/// The loss of one batch.
#[derive(Debug, Clone)]
pub struct LossOutput {
    /// `[1]`: the total to back-propagate (gains applied, times the batch size).
    pub total: Tensor<1>,
    /// The three parts without gains and batch factor: box, cls, dfl (what is logged).
    pub parts: LossParts,
    /// Positive anchors found by the assigner over the batch.
    pub positives: usize,
    /// Ground-truth boxes in the batch.
    pub instances: usize,
}

/// The logged loss parts (without gains, as Ultralytics' `loss_items` divided by the gains).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossParts {
    /// CIoU loss.
    pub box_loss: f32,
    /// BCE classification loss.
    pub cls_loss: f32,
    /// Distribution focal loss.
    pub dfl_loss: f32,
}

/// Largest DFL target: `reg_max − 1 − 0.01` = 14.99 (both repositories).
pub const DFL_TARGET_MAX: f32 = REG_MAX as f32 - 1.0 - 0.01;

/// `BCEWithLogits(x, t)` elementwise, in the overflow-free form `max(x, 0) − x·t + ln(1 + e^{−|x|})`.
pub fn bce_with_logits<const D: usize>(logits: Tensor<D>, targets: Tensor<D>) -> Tensor<D> {
    logits.clone().clamp_min(0.0) - logits.clone() * targets + logits.abs().neg().exp().log1p()
}

/// CIoU of matching rows of two `[N, 4]` corner-box tensors, with the aspect weight α computed
/// without gradient (as both references do under `torch.no_grad()`).
pub fn ciou_tensor(b1: Tensor<2>, b2: Tensor<2>) -> Tensor<1> {
    const EPS: f32 = 1e-7;
    let n = b1.dims()[0];
    let col = |t: &Tensor<2>, i: usize| t.clone().narrow(1, i, 1).reshape([n]);
    let (x1a, y1a, x2a, y2a) = (col(&b1, 0), col(&b1, 1), col(&b1, 2), col(&b1, 3));
    let (x1b, y1b, x2b, y2b) = (col(&b2, 0), col(&b2, 1), col(&b2, 2), col(&b2, 3));
    let (w1, h1) = (x2a.clone() - x1a.clone(), y2a.clone() - y1a.clone() + EPS);
    let (w2, h2) = (x2b.clone() - x1b.clone(), y2b.clone() - y1b.clone() + EPS);
    let iw = (x2a.clone().min_pair(x2b.clone()) - x1a.clone().max_pair(x1b.clone())).clamp_min(0.0);
    let ih = (y2a.clone().min_pair(y2b.clone()) - y1a.clone().max_pair(y1b.clone())).clamp_min(0.0);
    let inter = iw * ih;
    let union = w1.clone() * h1.clone() + w2.clone() * h2.clone() - inter.clone() + EPS;
    let iou = inter / union;
    let cw = x2a.clone().max_pair(x2b.clone()) - x1a.clone().min_pair(x1b.clone());
    let ch = y2a.clone().max_pair(y2b.clone()) - y1a.clone().min_pair(y1b.clone());
    let c2 = cw.square() + ch.square() + EPS;
    let rho2 = ((x1b + x2b - x1a - x2a).square() + (y1b + y2b - y1a - y2a).square()) / 4.0;
    let v = ((w2 / h2).atan() - (w1 / h1).atan()).square()
        * (4.0 / (std::f32::consts::PI * std::f32::consts::PI));
    let alpha = (v.clone() / (v.clone() - iou.clone() + (1.0 + EPS))).detach();
    iou - (rho2 / c2 + v * alpha)
}

/// Distribution focal loss (Li et al. 2020, arXiv 2006.04388) per row, averaged over the four
/// sides: for a target distance y with ℓ = ⌊y⌋,
/// `DFL = −((ℓ + 1 − y) · log p_ℓ + (y − ℓ) · log p_{ℓ+1})`.
///
/// # Shapes
/// `logits = [N, 4, REG_MAX]`, `targets = [N][4]` (grid units, already clamped) → `[N]`.
pub fn dfl_loss(logits: Tensor<3>, targets: &[[f32; 4]]) -> Tensor<1> {
    let [n, sides, bins] = logits.dims();
    let device = logits.device();
    // The two-bin soft target as a weight over bins, so the loss is one weighted log-softmax sum.
    let mut weights = vec![0f32; n * sides * bins];
    for (i, t) in targets.iter().enumerate() {
        for (s, &y) in t.iter().enumerate() {
            let left = (y.floor() as usize).min(bins - 2);
            let wl = (left + 1) as f32 - y;
            let base = (i * sides + s) * bins;
            weights[base + left] = wl;
            weights[base + left + 1] = 1.0 - wl;
        }
    }
    let w = Tensor::<3>::from_data(TensorData::new(weights, [n, sides, bins]), &device);
    (log_softmax(logits, 2) * w)
        .sum_dim(2)
        .neg()
        .mean_dim(1)
        .reshape([n])
}

impl LossConfig {
    /// The loss of a batch.
    ///
    /// `targets`: rows `[batch_index, class, cx, cy, w, h]` normalised to the input, as the
    /// loader's [`gazegate_dataset::Batch`] has them. `input_hw`: the network input size.
    ///
    /// # Shapes
    /// `maps.boxes[i] = [B, 4·16, H/s, W/s]`, `maps.classes[i] = [B, nc, H/s, W/s]`.
    pub fn compute(
        &self,
        maps: &HeadMaps,
        targets: &[[f32; 6]],
        input_hw: [usize; 2],
    ) -> LossOutput {
        let (box_logits, cls_logits) = maps.flat();
        let [b, nc, a] = cls_logits.dims();
        let device = box_logits.device();
        let shapes = maps.shapes();

        // Predicted boxes (grid units of their level): expectation over the 16 bins, dist2bbox.
        let (points, strides) = anchors(&shapes, &device);
        let dist = expected_distances(box_logits.clone());
        let mut sides = dist.chunk(2, 1);
        let rb = sides.pop().expect("rb");
        let lt = sides.pop().expect("lt");
        let pred_xyxy = Tensor::cat(vec![points.clone() - lt, points.clone() + rb], 1); // [B, 4, A]

        // Host copies for the assigner (pixels).
        let host = |t: Tensor<3>| {
            t.detach()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("f32 data")
        };
        let pred_host = host(pred_xyxy.clone());
        let score_host = host(sigmoid(cls_logits.clone()));
        let point_host = host(points);
        let stride_host = host(strides);
        let anchor_grid: Vec<[f32; 2]> =
            (0..a).map(|i| [point_host[i], point_host[a + i]]).collect();
        let anchor_px: Vec<[f32; 2]> = (0..a)
            .map(|i| {
                [
                    anchor_grid[i][0] * stride_host[i],
                    anchor_grid[i][1] * stride_host[i],
                ]
            })
            .collect();

        let [ih, iw] = input_hw;
        let mut gts: Vec<Vec<GtBox>> = vec![Vec::new(); b];
        for t in targets {
            let (img, class) = (t[0] as usize, t[1] as usize);
            let (cx, cy, w, h) = (
                t[2] * iw as f32,
                t[3] * ih as f32,
                t[4] * iw as f32,
                t[5] * ih as f32,
            );
            if img < b && class < nc {
                gts[img].push(GtBox {
                    class,
                    xyxy: [cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0],
                });
            }
        }
        let instances = gts.iter().map(Vec::len).sum();

        let mut target_scores = vec![0f32; b * nc * a];
        let mut fg_index: Vec<i64> = Vec::new();
        let mut fg_box: Vec<f32> = Vec::new(); // grid units
        let mut fg_weight: Vec<f32> = Vec::new();
        let mut fg_dist: Vec<[f32; 4]> = Vec::new();
        for (img, boxes) in gts.iter().enumerate() {
            let pb = &pred_host[img * 4 * a..(img + 1) * 4 * a];
            let pred_px: Vec<[f32; 4]> = (0..a)
                .map(|i| {
                    let s = stride_host[i];
                    [
                        pb[i] * s,
                        pb[a + i] * s,
                        pb[2 * a + i] * s,
                        pb[3 * a + i] * s,
                    ]
                })
                .collect();
            let scores = &score_host[img * nc * a..(img + 1) * nc * a];
            let assignment = self.assigner.assign(
                Predictions {
                    scores,
                    nc,
                    boxes: &pred_px,
                    anchors: &anchor_px,
                },
                boxes,
            );
            for p in assignment.positives {
                let g = boxes[p.gt];
                target_scores[img * nc * a + g.class * a + p.anchor] = p.score;
                let s = stride_host[p.anchor];
                let t = g.xyxy.map(|v| v / s);
                let [ax, ay] = anchor_grid[p.anchor];
                fg_index.push((img * a + p.anchor) as i64);
                fg_box.extend_from_slice(&t);
                fg_weight.push(p.score);
                fg_dist.push(
                    [ax - t[0], ay - t[1], t[2] - ax, t[3] - ay]
                        .map(|d| d.clamp(0.0, DFL_TARGET_MAX)),
                );
            }
        }
        let score_sum = target_scores.iter().sum::<f32>().max(1.0);
        let positives = fg_index.len();

        let ts = Tensor::<3>::from_data(TensorData::new(target_scores, [b, nc, a]), &device);
        let cls = bce_with_logits(cls_logits, ts).sum() / score_sum;
        let (box_loss, dfl) = if positives > 0 {
            let idx = Tensor::<1, Int>::from_data(TensorData::new(fg_index, [positives]), &device);
            let weight = Tensor::<1>::from_data(TensorData::new(fg_weight, [positives]), &device);
            let target = Tensor::<2>::from_data(TensorData::new(fg_box, [positives, 4]), &device);
            let pred = pred_xyxy
                .swap_dims(1, 2)
                .reshape([b * a, 4])
                .select(0, idx.clone());
            let iou = ciou_tensor(pred, target);
            let box_loss = ((iou.neg() + 1.0) * weight.clone()).sum() / score_sum;
            let logits = box_logits
                .swap_dims(1, 2)
                .reshape([b * a, 4 * REG_MAX])
                .select(0, idx)
                .reshape([positives, 4, REG_MAX]);
            let dfl = (dfl_loss(logits, &fg_dist) * weight).sum() / score_sum;
            (box_loss, dfl)
        } else {
            (
                Tensor::<1>::zeros([1], &device),
                Tensor::<1>::zeros([1], &device),
            )
        };
        let scalar = |t: &Tensor<1>| {
            t.clone()
                .detach()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("f32 data")[0]
        };
        let parts = LossParts {
            box_loss: scalar(&box_loss),
            cls_loss: scalar(&cls),
            dfl_loss: scalar(&dfl),
        };
        let total =
            (box_loss * self.box_gain + cls * self.cls_gain + dfl * self.dfl_gain) * b as f32;
        LossOutput {
            total,
            parts,
            positives,
            instances,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dev() -> Device {
        Device::flex()
    }

    fn values(t: Tensor<1>) -> Vec<f32> {
        t.into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()
    }

    #[test]
    fn bce_matches_the_textbook_formula_including_large_logits() {
        let x = Tensor::<1>::from_floats([0.0, 2.0, -3.0, 100.0, -100.0], &dev());
        let t = Tensor::<1>::from_floats([0.5, 1.0, 0.0, 0.0, 1.0], &dev());
        let got = values(bce_with_logits(x, t));
        // −t·ln σ(x) − (1−t)·ln(1−σ(x)): x=0 → ln 2 = 0.693147; x=2,t=1 → ln(1+e^−2) = 0.126928;
        // x=−3,t=0 → ln(1+e^−3) = 0.048587; x=100,t=0 → 100; x=−100,t=1 → 100.
        let want = [std::f32::consts::LN_2, 0.126928, 0.048587, 100.0, 100.0];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-4, "{got:?}");
        }
    }

    #[test]
    fn ciou_tensor_agrees_with_the_host_ciou_and_is_differentiable() {
        let device = dev().autodiff();
        let pred = Tensor::<2>::from_floats([[0.0, 0.0, 2.0, 2.0], [0.0, 0.0, 4.0, 2.0]], &device)
            .require_grad();
        let target =
            Tensor::<2>::from_floats([[1.0, 0.0, 3.0, 2.0], [0.0, 0.0, 2.0, 2.0]], &device);
        let c = ciou_tensor(pred.clone(), target);
        let got = values(c.clone().inner());
        // 1/3 − 1/13 = 0.256410 and 0.446752 (hand values in assigner::tests).
        assert!(
            (got[0] - 0.256410).abs() < 1e-5 && (got[1] - 0.446752).abs() < 1e-4,
            "{got:?}"
        );
        let grads = c.sum().backward();
        let g = pred
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_into_vec::<f32>()
            .unwrap();
        // Moving box 0 right (x1, x2 += δ) towards its target raises CIoU: d/dx1 + d/dx2 > 0.
        assert!(g[0] + g[2] > 0.0, "{g:?}");
    }

    #[test]
    fn dfl_is_the_two_bin_cross_entropy() {
        // Uniform logits: every bin has log p = −ln 16, so DFL = ln 16 = 2.772589 for any target.
        let l = Tensor::<3>::zeros([1, 4, REG_MAX], &dev());
        let got = values(dfl_loss(l, &[[0.0, 3.5, 7.25, DFL_TARGET_MAX]]));
        assert!((got[0] - 16f32.ln()).abs() < 1e-5, "{got:?}");
        // Logits with bin 3 at +10: p3 ≈ e^10/(e^10+15) = 0.999319, log p3 = −0.000681,
        // log p_other = −10.000681. Target 3.0 on every side → loss 0.000681.
        // Target 3.25 → 0.75·0.000681 + 0.25·10.000681 = 2.500681.
        let mut v = vec![0f32; 4 * REG_MAX];
        for s in 0..4 {
            v[s * REG_MAX + 3] = 10.0;
        }
        let peaked = Tensor::<3>::from_data(TensorData::new(v, [1, 4, REG_MAX]), &dev());
        let at3 = values(dfl_loss(peaked.clone(), &[[3.0; 4]]));
        let at325 = values(dfl_loss(peaked, &[[3.25; 4]]));
        assert!((at3[0] - 0.000681).abs() < 2e-5, "{at3:?}");
        assert!((at325[0] - 2.500681).abs() < 1e-4, "{at325:?}");
    }

    #[test]
    fn the_loss_of_an_empty_batch_is_classification_only_and_of_a_box_has_positives() {
        let device = dev();
        let nc = 2;
        // 64×64 input: levels 8×8, 4×4, 2×2 (84 anchors). Zero maps: uniform DFL (each side 7.5
        // grid units), class logits 0 (σ = 0.5).
        let zeros = |c: usize| {
            [8, 4, 2]
                .iter()
                .map(|&s| Tensor::<4>::zeros([1, c, s, s], &device))
                .collect()
        };
        let maps = HeadMaps {
            boxes: zeros(64),
            classes: zeros(nc),
        };
        let empty = LossConfig::default().compute(&maps, &[], [64, 64]);
        // No targets: L_cls = 84·2·ln 2 / max(0, 1) = 116.4487; box and dfl 0; total 0.5 · that.
        assert!(
            (empty.parts.cls_loss - 168.0 * std::f32::consts::LN_2).abs() < 1e-2,
            "{:?}",
            empty.parts
        );
        assert_eq!(empty.positives, 0);
        assert_eq!((empty.parts.box_loss, empty.parts.dfl_loss), (0.0, 0.0));
        let total = values(empty.total)[0];
        assert!((total - 0.5 * 168.0 * std::f32::consts::LN_2).abs() < 1e-2);

        // One box covering the middle of the image: the assigner finds positives (at most 10),
        // the box loss is finite and positive.
        let out = LossConfig::default().compute(&maps, &[[0.0, 1.0, 0.5, 0.5, 0.6, 0.6]], [64, 64]);
        assert!(
            out.positives > 0 && out.positives <= 10,
            "{}",
            out.positives
        );
        assert_eq!(out.instances, 1);
        assert!(out.parts.box_loss > 0.0 && out.parts.box_loss.is_finite());
        assert!(out.parts.dfl_loss > 0.0 && out.parts.dfl_loss.is_finite());
    }
}
