//! Hand-built data sets with answers worked out in the comments (Ultralytics' rules, see the
//! module docs). Scores are exact binary fractions so that `f32 -> f64` adds no error; the
//! tolerance 1e-9 only absorbs `f64` rounding.

use super::*;
use gazegate_dataset::XyxyPx;

const TOL: f64 = 1e-9;

fn b(x: f32) -> XyxyPx {
    XyxyPx {
        x1: x,
        y1: 0.0,
        x2: x + 10.0,
        y2: 10.0,
    }
}

fn det(x: f32, score: f32, class: usize) -> Detection {
    Detection {
        bbox: b(x),
        score,
        class,
    }
}

fn gt(x: f32, class: usize) -> GroundTruth {
    GroundTruth { bbox: b(x), class }
}

fn names(n: usize) -> Vec<String> {
    (0..n).map(|c| format!("class{c}")).collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= TOL
}

macro_rules! assert_close {
    ($a:expr, $b:expr) => {
        assert!(
            close($a, $b),
            "{} = {} but expected {}",
            stringify!($a),
            $a,
            $b
        )
    };
}

/// Grid index -> confidence.
fn conf_at(k: usize) -> f64 {
    k as f64 / 999.0
}

#[test]
fn perfect_detections_score_one_except_ap_which_is_0_995() {
    // Every GT found exactly, no extra box. Class 0 scores 0.875 and 0.625, class 1 0.75: F1 = 1
    // for every confidence up to 0.625, so the smoothed mean F1 is flat there and its first
    // maximum is index 0 (confidence 0). AP = 0.995 (see `ap::tests`).
    let mut m = DetectionMetrics::new(names(2));
    m.add(
        &[det(0.0, 0.875, 0), det(50.0, 0.75, 1)],
        &[gt(0.0, 0), gt(50.0, 1)],
    )
    .unwrap();
    m.add(&[det(0.0, 0.625, 0)], &[gt(0.0, 0)]).unwrap();
    let r = m.finish();
    assert_eq!((r.images, r.instances), (2, 3));
    assert_eq!(r.best_confidence, 0.0);
    for c in &r.classes {
        assert_eq!((c.precision, c.recall, c.f1), (1.0, 1.0, 1.0), "{}", c.name);
        assert!(c.ap.iter().all(|&ap| close(ap, 0.995)), "{:?}", c.ap);
        assert_eq!(c.false_positives, 0);
    }
    assert_eq!(
        (
            r.classes[0].images,
            r.classes[0].instances,
            r.classes[0].true_positives
        ),
        (2, 2, 2)
    );
    assert_eq!(
        (r.mean.precision, r.mean.recall, r.mean.f1),
        (1.0, 1.0, 1.0)
    );
    assert_close!(r.mean.map50, 0.995);
    assert_close!(r.mean.map50_95, 0.995);
    assert_close!(r.mean.fitness, 0.995);
    assert_eq!(
        r.confusion.counts,
        vec![vec![2, 0, 0], vec![0, 1, 0], vec![0, 0, 0]]
    );
}

#[test]
fn a_missed_box_halves_recall() {
    // 2 GT, 1 exact prediction: R = 0.5, P = 1, F1 = 2 * 0.5 / 1.5 = 2/3. AP at every IoU:
    // 0.495 (8.4 convention), 0.75 (legacy), see `ap::tests`.
    let mut m = DetectionMetrics::new(names(1));
    m.add(&[det(0.0, 0.875, 0)], &[gt(0.0, 0), gt(50.0, 0)])
        .unwrap();
    let r = m.finish();
    let c = &r.classes[0];
    assert_eq!((c.precision, c.recall), (1.0, 0.5));
    assert_close!(c.f1, 2.0 / 3.0);
    assert_eq!((c.true_positives, c.false_positives), (1, 0));
    assert_close!(r.mean.map50, 0.495);
    assert_close!(r.mean.map50_95, 0.495);
    assert_eq!(r.confusion.counts, vec![vec![1, 0], vec![1, 0]]);
    let legacy = m.clone().with_convention(ApConvention::Legacy).finish();
    assert_close!(legacy.mean.map50_95, 0.75);
}

#[test]
fn a_duplicate_is_a_false_positive_and_moves_the_best_confidence() {
    // 1 GT; an exact box at 0.875 (TP) and a duplicate at 0.625 (FP at every IoU).
    // AP: recall [1, 1], precision [1, 0.5] -> envelope 1 up to recall 1 -> 0.995.
    // Curves: R = 1 for conf < 0.875, 0 above; P = 0.5 up to 0.625, then linear to 1 at 0.875.
    // F1 rises from 2/3 to ~1 at 0.875 and drops to 0 after it. The 101-tap window first takes in
    // a 0 at centre 825 (index 875 = conf 0.8759 > 0.875), so the smoothed maximum is at 824:
    // conf 824/999; there P = 0.5 + 0.5 * (conf - 0.625) / 0.25, R = 1, F1 = 2P / (1 + P).
    let mut m = DetectionMetrics::new(names(1));
    m.add(&[det(1.0, 0.625, 0), det(0.0, 0.875, 0)], &[gt(0.0, 0)])
        .unwrap();
    let r = m.finish();
    let best = conf_at(824);
    assert_close!(r.best_confidence, best);
    let p = 0.5 + 0.5 * (best - 0.625) / 0.25;
    let c = &r.classes[0];
    assert_close!(c.precision, p);
    assert_close!(c.recall, 1.0);
    assert_close!(c.f1, 2.0 * p / (1.0 + p));
    assert_close!(c.ap50, 0.995);
    assert_close!(c.ap50_95, 0.995);
    // round(1 / 0.8997 - 1) = 0 false positives at that confidence.
    assert_eq!((c.true_positives, c.false_positives), (1, 0));
    assert_eq!(r.confusion.counts, vec![vec![1, 1], vec![0, 0]]);
}

