//! Datasets for the grasp detector (SPEC section 1).
//!
//! - [`DataConfig`] reads an Ultralytics / Roboflow `data.yaml` and resolves its splits into image
//!   and label paths exactly as Ultralytics does.
//! - [`check_dataset`] lists every problem with `file:line: reason`; [`dataset_stats`] counts
//!   images and boxes per class and split.
//! - [`import_coco`] converts a COCO instances JSON into the YOLO layout.
//! - the synthetic scene generator writes egocentric pick-and-place frames with gaze points.
//! - [`Loader`] letterboxes, augments (HSV, flip, affine, mosaic) and batches images on worker
//!   threads, identically for identical seeds whatever the thread count.
//!
//! Box conventions live in type names: [`XywhNorm`] (YOLO labels) and [`XyxyPx`].
#![deny(missing_docs)]

mod boxes;
mod error;
mod synth;

pub use boxes::{Label, XywhNorm, XyxyPx};
pub use error::{Error, Result};
pub use synth::{SYNTH_NAMES, SynthConfig, SynthSummary, image_rng, synthesize, Scene, BoxKind, Carton, Cuboid, Face, Pt, Gaze, Grasp, Grip, Hand, HandPart, HandPartKind, HandRole, Side, Surface, Look, Tape, Decal, DecalKind, Backdrop, Bin, Clutter, Rack, Lighting, MotionBlur, BlurDirection, Worker, Rgb, CLASS_GRASPED, CLASS_NOT_GRASPED, MIN_VISIBLE_FRACTION};
