//! Post-processing of a YOLO detection head: confidence filter, class-aware NMS, `max_det`, and
//! un-letterboxing to original image pixels.
//!
//! Follows Ultralytics `utils/nms.py::non_max_suppression` and `utils/ops.py::scale_boxes`
//! (summarised in `shared/design/yolov9.md` §7.1). The input is one image's raw head output laid
//! out `[4 + nc, A]` (row-major): rows `cx, cy, w, h` in model-input pixels, then `nc` class
//! scores after the sigmoid. That is both our Burn model's inference output and the `output0`
//! tensor of Ultralytics' ONNX exports (YOLOv8/9/11), so every caller (ONNX Runtime, the Burn
//! model, the trainer's validation) shares this code.
//!
//! Speed: this runs once per frame in the service. A [`Postprocessor`] keeps its scratch buffers
//! between calls, reads the head row by row (contiguous memory), sorts the candidates once, and
//! its greedy NMS stops as soon as `max_det` boxes are kept.

use gazegate_dataset::{Letterbox, XyxyPx};
use serde::{Deserialize, Serialize};

use crate::Error;

/// One detected object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Box corners in pixels: of the original image when a [`Letterbox`] was given, else of the
    /// model input.
    pub bbox: XyxyPx,
    /// Class score after the sigmoid, in `[0, 1]`.
    pub score: f32,
    /// Class index into the model's `names`.
    pub class: usize,
}

/// Which (box, class) pairs become NMS candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LabelMode {
    /// Each anchor proposes only its best class (Ultralytics predict: `multi_label=False`).
    BestClass,
    /// Each anchor proposes every class whose score passes the threshold (Ultralytics val:
    /// `multi_label=True`), which raises recall at low confidence and hence mAP.
    MultiLabel,
}

/// Whether boxes of different classes suppress each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NmsClasses {
    /// Boxes only suppress boxes of the same class (Ultralytics' default; it offsets boxes by
    /// `class * 7680` so that classes never overlap; we compare classes, which is the same).
    PerClass,
    /// Any box suppresses any other (`agnostic_nms=True`, or `single_cls`).
    Agnostic,
}

/// Thresholds of [`Postprocessor`]. [`Default`] is Ultralytics predict; [`Self::validation`] is
/// Ultralytics val.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PostprocessConfig {
    /// Keep candidates whose class score is strictly above this (`conf_thres`).
    pub conf: f32,
    /// Suppress a box whose IoU with a kept box of the same class is strictly above this
    /// (`iou_thres`; torchvision `nms` discards `IoU > iou_threshold`).
    pub iou: f32,
    /// At most this many detections per image (`max_det`).
    pub max_det: usize,
    /// At most this many candidates enter NMS, the highest scores first (`max_nms`).
    pub max_nms: usize,
    /// Candidate generation.
    pub labels: LabelMode,
    /// Class-aware or agnostic NMS.
    pub classes: NmsClasses,
}

impl Default for PostprocessConfig {
    /// Ultralytics predict defaults (`ultralytics/cfg/default.yaml`: `conf` unset -> 0.25 in
    /// `predictor.py`, `iou: 0.7`, `max_det: 300`; `max_nms = 30000` in `non_max_suppression`),
    /// best class per anchor, class-aware NMS.
    fn default() -> Self {
        Self {
            conf: 0.25,
            iou: 0.7,
            max_det: 300,
            max_nms: 30_000,
            labels: LabelMode::BestClass,
            classes: NmsClasses::PerClass,
        }
    }
}

impl PostprocessConfig {
    /// Ultralytics val settings (`DetectionValidator`: `conf` unset -> 0.001, `iou: 0.7`,
    /// `max_det: 300`, `multi_label=True`), used for mAP.
    pub fn validation() -> Self {
        Self {
            conf: 0.001,
            labels: LabelMode::MultiLabel,
            ..Self::default()
        }
    }

    /// With another confidence threshold.
    pub fn with_conf(self, conf: f32) -> Self {
        Self { conf, ..self }
    }

