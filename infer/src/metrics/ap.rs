//! Average precision and the precision / recall / F1 curves over confidence, following
//! Ultralytics `utils/metrics.py` (`ap_per_class`, `compute_ap` with `method="interp"`, `smooth`;
//! `shared/design/yolov9.md` §7.3). Everything is in `f64`, as numpy computes it.

use super::matching::IOU_THRESHOLDS;

/// Points of the curves over confidence: `linspace(0, 1, 1000)` as Ultralytics.
pub const CURVE_POINTS: usize = 1000;

/// Recall points of the COCO-style interpolated AP: `linspace(0, 1, 101)`.
pub const AP_RECALL_POINTS: usize = 101;

/// Width of the box filter applied to the mean F1 curve before its argmax, as a fraction of the
/// curve (Ultralytics `smooth(f1_curve.mean(0), 0.1)`).
pub const F1_SMOOTHING_FRACTION: f64 = 0.1;

/// Ultralytics' `eps` in recall and F1 denominators.
const EPS: f64 = 1e-16;

/// `numpy.linspace(0, 1, n)`.
pub fn linspace01(n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![0.0],
        _ => (0..n).map(|k| k as f64 / (n - 1) as f64).collect(),
    }
}

/// `numpy.interp(x, xp, fp, left, right)` for one `x`: piecewise-linear through `(xp, fp)`,
/// `xp` non-decreasing; `left` below `xp[0]`, `right` above the last point. With repeated `xp`
/// values the last of them is used, as numpy's search does.
pub fn interp(x: f64, xp: &[f64], fp: &[f64], left: f64, right: f64) -> f64 {
    debug_assert_eq!(xp.len(), fp.len());
    let n = xp.len();
    if n == 0 {
        return f64::NAN;
    }
    if x < xp[0] {
        return left;
    }
    if x > xp[n - 1] {
        return right;
    }
    if x == xp[n - 1] {
        return fp[n - 1];
    }
    // Largest j with xp[j] <= x; then x < xp[j + 1].
    let j = xp.partition_point(|&v| v <= x) - 1;
    let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
    slope * (x - xp[j]) + fp[j]
}

/// Where the precision-recall curve ends beyond the highest recall a class reaches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum ApConvention {
    /// Ultralytics 8.4.x (`compute_ap` appends `(r_max, 0)` before `(1, 0)`): precision drops to
    /// 0 at the highest recall reached, so recall never reached earns nothing.
    #[default]
    ReachedRecall,
    /// Ultralytics up to 8.3.x and the official YOLOv9 repository (appends only `(1, 0)`): the
    /// interpolation ramps linearly from the last point to `(1, 0)`, crediting recall never
    /// reached. Gives higher AP (by about 0.004 mAP50 / 0.012 mAP50-95 on a real set).
    Legacy,
    /// pycocotools' `COCOeval`: COCO's matching ([`super::match_predictions_coco`]) and AP as
    /// the mean of the precision envelope at 101 recall steps (each the envelope at the first
    /// detection whose recall reaches the step, 0 past the highest recall).
    Coco,
}

/// AP from one class's recall and precision at each detection (highest confidence first):
/// sentinels per `convention`, the precision envelope (running maximum from the right),
/// precision interpolated at 101 recall points and integrated with the trapezoidal rule.
/// Ultralytics `compute_ap(..., method="interp")`.
///
/// ```text
/// mrec = [0, recall..., (r_max,) 1]      mpre = [1, precision..., (0,) 0]
/// AP   = trapz(interp(linspace(0, 1, 101), mrec, envelope(mpre)), linspace(0, 1, 101))
/// ```
///
/// Returns the AP and the envelope curve `(mrec, mpre)`.
pub fn compute_ap(
    recall: &[f64],
    precision: &[f64],
    convention: ApConvention,
) -> (f64, Vec<f64>, Vec<f64>) {
    if convention == ApConvention::Coco {
        return coco_ap(recall, precision);
    }
    let mut mrec = Vec::with_capacity(recall.len() + 3);
    mrec.push(0.0);
    mrec.extend_from_slice(recall);
    let mut mpre = Vec::with_capacity(precision.len() + 3);
    mpre.push(1.0);
    mpre.extend_from_slice(precision);
    if convention == ApConvention::ReachedRecall {
        mrec.push(recall.last().copied().unwrap_or(1.0));
        mpre.push(0.0);
    }
    mrec.push(1.0);
    mpre.push(0.0);
    for i in (0..mpre.len() - 1).rev() {
        mpre[i] = mpre[i].max(mpre[i + 1]);
    }
    let x = linspace01(AP_RECALL_POINTS);
    let y: Vec<f64> = x
        .iter()
        .map(|&r| interp(r, &mrec, &mpre, mpre[0], mpre[mpre.len() - 1]))
        .collect();
    let ap = x
        .windows(2)
        .zip(y.windows(2))
        .map(|(xs, ys)| (xs[1] - xs[0]) * (ys[0] + ys[1]) / 2.0)
        .sum();
    (ap, mrec, mpre)
}