#[test]
fn a_wrong_class_scores_zero_and_the_class_without_labels_is_left_out() {
    // GT class 0, prediction class 1 on the same box. Class 0: GT but no prediction -> P = R =
    // AP = 0. Class 1 has no GT: left out of the table and the means (Ultralytics).
    let mut m = DetectionMetrics::new(names(2));
    m.add(&[det(0.0, 0.875, 1)], &[gt(0.0, 0)]).unwrap();
    let r = m.finish();
    assert_eq!(r.classes.len(), 1);
    assert_eq!(r.classes_without_labels, vec![1]);
    let c = &r.classes[0];
    assert_eq!(
        (c.class, c.precision, c.recall, c.f1, c.ap50, c.ap50_95),
        (0, 0.0, 0.0, 0.0, 0.0, 0.0)
    );
    assert_eq!((r.mean.map50, r.mean.f1), (0.0, 0.0));
    // predicted class 1, true class 0
    assert_eq!(
        r.confusion.counts,
        vec![vec![0, 0, 0], vec![1, 0, 0], vec![0, 0, 0]]
    );
}

#[test]
fn crowded_boxes_are_scored_per_iou_threshold() {
    // GTs at x = 0 and 6. A (x = 1, 0.5) has IoU 0.818 with GT0; B (x = 4, 0.875) has IoU 0.667
    // with GT1 (see `matching::tests`). In score order [B, A]:
    // - IoU 0.50-0.65 (4 thresholds): both TP -> recall [0.5, 1], precision [1, 1] -> 0.995.
    // - IoU 0.70-0.80 (3): [FP, TP] -> recall [0, 0.5], precision [0, 0.5]. 8.4: mrec
    //   [0, 0, 0.5, 0.5, 1], envelope [1, 0.5, 0.5, 0, 0] -> 0.5 on r = 0.00..0.49, 0 from 0.50:
    //   trapz = 0.01 * (49 * 0.5 + 0.25) = 0.2475. Legacy: 0.5 up to r = 0.5, ramp to 0 at 1:
    //   0.25 + 0.125 = 0.375.
    // - IoU 0.85-0.95 (3): no TP -> 0.
    // AP50-95 = (4 * 0.995 + 3 * 0.2475) / 10 = 0.47225; legacy (3.98 + 3 * 0.375) / 10 = 0.5105.
    let mut m = DetectionMetrics::new(names(1));
    m.add(
        &[det(1.0, 0.5, 0), det(4.0, 0.875, 0)],
        &[gt(0.0, 0), gt(6.0, 0)],
    )
    .unwrap();
    let r = m.finish();
    let ap = r.classes[0].ap;
    let expected = [
        0.995, 0.995, 0.995, 0.995, 0.2475, 0.2475, 0.2475, 0.0, 0.0, 0.0,
    ];
    assert!(ap.iter().zip(expected).all(|(&a, e)| close(a, e)), "{ap:?}");
    assert_close!(r.mean.map50, 0.995);
    assert_close!(r.mean.map50_95, 0.47225);
    assert_close!(r.mean.fitness, 0.1 * 0.995 + 0.9 * 0.47225);
    // Both TP at IoU 0.5 with F1 = 1 for conf <= 0.5: best confidence 0, P = R = 1.
    assert_eq!(
        (r.best_confidence, r.mean.precision, r.mean.recall),
        (0.0, 1.0, 1.0)
    );
    let legacy = m.with_convention(ApConvention::Legacy).finish();
    assert_close!(legacy.mean.map50_95, 0.5105);
}