    /// With another NMS IoU threshold.
    pub fn with_iou(self, iou: f32) -> Self {
        Self { iou, ..self }
    }

    /// With another candidate mode.
    pub fn with_labels(self, labels: LabelMode) -> Self {
        Self { labels, ..self }
    }

    /// With class-aware or agnostic NMS.
    pub fn with_classes(self, classes: NmsClasses) -> Self {
        Self { classes, ..self }
    }

    /// Refuse thresholds outside their ranges.
    fn check(&self) -> Result<(), Error> {
        let bad = |what: &'static str, value: f32| Error::Threshold { what, value };
        if !(0.0..=1.0).contains(&self.conf) {
            return Err(bad("confidence", self.conf));
        }
        if !(0.0..=1.0).contains(&self.iou) {
            return Err(bad("IoU", self.iou));
        }
        Ok(())
    }
}

/// The shape of one image's head output: `[4 + classes, anchors]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HeadShape {
    /// Number of classes `nc`.
    pub classes: usize,
    /// Number of anchors `A` (8400 at 640 for strides 8/16/32).
    pub anchors: usize,
}

impl HeadShape {
    /// Values per image: `(4 + nc) * A`.
    pub fn len(&self) -> usize {
        (4 + self.classes) * self.anchors
    }

    /// Whether the head has no anchors.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The shape from a batched output's dimensions `[N, 4 + nc, A]`, refusing anything that is
    /// not a detection head (wrong rank, or fewer than 5 rows).
    pub fn from_dims(dims: &[usize]) -> Result<(usize, Self), Error> {
        match *dims {
            [n, rows, anchors] if rows > 4 => Ok((
                n,
                Self {
                    classes: rows - 4,
                    anchors,
                },
            )),
            _ => Err(Error::NotADetectionHead {
                dims: dims.to_vec(),
            }),
        }
    }
}

/// Intersection over union of two corner boxes, as Ultralytics `box_iou`
/// (`inter / (area_a + area_b - inter + 1e-7)`); 0 for degenerate boxes.
#[inline]
pub fn iou(a: &XyxyPx, b: &XyxyPx) -> f32 {
    let w = (a.x2.min(b.x2) - a.x1.max(b.x1)).max(0.0);
    let h = (a.y2.min(b.y2) - a.y1.max(b.y1)).max(0.0);
    let inter = w * h;
    inter / (a.area() + b.area() - inter + 1e-7)
}

/// A (box, class) pair that passed the confidence filter.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    score: f32,
    anchor: u32,
    class: u32,
}

/// Post-processing with reusable scratch buffers; keep one per thread or stream.
#[derive(Debug, Clone, Default)]
pub struct Postprocessor {
    config: PostprocessConfig,
    best_score: Vec<f32>,
    best_class: Vec<u32>,
    candidates: Vec<Candidate>,
    kept: Vec<Detection>,
}

impl Postprocessor {
    /// A post-processor with the given thresholds.
    pub fn new(config: PostprocessConfig) -> Result<Self, Error> {
        config.check()?;
        Ok(Self {
            config,
            ..Self::default()
        })
    }

    /// Its thresholds.
    pub fn config(&self) -> &PostprocessConfig {
        &self.config
    }

    /// Detections of one image, best score first.
    ///
    /// `head` is the image's output `[4 + nc, A]`, row-major. With `letterbox`, boxes are mapped
    /// back to the original image (`(b - pad) / scale`) and clipped to it (Ultralytics
    /// `scale_boxes`); without, they stay in model-input pixels.
    ///
    /// # Errors
    /// [`Error::HeadLength`] when `head.len()` is not `(4 + nc) * A`.
    pub fn run(
        &mut self,
        head: &[f32],
        shape: HeadShape,
        letterbox: Option<&Letterbox>,
    ) -> Result<Vec<Detection>, Error> {
        let mut out = Vec::new();
        self.run_into(head, shape, letterbox, &mut out)?;
        Ok(out)
    }