/// `COCOeval.accumulate`'s AP of one class: the envelope of the precision, then its mean at the
/// recall steps 0, 0.01, ..., 1, each read at the first detection whose recall reaches it
/// (`searchsorted(recall, step, 'left')`), 0 where none does.
fn coco_ap(recall: &[f64], precision: &[f64]) -> (f64, Vec<f64>, Vec<f64>) {
    let mut envelope = precision.to_vec();
    for i in (0..envelope.len().saturating_sub(1)).rev() {
        envelope[i] = envelope[i].max(envelope[i + 1]);
    }
    let steps = linspace01(AP_RECALL_POINTS);
    let sum: f64 = steps
        .iter()
        .map(|&r| recall.partition_point(|&x| x < r))
        .map(|i| envelope.get(i).copied().unwrap_or(0.0))
        .sum();
    (sum / steps.len() as f64, recall.to_vec(), envelope)
}

/// Ultralytics `smooth(y, f)`: a box filter of `round(len * f * 2) // 2 + 1` taps, the ends
/// padded with the first and last values, same length out. For the 1000-point F1 curve that is
/// 101 taps; when the formula gives an even count (some short inputs) Ultralytics' output is one
/// longer than its input, and we use the next odd count instead so lengths always agree.
pub fn smooth(y: &[f64], fraction: f64) -> Vec<f64> {
    if y.is_empty() {
        return Vec::new();
    }
    // Python's round() rounds halves to even.
    let taps = ((y.len() as f64 * fraction * 2.0).round_ties_even() as usize) / 2 + 1;
    let half = taps / 2;
    let at = |i: isize| y[i.clamp(0, y.len() as isize - 1) as usize];
    (0..y.len() as isize)
        .map(|i| (i - half as isize..=i + half as isize).map(at).sum::<f64>() / taps as f64)
        .collect()
}

/// One scored prediction of the whole data set.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Scored {
    pub score: f32,
    pub class: usize,
    pub tp: super::TruePositives,
}

/// Per-class curves and APs over a data set, for the classes that have ground truth.
#[derive(Debug, Clone)]
pub(crate) struct ApPerClass {
    /// Classes with at least one GT instance, ascending.
    pub classes: Vec<usize>,
    /// GT instances of each of those classes.
    pub instances: Vec<usize>,
    /// `[class][threshold]` AP.
    pub ap: Vec<[f64; 10]>,
    /// Precision over confidence, `[class][CURVE_POINTS]`.
    pub precision: Vec<Vec<f64>>,
    /// Recall over confidence.
    pub recall: Vec<Vec<f64>>,
    /// F1 over confidence.
    pub f1: Vec<Vec<f64>>,
    /// Precision over recall at IoU 0.5 (the envelope), `[class][CURVE_POINTS]`.
    pub precision_at_recall: Vec<Vec<f64>>,
    /// Index into the confidence grid that maximizes the smoothed mean F1.
    pub best: usize,
}

