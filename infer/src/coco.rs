//! COCO JSON out, the interchange format of detection tools (pycocotools, CVAT, Label Studio):
//! an evaluated split's ground truth as an instances file and the detections as a results file
//! (`image_id`, `category_id`, `bbox` = `[x, y, w, h]` in pixels, `score`). Category ids are the
//! class index plus one (COCO keeps 0 free); image ids count from 1 in the order images came.

use serde::Serialize;

use crate::metrics::GroundTruth;
use crate::postprocess::Detection;

#[derive(Debug, Clone, Serialize)]
struct Image {
    id: u64,
    file_name: String,
    width: u32,
    height: u32,
}

#[derive(Debug, Clone, Serialize)]
struct Annotation {
    id: u64,
    image_id: u64,
    category_id: u64,
    bbox: [f64; 4],
    area: f64,
    iscrowd: u8,
    /// The confidence of a predicted annotation (pre-labels); none for ground truth.
    #[serde(skip_serializing_if = "Option::is_none")]
    score: Option<f64>,
}

/// One detection of a COCO results file.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CocoResult {
    /// The image's id in the instances file.
    pub image_id: u64,
    /// Class index + 1.
    pub category_id: u64,
    /// `[x, y, w, h]`, pixels of the original image.
    pub bbox: [f64; 4],
    /// Confidence.
    pub score: f64,
}

#[derive(Debug, Clone, Serialize)]
struct Category {
    id: u64,
    name: String,
}

/// The images, ground truth and detections of one evaluation, in COCO's two files.
#[derive(Debug, Clone)]
pub struct CocoExport {
    images: Vec<Image>,
    annotations: Vec<Annotation>,
    results: Vec<CocoResult>,
    categories: Vec<Category>,
}

fn xywh(b: &crate::XyxyPx) -> [f64; 4] {
    let (x1, y1, x2, y2) = (
        f64::from(b.x1),
        f64::from(b.y1),
        f64::from(b.x2),
        f64::from(b.y2),
    );
    [x1, y1, x2 - x1, y2 - y1]
}

impl CocoExport {
    /// An empty export for a model or data set with these class names.
    pub fn new(names: &[String]) -> Self {
        let categories = names
            .iter()
            .enumerate()
            .map(|(i, n)| Category {
                id: i as u64 + 1,
                name: n.clone(),
            })
            .collect();
        Self {
            images: vec![],
            annotations: vec![],
            results: vec![],
            categories,
        }
    }

    /// Add one image of `width` x `height` pixels, its ground truth and its detections.
    pub fn add(
        &mut self,
        file_name: &str,
        (width, height): (u32, u32),
        truth: &[GroundTruth],
        detections: &[Detection],
    ) {
        let image_id = self.images.len() as u64 + 1;
        self.images.push(Image {
            id: image_id,
            file_name: file_name.to_string(),
            width,
            height,
        });
        for t in truth {
            self.annotate(image_id, t.class, &t.bbox, None);
        }
        for d in detections {
            self.results.push(CocoResult {
                image_id,
                category_id: d.class as u64 + 1,
                bbox: xywh(&d.bbox),
                score: f64::from(d.score),
            });
        }
    }

    /// Add one image with `detections` as its annotations (with their scores): pre-labels for
    /// CVAT or Label Studio, which import COCO instances files.
    pub fn add_predicted(&mut self, file_name: &str, size: (u32, u32), detections: &[Detection]) {
        self.add(file_name, size, &[], &[]);
        let image_id = self.images.len() as u64;
        for d in detections {
            self.annotate(image_id, d.class, &d.bbox, Some(f64::from(d.score)));
        }
    }

    /// One annotation of image `image_id` (ids count from 1; category = class + 1).
    fn annotate(&mut self, image_id: u64, class: usize, bbox: &crate::XyxyPx, score: Option<f64>) {
        let bbox = xywh(bbox);
        self.annotations.push(Annotation {
            id: self.annotations.len() as u64 + 1,
            image_id,
            category_id: class as u64 + 1,
            bbox,
            area: bbox[2] * bbox[3],
            iscrowd: 0,
            score,
        });
    }

    /// The instances file: images, ground-truth annotations, categories.
    pub fn instances_json(&self) -> serde_json::Value {
        serde_json::json!({ "images": self.images, "annotations": self.annotations, "categories": self.categories })
    }

    /// The results file: every detection.
    pub fn results(&self) -> &[CocoResult] {
        &self.results
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::XyxyPx;

    #[test]
    fn boxes_become_xywh_with_one_based_category_ids() {
        let mut c = CocoExport::new(&["a".into(), "b".into()]);
        let truth = [GroundTruth {
            bbox: XyxyPx {
                x1: 10.0,
                y1: 20.0,
                x2: 40.0,
                y2: 60.0,
            },
            class: 1,
        }];
        let dets = [Detection {
            bbox: XyxyPx {
                x1: 11.0,
                y1: 21.0,
                x2: 41.0,
                y2: 59.0,
            },
            class: 1,
            score: 0.5,
        }];
        c.add("x.jpg", (100, 80), &truth, &dets);
        c.add("y.jpg", (100, 80), &[], &[]);
        let v = c.instances_json();
        assert_eq!(v["images"][1]["id"], 2);
        assert_eq!(
            v["annotations"][0]["bbox"],
            serde_json::json!([10.0, 20.0, 30.0, 40.0])
        );
        assert_eq!(v["annotations"][0]["area"], 1200.0);
        assert_eq!(v["annotations"][0]["category_id"], 2);
        assert_eq!(
            v["categories"][0],
            serde_json::json!({"id": 1, "name": "a"})
        );
        assert_eq!(
            c.results(),
            [CocoResult {
                image_id: 1,
                category_id: 2,
                bbox: [11.0, 21.0, 30.0, 38.0],
                score: 0.5
            }]
        );
    }
}