    /// As [`Self::run`], writing into `out` (cleared first) so a caller can reuse its buffer.
    pub fn run_into(
        &mut self,
        head: &[f32],
        shape: HeadShape,
        letterbox: Option<&Letterbox>,
        out: &mut Vec<Detection>,
    ) -> Result<(), Error> {
        if head.len() != shape.len() {
            return Err(Error::HeadLength {
                expected: shape.len(),
                got: head.len(),
                classes: shape.classes,
                anchors: shape.anchors,
            });
        }
        out.clear();
        let a = shape.anchors;
        let conf = self.config.conf;
        self.candidates.clear();
        let class_rows = || (0..shape.classes).map(|c| &head[(4 + c) * a..(5 + c) * a]);
        match self.config.labels {
            LabelMode::BestClass => {
                // Best class per anchor, one contiguous class row at a time. Ties keep the lower
                // class index, as `torch.max`.
                self.best_score.clear();
                self.best_score.resize(a, f32::NEG_INFINITY);
                self.best_class.clear();
                self.best_class.resize(a, 0);
                for (c, row) in class_rows().enumerate() {
                    for ((best, class), &s) in self
                        .best_score
                        .iter_mut()
                        .zip(self.best_class.iter_mut())
                        .zip(row)
                    {
                        if s > *best {
                            *best = s;
                            *class = c as u32;
                        }
                    }
                }
                // NaN scores fail `>` and are dropped here.
                self.candidates.extend(
                    self.best_score
                        .iter()
                        .zip(&self.best_class)
                        .enumerate()
                        .filter(|&(_, (&s, _))| s > conf)
                        .map(|(i, (&score, &class))| Candidate {
                            score,
                            anchor: i as u32,
                            class,
                        }),
                );
            }
            LabelMode::MultiLabel => {
                for (c, row) in class_rows().enumerate() {
                    self.candidates
                        .extend(row.iter().enumerate().filter(|&(_, &s)| s > conf).map(
                            |(i, &score)| Candidate {
                                score,
                                anchor: i as u32,
                                class: c as u32,
                            },
                        ));
                }
            }
        }
        // Highest score first; ties by anchor then class so results never depend on the sort.
        let order = |x: &Candidate, y: &Candidate| {
            y.score
                .total_cmp(&x.score)
                .then(x.anchor.cmp(&y.anchor))
                .then(x.class.cmp(&y.class))
        };
        if self.candidates.len() > self.config.max_nms {
            self.candidates
                .select_nth_unstable_by(self.config.max_nms, order);
            self.candidates.truncate(self.config.max_nms);
        }
        self.candidates.sort_unstable_by(order);

        // Greedy NMS: a candidate survives unless it overlaps an already kept box (of its class)
        // by more than the threshold. Kept boxes come out in score order, so stopping at
        // `max_det` equals torchvision's NMS followed by `[:max_det]`.
        let (cx, cy, w, h) = (
            &head[..a],
            &head[a..2 * a],
            &head[2 * a..3 * a],
            &head[3 * a..4 * a],
        );
        let iou_thres = self.config.iou;
        let agnostic = self.config.classes == NmsClasses::Agnostic;
        self.kept.clear();
        for cand in &self.candidates {
            if self.kept.len() >= self.config.max_det {
                break;
            }
            let i = cand.anchor as usize;
            let (hw, hh) = (w[i] / 2.0, h[i] / 2.0);
            let bbox = XyxyPx {
                x1: cx[i] - hw,
                y1: cy[i] - hh,
                x2: cx[i] + hw,
                y2: cy[i] + hh,
            };
            let class = cand.class as usize;
            let suppressed = self
                .kept
                .iter()
                .any(|k| (agnostic || k.class == class) && iou(&k.bbox, &bbox) > iou_thres);
            if !suppressed {
                self.kept.push(Detection {
                    bbox,
                    score: cand.score,
                    class,
                });
            }
        }
        out.extend(self.kept.iter().map(|d| match letterbox {
            Some(lb) => Detection {
                bbox: lb.inverse(d.bbox),
                ..*d
            },
            None => *d,
        }));
        Ok(())
    }