/// Ultralytics `ap_per_class`: `predictions` of the whole data set and the GT instance count of
/// every class (`instances[c]`).
pub(crate) fn ap_per_class(
    predictions: &mut [Scored],
    instances: &[usize],
    convention: ApConvention,
) -> ApPerClass {
    // Highest confidence first; a stable sort keeps data-set order among ties.
    predictions.sort_by(|a, b| b.score.total_cmp(&a.score));
    let grid = linspace01(CURVE_POINTS);
    let classes: Vec<usize> = (0..instances.len()).filter(|&c| instances[c] > 0).collect();
    let mut out = ApPerClass {
        instances: classes.iter().map(|&c| instances[c]).collect(),
        ap: vec![[0.0; 10]; classes.len()],
        precision: vec![vec![0.0; CURVE_POINTS]; classes.len()],
        recall: vec![vec![0.0; CURVE_POINTS]; classes.len()],
        f1: Vec::new(),
        precision_at_recall: Vec::new(),
        best: 0,
        classes,
    };
    for (ci, &c) in out.classes.iter().enumerate() {
        let n_gt = instances[c] as f64;
        // -conf, ascending, for numpy's interp; cumulative TP per threshold.
        let mut neg_conf = Vec::new();
        let mut recall: [Vec<f64>; 10] = Default::default();
        let mut precision: [Vec<f64>; 10] = Default::default();
        let mut tpc = [0usize; 10];
        for (k, p) in predictions.iter().filter(|p| p.class == c).enumerate() {
            neg_conf.push(-(p.score as f64));
            for t in 0..IOU_THRESHOLDS.len() {
                tpc[t] += p.tp.at(t) as usize;
                let fpc = k + 1 - tpc[t];
                recall[t].push(tpc[t] as f64 / (n_gt + EPS));
                precision[t].push(tpc[t] as f64 / (tpc[t] + fpc) as f64);
            }
        }
        if neg_conf.is_empty() {
            // GT but no predictions: curves stay 0 and AP 0 (Ultralytics `continue`).
            out.precision_at_recall.push(vec![0.0; CURVE_POINTS]);
            continue;
        }
        let (last_r, last_p) = (
            recall[0][recall[0].len() - 1],
            precision[0][precision[0].len() - 1],
        );
        for (k, &x) in grid.iter().enumerate() {
            out.recall[ci][k] = interp(-x, &neg_conf, &recall[0], 0.0, last_r);
            out.precision[ci][k] = interp(-x, &neg_conf, &precision[0], 1.0, last_p);
        }
        for t in 0..IOU_THRESHOLDS.len() {
            let (ap, mrec, mpre) = compute_ap(&recall[t], &precision[t], convention);
            out.ap[ci][t] = ap;
            if t == 0 {
                let (l, r) = (mpre[0], mpre[mpre.len() - 1]);
                out.precision_at_recall.push(
                    grid.iter()
                        .map(|&x| interp(x, &mrec, &mpre, l, r))
                        .collect(),
                );
            }
        }
    }
    out.f1 = out
        .precision
        .iter()
        .zip(&out.recall)
        .map(|(p, r)| {
            p.iter()
                .zip(r)
                .map(|(&p, &r)| 2.0 * p * r / (p + r + EPS))
                .collect()
        })
        .collect();
    if !out.classes.is_empty() {
        let mean_f1: Vec<f64> = (0..CURVE_POINTS)
            .map(|k| out.f1.iter().map(|f| f[k]).sum::<f64>() / out.f1.len() as f64)
            .collect();
        let smoothed = smooth(&mean_f1, F1_SMOOTHING_FRACTION);
        // First maximum, as numpy's argmax.
        out.best = smoothed
            .iter()
            .enumerate()
            .fold(0, |best, (k, &v)| if v > smoothed[best] { k } else { best });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn interp_matches_numpy() {
        // np.interp([-1, 0, 0.5, 1, 1.5, 2, 3], [0, 1, 1, 2], [0, 10, 20, 30], left=-5, right=99)
        //   -> [-5, 0, 5, 20, 25, 30, 99]
        let (xp, fp) = ([0.0, 1.0, 1.0, 2.0], [0.0, 10.0, 20.0, 30.0]);
        let got: Vec<f64> = [-1.0, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0]
            .iter()
            .map(|&x| interp(x, &xp, &fp, -5.0, 99.0))
            .collect();
        assert_eq!(got, vec![-5.0, 0.0, 5.0, 20.0, 25.0, 30.0, 99.0]);
    }

    use ApConvention::{Legacy, ReachedRecall};

    #[test]
    fn ap_of_a_perfect_ranking_is_0_995() {
        // recall 0.5, 1.0 at precision 1, 1. np.interp at r = 1 takes the last of the repeated
        // recall-1 points, whose precision is the 0 sentinel, so y = 1 on 0.00..0.99 and 0 at 1.00:
        // trapz = 0.99 + 0.01 * (1 + 0) / 2 = 0.995 in both conventions (Ultralytics reports 0.995
        // mAP50 for perfect predictions).
        for c in [ReachedRecall, Legacy] {
            let (ap, _, _) = compute_ap(&[0.5, 1.0], &[1.0, 1.0], c);
            assert!(close(ap, 0.995, 1e-12), "{c:?}: {ap}");
        }
    }

    #[test]
    fn ap_of_half_recall_at_full_precision() {
        // recall 0.5 at precision 1, then nothing.
        // Legacy: mrec [0, 0.5, 1], envelope [1, 1, 0]: 1 up to r = 0.5, then a ramp to 0 at
        //   r = 1: trapz = 0.5 + 0.5 * 0.5 = 0.75.
        // ReachedRecall: mrec [0, 0.5, 0.5, 1], envelope [1, 1, 0, 0]: 1 on r = 0.00..0.49, 0 from
        //   r = 0.50 (last of the repeated 0.5s): trapz = 0.49 + 0.01 * (1 + 0) / 2 = 0.495.
        let (ap, _, _) = compute_ap(&[0.5], &[1.0], Legacy);
        assert!(close(ap, 0.75, 1e-12), "{ap}");
        let (ap, _, _) = compute_ap(&[0.5], &[1.0], ReachedRecall);
        assert!(close(ap, 0.495, 1e-12), "{ap}");
    }

    #[test]
    fn ap_uses_the_precision_envelope() {
        // Detections FP then TP with 1 GT: recall [0, 1], precision [0, 0.5]. Legacy: mrec [0, 0,
        // 1, 1], mpre [1, 0, 0.5, 0] -> envelope [1, 0.5, 0.5, 0]; interp at r = 0 is the last of
        // the repeated 0s -> 0.5, at r = 1 the last of the 1s -> 0. trapz = 0.5 * 0.99 + (0.5 + 0)
        // / 2 * 0.01 = 0.4975 (same with ReachedRecall: r_max = 1).
        for c in [ReachedRecall, Legacy] {
            let (ap, _, _) = compute_ap(&[0.0, 1.0], &[0.0, 0.5], c);
            assert!(close(ap, 0.4975, 1e-12), "{c:?}: {ap}");
        }
    }

    #[test]
    fn smoothing_is_a_padded_box_filter_of_a_tenth_of_the_curve() {
        // 1000 points, f = 0.1: round(1000 * 0.1 * 2) // 2 + 1 = 101 taps (Ultralytics `smooth`),
        // so a spike of 101 at index 500 spreads to 1.0 over indices 450..=550.
        let mut y = vec![0.0; 1000];
        y[500] = 101.0;
        let s = smooth(&y, 0.1);
        assert_eq!(s.len(), 1000);
        assert!(
            close(s[450], 1.0, 1e-12)
                && close(s[550], 1.0, 1e-12)
                && s[449] == 0.0
                && s[551] == 0.0
        );
        // Ends padded with the edge value: a constant stays constant, and a step at the start
        // averages the padding: s[0] = (50 * y[0] + y[0..=50]) / 101 with y = 1 at index 0 only
        // -> 51 / 101.
        assert!(
            smooth(&[3.0; 1000], 0.1)
                .iter()
                .all(|&v| close(v, 3.0, 1e-12))
        );
        let mut step = vec![0.0; 1000];
        step[0] = 1.0;
        assert!(close(smooth(&step, 0.1)[0], 51.0 / 101.0, 1e-12));
    }
}