#[test]
fn an_image_without_ground_truth_adds_false_positives() {
    // Image 1: one GT found at 0.5. Image 2: no GT, one prediction at 0.75 (FP).
    // Score order [FP 0.75, TP 0.5]: recall [0, 1], precision [0, 0.5] -> AP 0.4975.
    // Curves: conf <= 0.5: R = 1, P = 0.5, F1 = 2/3 (the maximum, first at index 0); between 0.5
    // and 0.75 F1 = 2R/3 falls; above 0.75 it is 0. At conf 0: TP = 1, FP = round(1/0.5 - 1) = 1.
    let mut m = DetectionMetrics::new(names(1));
    m.add(&[det(0.0, 0.5, 0)], &[gt(0.0, 0)]).unwrap();
    m.add(&[det(30.0, 0.75, 0)], &[]).unwrap();
    let r = m.finish();
    assert_eq!((r.images, r.instances, r.classes[0].images), (2, 1, 1));
    let c = &r.classes[0];
    assert_eq!(r.best_confidence, 0.0);
    assert_eq!((c.precision, c.recall), (0.5, 1.0));
    assert_close!(c.f1, 2.0 / 3.0);
    assert_eq!((c.true_positives, c.false_positives), (1, 1));
    assert_close!(c.ap50_95, 0.4975);
    assert_eq!(r.confusion.counts, vec![vec![1, 1], vec![0, 0]]);
}

#[test]
fn no_predictions_at_all_score_zero_without_nan() {
    let mut m = DetectionMetrics::new(names(2));
    m.add(&[], &[gt(0.0, 0), gt(50.0, 0)]).unwrap();
    m.add(&[], &[]).unwrap();
    let r = m.finish();
    assert_eq!((r.images, r.instances, r.classes.len()), (2, 2, 1));
    assert_eq!(
        (
            r.mean.precision,
            r.mean.recall,
            r.mean.f1,
            r.mean.map50,
            r.mean.map50_95
        ),
        (0.0, 0.0, 0.0, 0.0, 0.0)
    );
    assert_eq!(
        r.confusion.counts,
        vec![vec![0, 0, 0], vec![0, 0, 0], vec![2, 0, 0]]
    );
    assert!(r.curves.f1[0].values.iter().all(|v| *v == 0.0));
}

#[test]
fn an_empty_data_set_gives_zeros_and_serializes() {
    let r = DetectionMetrics::new(names(2)).finish();
    assert_eq!(
        (r.images, r.best_confidence, r.mean.map50_95),
        (0, 0.0, 0.0)
    );
    assert!(r.classes.is_empty() && r.curves.mean_f1_smoothed.iter().all(|v| v.is_finite()));
    let json = serde_json::to_value(&r).unwrap();
    assert_eq!(json["names"][1], "class1");
    assert_eq!(json["confusion"]["counts"].as_array().unwrap().len(), 3);
}

#[test]
fn curves_have_the_grid_length_and_stay_in_the_unit_interval() {
    let mut m = DetectionMetrics::new(names(2));
    m.add(
        &[det(0.0, 0.9, 0), det(2.0, 0.4, 0), det(40.0, 0.3, 1)],
        &[gt(0.0, 0), gt(40.0, 1), gt(80.0, 1)],
    )
    .unwrap();
    let r = m.finish();
    let curves = [
        &r.curves.precision,
        &r.curves.recall,
        &r.curves.f1,
        &r.curves.precision_at_recall,
    ];
    for set in curves {
        assert_eq!(set.len(), 2);
        for c in set {
            assert_eq!(c.values.len(), CURVE_POINTS);
            assert!(c.values.iter().all(|v| (0.0..=1.0).contains(v)), "{c:?}");
        }
    }
    assert_eq!(r.curves.grid.len(), CURVE_POINTS);
}

#[test]
fn out_of_range_classes_are_refused_and_leave_the_accumulator_unchanged() {
    let mut m = DetectionMetrics::new(names(2));
    let err = m.add(&[det(0.0, 0.9, 2)], &[gt(0.0, 0)]).unwrap_err();
    assert!(err.to_string().contains("prediction class 2"), "{err}");
    let err = m.add(&[], &[gt(0.0, 5)]).unwrap_err();
    assert!(err.to_string().contains("ground truth class 5"), "{err}");
    assert_eq!((m.images(), m.finish().instances), (0, 0));
}

#[test]
fn batch_ground_truth_maps_targets_back_through_the_letterbox() {
    // A 200x100 original in a 64x64 input: scale 0.32, top padding 16. A box of the original
    // (50, 25)-(150, 75) sits at (16, 24)-(48, 40) in the input: normalised centre (0.5, 0.5),
    // size (0.5, 0.25).
    let lb = Letterbox::fit((200, 100), (64, 64), true);
    let batch = Batch {
        images: vec![0.0; 2 * 3 * 64 * 64],
        shape: [2, 3, 64, 64],
        targets: vec![[1.0, 1.0, 0.5, 0.5, 0.5, 0.25]],
        sources: vec!["a.jpg".into(), "b.jpg".into()],
        letterboxes: vec![Some(lb), Some(lb)],
    };
    assert!(batch_ground_truth(&batch, 0).is_empty());
    let g = batch_ground_truth(&batch, 1);
    assert_eq!(g.len(), 1);
    assert_eq!(g[0].class, 1);
    let bb = g[0].bbox;
    assert!(
        (bb.x1 - 50.0).abs() < 1e-3
            && (bb.y1 - 25.0).abs() < 1e-3
            && (bb.x2 - 150.0).abs() < 1e-3
            && (bb.y2 - 75.0).abs() < 1e-3,
        "{bb:?}"
    );
}