    /// Detections of every image of a batched output `[N, 4 + nc, A]` (row-major, images
    /// contiguous). `letterboxes`, when given, holds one entry per image.
    ///
    /// # Errors
    /// [`Error::HeadLength`] when `head.len()` is not `N * (4 + nc) * A`;
    /// [`Error::LetterboxCount`] when `letterboxes` does not hold `N` entries.
    pub fn run_batch(
        &mut self,
        head: &[f32],
        images: usize,
        shape: HeadShape,
        letterboxes: Option<&[Letterbox]>,
    ) -> Result<Vec<Vec<Detection>>, Error> {
        let per = shape.len();
        if head.len() != images * per {
            return Err(Error::HeadLength {
                expected: images * per,
                got: head.len(),
                classes: shape.classes,
                anchors: shape.anchors,
            });
        }
        if let Some(lbs) = letterboxes
            && lbs.len() != images
        {
            return Err(Error::LetterboxCount {
                images,
                letterboxes: lbs.len(),
            });
        }
        (0..images)
            .map(|n| {
                let lb = letterboxes.map(|l| &l[n]);
                self.run(&head[n * per..(n + 1) * per], shape, lb)
            })
            .collect()
    }
}

/// One image's detections with a throw-away [`Postprocessor`]; see [`Postprocessor::run`].
pub fn postprocess(
    head: &[f32],
    shape: HeadShape,
    config: PostprocessConfig,
    letterbox: Option<&Letterbox>,
) -> Result<Vec<Detection>, Error> {
    Postprocessor::new(config)?.run(head, shape, letterbox)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A head `[4 + nc, A]` from rows of `(cx, cy, w, h, scores...)`, one per anchor.
    fn head(anchors: &[(f32, f32, f32, f32, &[f32])]) -> (Vec<f32>, HeadShape) {
        let nc = anchors[0].4.len();
        let a = anchors.len();
        let mut data = vec![0.0; (4 + nc) * a];
        for (i, &(cx, cy, w, h, s)) in anchors.iter().enumerate() {
            data[i] = cx;
            data[a + i] = cy;
            data[2 * a + i] = w;
            data[3 * a + i] = h;
            for (c, &v) in s.iter().enumerate() {
                data[(4 + c) * a + i] = v;
            }
        }
        (
            data,
            HeadShape {
                classes: nc,
                anchors: a,
            },
        )
    }

    fn classes_and_scores(d: &[Detection]) -> Vec<(usize, f32)> {
        d.iter().map(|d| (d.class, d.score)).collect()
    }

    #[test]
    fn overlapping_boxes_of_the_same_class_keep_only_the_best() {
        // Two 10x10 boxes shifted by 1 px: IoU = 90 / 110 = 0.818 > 0.7. A far box survives.
        let (h, s) = head(&[
            (10.0, 10.0, 10.0, 10.0, &[0.8, 0.0]),
            (11.0, 10.0, 10.0, 10.0, &[0.9, 0.0]),
            (50.0, 50.0, 10.0, 10.0, &[0.5, 0.0]),
        ]);
        let d = postprocess(&h, s, PostprocessConfig::default(), None).unwrap();
        assert_eq!(classes_and_scores(&d), vec![(0, 0.9), (0, 0.5)]);
        assert_eq!(
            d[0].bbox,
            XyxyPx {
                x1: 6.0,
                y1: 5.0,
                x2: 16.0,
                y2: 15.0
            }
        );
    }

    #[test]
    fn overlapping_boxes_of_different_classes_both_survive_unless_agnostic() {
        let (h, s) = head(&[
            (10.0, 10.0, 10.0, 10.0, &[0.8, 0.1]),
            (11.0, 10.0, 10.0, 10.0, &[0.1, 0.9]),
        ]);
        let aware = postprocess(&h, s, PostprocessConfig::default(), None).unwrap();
        assert_eq!(classes_and_scores(&aware), vec![(1, 0.9), (0, 0.8)]);
        let agnostic = PostprocessConfig {
            classes: NmsClasses::Agnostic,
            ..Default::default()
        };
        assert_eq!(
            classes_and_scores(&postprocess(&h, s, agnostic, None).unwrap()),
            vec![(1, 0.9)]
        );
    }

    #[test]
    fn iou_exactly_at_the_threshold_does_not_suppress() {
        // 10x10 boxes shifted by 5 px: IoU = 50 / 150 = 1/3 (minus the 1e-7 epsilon).
        let (h, s) = head(&[
            (10.0, 10.0, 10.0, 10.0, &[0.9]),
            (15.0, 10.0, 10.0, 10.0, &[0.8]),
        ]);
        let at = PostprocessConfig {
            iou: 1.0 / 3.0,
            ..Default::default()
        };
        assert_eq!(postprocess(&h, s, at, None).unwrap().len(), 2);
        let below = PostprocessConfig {
            iou: 0.33,
            ..Default::default()
        };
        assert_eq!(postprocess(&h, s, below, None).unwrap().len(), 1);
    }

    #[test]
    fn confidence_filter_is_strict_and_drops_nan() {
        let (h, s) = head(&[
            (10.0, 10.0, 4.0, 4.0, &[0.25]),
            (30.0, 10.0, 4.0, 4.0, &[0.2501]),
            (50.0, 10.0, 4.0, 4.0, &[f32::NAN]),
        ]);
        let d = postprocess(&h, s, PostprocessConfig::default(), None).unwrap();
        assert_eq!(classes_and_scores(&d), vec![(0, 0.2501)]);
    }

    #[test]
    fn max_det_keeps_the_highest_scores() {
        // Five disjoint boxes, scores 0.5..0.9; keep the top 3.
        let rows: Vec<(f32, f32, f32, f32, &[f32])> = [0.5f32, 0.9, 0.7, 0.6, 0.8]
            .iter()
            .enumerate()
            .map(|(i, s)| {
                (
                    i as f32 * 20.0 + 5.0,
                    5.0,
                    4.0,
                    4.0,
                    std::slice::from_ref(s),
                )
            })
            .collect();
        let (h, s) = head(&rows);
        let cfg = PostprocessConfig {
            max_det: 3,
            ..Default::default()
        };
        assert_eq!(
            classes_and_scores(&postprocess(&h, s, cfg, None).unwrap()),
            vec![(0, 0.9), (0, 0.8), (0, 0.7)]
        );
        let cfg = PostprocessConfig {
            max_nms: 2,
            ..Default::default()
        };
        assert_eq!(
            classes_and_scores(&postprocess(&h, s, cfg, None).unwrap()),
            vec![(0, 0.9), (0, 0.8)]
        );
    }

    #[test]
    fn multi_label_proposes_every_class_above_the_threshold() {
        let (h, s) = head(&[(10.0, 10.0, 10.0, 10.0, &[0.6, 0.3, 0.0005])]);
        let best = postprocess(
            &h,
            s,
            PostprocessConfig::validation().with_labels(LabelMode::BestClass),
            None,
        )
        .unwrap();
        assert_eq!(classes_and_scores(&best), vec![(0, 0.6)]);
        let multi = postprocess(&h, s, PostprocessConfig::validation(), None).unwrap();
        assert_eq!(classes_and_scores(&multi), vec![(0, 0.6), (1, 0.3)]);
    }

    #[test]
    fn letterbox_inverse_maps_boxes_back_to_the_original_and_clips() {
        // A 200x100 image into 64x64: scale 0.32, resized 64x32, padding 16 on top.
        let lb = Letterbox::fit((200, 100), (64, 64), true);
        assert_eq!((lb.scale, lb.pad_x, lb.pad_y), (0.32, 0.0, 16.0));
        let orig = XyxyPx {
            x1: 50.0,
            y1: 25.0,
            x2: 150.0,
            y2: 75.0,
        };
        let input = lb.forward(orig);
        let (cx, cy, w, h) = (
            (input.x1 + input.x2) / 2.0,
            (input.y1 + input.y2) / 2.0,
            input.x2 - input.x1,
            input.y2 - input.y1,
        );
        // A second box spills over the top padding into negative original y: clipped to 0.
        let (head_data, s) = head(&[(cx, cy, w, h, &[0.9]), (10.0, 16.0, 8.0, 8.0, &[0.8])]);
        let d = postprocess(&head_data, s, PostprocessConfig::default(), Some(&lb)).unwrap();
        let close = |a: f32, b: f32| (a - b).abs() < 1e-3;
        let b = d[0].bbox;
        assert!(
            close(b.x1, 50.0) && close(b.y1, 25.0) && close(b.x2, 150.0) && close(b.y2, 75.0),
            "{b:?}"
        );
        // (10 - 4) / 0.32 = 18.75, (16 - 4 - 16) / 0.32 < 0 -> 0, (14) / 0.32 = 43.75, 4 / 0.32 =
        // 12.5
        let b = d[1].bbox;
        assert!(
            close(b.x1, 18.75) && b.y1 == 0.0 && close(b.x2, 43.75) && close(b.y2, 12.5),
            "{b:?}"
        );
    }

    #[test]
    fn batches_are_processed_per_image() {
        let (h1, s) = head(&[
            (10.0, 10.0, 4.0, 4.0, &[0.9, 0.0]),
            (30.0, 10.0, 4.0, 4.0, &[0.0, 0.1]),
        ]);
        let (h2, _) = head(&[
            (10.0, 10.0, 4.0, 4.0, &[0.0, 0.3]),
            (30.0, 10.0, 4.0, 4.0, &[0.0, 0.7]),
        ]);
        let both: Vec<f32> = h1.iter().chain(&h2).copied().collect();
        let mut p = Postprocessor::new(PostprocessConfig::default()).unwrap();
        let out = p.run_batch(&both, 2, s, None).unwrap();
        assert_eq!(classes_and_scores(&out[0]), vec![(0, 0.9)]);
        assert_eq!(classes_and_scores(&out[1]), vec![(1, 0.7), (1, 0.3)]);
        assert!(matches!(
            p.run_batch(&both, 3, s, None),
            Err(Error::HeadLength { .. })
        ));
        let lb = Letterbox::fit((64, 64), (64, 64), true);
        assert!(matches!(
            p.run_batch(&both, 2, s, Some(&[lb])),
            Err(Error::LetterboxCount {
                images: 2,
                letterboxes: 1
            })
        ));
    }

    #[test]
    fn shapes_that_are_not_a_detection_head_are_refused() {
        assert_eq!(
            HeadShape::from_dims(&[2, 6, 8400]).unwrap(),
            (
                2,
                HeadShape {
                    classes: 2,
                    anchors: 8400
                }
            )
        );
        assert!(matches!(
            HeadShape::from_dims(&[1, 4, 8400]),
            Err(Error::NotADetectionHead { .. })
        ));
        assert!(matches!(
            HeadShape::from_dims(&[6, 8400]),
            Err(Error::NotADetectionHead { .. })
        ));
        let err = postprocess(
            &[0.0; 5],
            HeadShape {
                classes: 2,
                anchors: 1,
            },
            PostprocessConfig::default(),
            None,
        )
        .unwrap_err();
        assert!(err.to_string().contains("6"), "{err}");
        assert!(
            Postprocessor::new(PostprocessConfig {
                conf: 1.5,
                ..Default::default()
            })
            .is_err()
        );
    }

    #[test]
    fn iou_of_known_boxes() {
        let a = XyxyPx {
            x1: 0.0,
            y1: 0.0,
            x2: 10.0,
            y2: 10.0,
        };
        let b = XyxyPx {
            x1: 5.0,
            y1: 0.0,
            x2: 15.0,
            y2: 10.0,
        };
        assert!((iou(&a, &b) - 1.0 / 3.0).abs() < 1e-6);
        assert!((iou(&a, &a) - 1.0).abs() < 1e-6);
        let far = XyxyPx {
            x1: 20.0,
            y1: 20.0,
            x2: 30.0,
            y2: 30.0,
        };
        assert_eq!(iou(&a, &far), 0.0);
        let empty = XyxyPx {
            x1: 1.0,
            y1: 1.0,
            x2: 1.0,
            y2: 1.0,
        };
        assert_eq!(iou(&empty, &empty), 0.0);
    }
}
