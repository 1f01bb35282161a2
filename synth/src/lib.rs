//! Synthetic egocentric pick-and-place scenes in the YOLO layout (SPEC section 1, `synth`).
//!
//! Each frame is what eye-tracking glasses see while a worker handles cartons: a floor (and
//! sometimes a wall with a shelf rack), clutter, a plastic bin, cartons of eight kinds in one-point
//! perspective, and one or two hands. A carton is `box-grasped` (class 0) exactly when a hand holds
//! it (palm across its outline); every other carton is `box-not-grasped` (class 1) and no hand
//! touches it, though hands often reach towards one and stop short. Each frame also gets a gaze
//! point, on a carton about 70% of the time.
//!
//! [`Scene::random`] samples a frame's content, [`Scene::render`] paints it and [`Scene::labels`]
//! gives its boxes; [`synthesize`] writes a whole data set. Image `i` depends only on
//! `(seed, i)` (its own ChaCha8 stream, see [`image_rng`]), so output is byte-identical whatever
//! the number of threads.
#![deny(missing_docs)]

pub mod bench;
mod camera;
mod geom;
mod hands;
pub mod looks;
mod paint;
mod palette;
pub mod randomize;
pub mod recording;
mod sampling;
mod scene;
mod surfaces;
mod workshop;

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

pub use geom::{Cuboid, Face, Pt};
pub use scene::{
    Backdrop, Bin, BlurDirection, BoxKind, CLASS_GRASPED, CLASS_NOT_GRASPED, Carton, Clutter,
    Decal, DecalKind, Gaze, Grasp, Grip, Hand, HandPart, HandPartKind, HandRole, Lighting, Look,
    MIN_VISIBLE_FRACTION, MotionBlur, Rack, Rgb, Scene, Side, Surface, Tape, Worker,
};

pub(crate) use gazegate_dataset::io_error as io;
pub use gazegate_dataset::{Error, Label, Result};
use gazegate_recording::encode_jpeg;
use gazegate_recording::format::{GAZE_CSV, SYNTH_GAZE_HEADER};

/// Class names of the data sets this module writes, in class-index order.
pub const SYNTH_NAMES: [&str; 2] = ["box-grasped", "box-not-grasped"];

/// What to generate.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SynthConfig {
    /// Number of images (at least 1).
    pub images: usize,
    /// Seed; the same seed gives the same data set, byte for byte.
    pub seed: u64,
    /// Image width in pixels (at least 64).
    pub width: u32,
    /// Image height in pixels (at least 64).
    pub height: u32,
    /// Fraction of images in the validation split, in [0, 1): the last
    /// `round(images * val_fraction)` indices.
    pub val_fraction: f32,
    /// JPEG quality, 1 to 100 (with `randomize`, each image draws its own from 35 to 95).
    pub jpeg_quality: u8,
    /// Domain randomisation ([`randomize`]) in a style: the same scene draws restyled (lighting,
    /// white balance, noise, blur, JPEG quality, boards, tapes, skin and gloves, the camera's
    /// height and a turn of the head) far beyond the renderer's own range; `None` for none.
    pub randomize: Option<randomize::Style>,
    /// The share of images `randomize` restyles, in (0, 1], spread evenly over the indices (image
    /// i is restyled when floor((i + 1) s) > floor(i s)); the others keep the renderer's look.
    #[serde(default = "all_restyled")]
    pub randomize_share: f32,
    /// Which scenes: any the generator draws, or those the phases of a recorded task show.
    #[serde(default)]
    pub mix: SceneMix,
    /// A test look ([`looks`]) of every image, for measuring transfer; not with `randomize`.
    #[serde(default)]
    pub look: Option<looks::TestLook>,
}

/// The scenes [`synthesize`] draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SceneMix {
    /// Whatever [`Scene::random`] draws (about 1 grasped to 2 not-grasped boxes).
    #[default]
    Random,
    /// Scenes as a pick-and-place recording's phases show them, the gazed carton within reach
    /// ([`recording::PHASE_MIX`]): eyed before the grasp, the hands reaching for it or just let
    /// go of it, held and looked at, held while looking away, and looking around. The hard
    /// cases of the gate, drawn as the recordings draw them.
    Recording,
}

impl Default for SynthConfig {
    /// 200 images of 640x480 (the detector's usual input), seed 0, 20% validation, JPEG quality 90.
    fn default() -> Self {
        SynthConfig {
            images: 200,
            seed: 0,
            width: 640,
            height: 480,
            val_fraction: 0.2,
            jpeg_quality: 90,
            randomize: None,
            randomize_share: 1.0,
            mix: SceneMix::Random,
            look: None,
        }
    }
}

fn all_restyled() -> f32 {
    1.0
}

/// Whether image `index` is one of the `share` that [`SynthConfig::randomize`] restyles.
fn restyled(share: f32, index: usize) -> bool {
    let s = f64::from(share);
    ((index + 1) as f64 * s).floor() > (index as f64 * s).floor()
}

impl SynthConfig {
    /// Reject settings out of range.
    pub fn validate(&self) -> Result<()> {
        let invalid = |name, message: String| Err(Error::Invalid { name, message });
        if self.images < 1 {
            return invalid("images", "at least 1 image is needed".into());
        }
        if self.width < 64 || self.height < 64 {
            return invalid(
                "image size",
                format!(
                    "{}x{} is too small; width and height must be at least 64",
                    self.width, self.height
                ),
            );
        }
        if self.width > 16384 || self.height > 16384 {
            return invalid(
                "image size",
                format!(
                    "{}x{} is too large; width and height must be at most 16384",
                    self.width, self.height
                ),
            );
        }
        if !(self.randomize_share > 0.0 && self.randomize_share <= 1.0) {
            return invalid(
                "randomize share",
                format!("{} is not a share in (0, 1]", self.randomize_share),
            );
        }
        if let (Some(look), Some(_)) = (self.look, self.randomize) {
            return invalid(
                "look",
                format!(
                    "the test look {} is a look of its own; leave out --randomize",
                    look.name()
                ),
            );
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return invalid(
                "val fraction",
                format!("{} is outside [0, 1)", self.val_fraction),
            );
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return invalid(
                "jpeg quality",
                format!("{} is outside 1..=100", self.jpeg_quality),
            );
        }
        Ok(())
    }

    /// Number of validation images.
    pub fn val_images(&self) -> usize {
        ((self.images as f64 * self.val_fraction as f64).round() as usize).min(self.images)
    }
}

/// What [`synthesize`] wrote.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct SynthSummary {
    /// Images written.
    pub images: usize,
    /// Of which in the train split.
    pub train_images: usize,
    /// Of which in the val split.
    pub val_images: usize,
    /// Images without any box (empty label file).
    pub background_images: usize,
    /// Boxes per class: `[box-grasped, box-not-grasped]`.
    pub boxes_per_class: [usize; 2],
    /// Images whose gaze point lies in a labelled box.
    pub gaze_on_box: usize,
}

/// The random stream of image `index` for `seed`: ChaCha8 keyed by the seed, one stream per image.
pub fn image_rng(seed: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64);
    rng
}

/// File stem of image `index`.
fn stem(index: usize) -> String {
    format!("synth_{index:06}")
}

/// One YOLO label line per label, coordinates with 6 decimals.
fn label_text(labels: &[Label]) -> String {
    let mut out = String::with_capacity(labels.len() * 40);
    for l in labels {
        let b = l.bbox;
        out.push_str(&format!(
            "{} {:.6} {:.6} {:.6} {:.6}\n",
            l.class, b.cx, b.cy, b.w, b.h
        ));
    }
    out
}

struct Written {
    classes: [usize; 2],
    gaze_row: String,
    gaze_on_box: bool,
    background: bool,
}

/// Write `config.images` scenes into the new folder `out` (which must not exist, or be empty):
/// `data.yaml`, `images/{train,val}/synth_NNNNNN.jpg`, matching `labels/...txt`, and `gaze.csv`
/// (`image,gx,gy,box`: image path relative to `out`, gaze normalised to [0, 1], 0-based index of
/// the label line the gaze is in, empty if none). `progress` is called with the number of images
/// done so far (monotonic).
///
/// Everything is written into a hidden sibling folder first and renamed to `out` at the end, so
/// `out` appears complete or not at all and a failed run leaves nothing behind.
pub fn synthesize(
    config: &SynthConfig,
    out: &Path,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SynthSummary> {
    config.validate()?;
    write_new_folder(out, "synth", |staging, absolute| {
        write_all(config, staging, absolute, progress)
    })
}

/// Fill the new (or empty) folder `out` through `write(staging, final_path)`, which writes into a
/// hidden sibling; on success the sibling is renamed to `out`, so `out` appears complete or not at
/// all, and a failed run leaves nothing behind.
pub(crate) fn write_new_folder<T>(
    out: &Path,
    tag: &str,
    write: impl FnOnce(&Path, &Path) -> Result<T>,
) -> Result<T> {
    if out.exists() {
        if !out.is_dir() {
            return Err(Error::Invalid {
                name: "output folder",
                message: format!("{} exists and is not a folder", out.display()),
            });
        }
        if std::fs::read_dir(out).map_err(io(out))?.next().is_some() {
            return Err(Error::Invalid {
                name: "output folder",
                message: format!(
                    "{} exists and is not empty; {tag} only writes into a new or empty folder",
                    out.display()
                ),
            });
        }
    }
    // An existing (empty) folder may be named `.` or through links: resolve it to its real name.
    let absolute = if out.exists() {
        std::fs::canonicalize(out)
    } else {
        std::path::absolute(out)
    }
    .map_err(io(out))?;
    let parent = absolute
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("/"));
    std::fs::create_dir_all(&parent).map_err(io(&parent))?;
    let name = absolute
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| tag.into());
    let staging = parent.join(format!(".{name}.{tag}-{}", std::process::id()));
    if staging.exists() {
        // Our own leftover from a crashed run with the same process id.
        std::fs::remove_dir_all(&staging).map_err(io(&staging))?;
    }
    std::fs::create_dir_all(&staging).map_err(io(&staging))?;
    let result = write(&staging, &absolute).and_then(|value| {
        if absolute.exists() {
            std::fs::remove_dir(&absolute).map_err(io(&absolute))?;
        }
        std::fs::rename(&staging, &absolute).map_err(io(&absolute))?;
        gazegate_report::sync_folder(&parent).map_err(io(&parent))?;
        Ok(value)
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    result
}

fn write_all(
    config: &SynthConfig,
    staging: &Path,
    absolute: &Path,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SynthSummary> {
    for dir in ["images/train", "images/val", "labels/train", "labels/val"] {
        let d = staging.join(dir);
        std::fs::create_dir_all(&d).map_err(io(&d))?;
    }
    let val = config.val_images();
    let first_val = config.images - val;
    let done = Mutex::new(0usize);
    let written: Vec<Written> = (0..config.images)
        .into_par_iter()
        .map(|index| {
            let split = if index < first_val { "train" } else { "val" };
            let w = write_one(config, staging, index, split)?;
            let mut n = done.lock().unwrap_or_else(|e| e.into_inner());
            *n += 1;
            progress(*n);
            Ok(w)
        })
        .collect::<Result<_>>()?;

    let mut csv = format!("{SYNTH_GAZE_HEADER}\n");
    let mut summary = SynthSummary {
        images: config.images,
        train_images: first_val,
        val_images: val,
        background_images: 0,
        boxes_per_class: [0; 2],
        gaze_on_box: 0,
    };
    for w in &written {
        csv.push_str(&w.gaze_row);
        summary.background_images += usize::from(w.background);
        summary.gaze_on_box += usize::from(w.gaze_on_box);
        summary.boxes_per_class[0] += w.classes[0];
        summary.boxes_per_class[1] += w.classes[1];
    }
    write_report_file(&staging.join(GAZE_CSV), csv.as_bytes())?;
    let yaml = format!(
        "# Synthetic egocentric pick-and-place scenes: gazegate dataset synth, seed {}, {} images of {}x{}.\n\
         path: {}\ntrain: images/train\nval: images/val\nnc: 2\nnames: [{}]\n",
        config.seed,
        config.images,
        config.width,
        config.height,
        // A JSON string is a valid YAML double-quoted scalar, so any path survives.
        serde_json::to_string(&absolute.to_string_lossy()).expect("a string always serialises"),
        SYNTH_NAMES.join(", "),
    );
    write_report_file(&staging.join("data.yaml"), yaml.as_bytes())?;
    Ok(summary)
}

/// Small top-level files go through the project's atomic writer.
fn write_report_file(path: &Path, bytes: &[u8]) -> Result<()> {
    gazegate_report::write_atomic(path, bytes).map_err(Error::from)
}

/// Render, encode and write image `index` and its label file. These go straight into the staging
/// folder without a per-file fsync: the final folder rename already makes the data set appear
/// whole, and an fsync per file (about 4 ms each on the 2-core VM) would cap the generator far
/// below its rendering speed.
fn write_one(config: &SynthConfig, staging: &Path, index: usize, split: &str) -> Result<Written> {
    let mut rng = image_rng(config.seed, index);
    let draw = |rng: &mut ChaCha8Rng, eye| match config.mix {
        SceneMix::Random => Scene::random_seen_from(rng, config.width, config.height, eye),
        SceneMix::Recording => recording::phase_scene(rng, config.width, config.height, eye),
    };
    let style = config
        .randomize
        .filter(|_| restyled(config.randomize_share, index));
    let (mut scene, restyle) = match style {
        None => (draw(&mut rng, None), None),
        Some(style) => {
            let mut restyle_rng = randomize::restyle_rng(config.seed, index);
            let eye = randomize::eye_height(&mut restyle_rng);
            let mut scene = draw(&mut rng, Some(eye));
            let restyle = randomize::randomize(&mut scene, style, &mut restyle_rng);
            (scene, Some(restyle))
        }
    };
    let mut look_rng = looks::look_rng(config.seed, index);
    if config.look == Some(looks::TestLook::Workshop) {
        looks::dress_workshop(&mut scene, &mut look_rng);
    }
    let mut img = scene.render(&mut rng);
    let mut quality = restyle.map_or(config.jpeg_quality, |r| r.jpeg_quality);
    let mut labels: Vec<Option<Label>> = scene.labels().into_iter().map(Some).collect();
    let mut g = scene.gaze.point;
    if config.look == Some(looks::TestLook::Lens) {
        let lens = looks::Lens::random(&mut look_rng);
        img = lens.apply(&img);
        labels = lens.labels(&scene);
        g = lens.forward(config.width, config.height, g);
        quality = lens.jpeg_quality;
    }
    if let Some(r) = restyle {
        randomize::apply_gamma(&mut img, r.gamma);
        if let Some(turn) = r.turn.projection(config.width, config.height) {
            img = randomize::turn_image(&img, turn);
            let plain: Vec<Label> = labels.iter().flatten().copied().collect();
            labels = randomize::turn_labels(&plain, turn, config.width, config.height);
            let (x, y) = turn * (g.x, g.y);
            g = geom::Pt::new(x, y);
        }
    }
    // The gaze's box, by its index among the labels that are left.
    let gaze_box = scene
        .gaze_box()
        .filter(|&i| labels.get(i).is_some_and(Option::is_some))
        .map(|i| labels[..i].iter().flatten().count());
    let labels: Vec<Label> = labels.into_iter().flatten().collect();
    let stem = stem(index);
    let image_rel = format!("images/{split}/{stem}.jpg");
    let image_path = staging.join(&image_rel);
    let jpeg = encode_jpeg(&img, quality).map_err(|message| Error::Image {
        path: image_path.clone(),
        message,
    })?;
    let mut file = std::fs::File::create(&image_path).map_err(io(&image_path))?;
    file.write_all(&jpeg).map_err(io(&image_path))?;
    let label_path = staging.join(format!("labels/{split}/{stem}.txt"));
    std::fs::write(&label_path, label_text(&labels)).map_err(io(&label_path))?;

    let gaze_row = format!(
        "{image_rel},{:.6},{:.6},{}\n",
        (g.x / config.width as f32).clamp(0.0, 1.0),
        (g.y / config.height as f32).clamp(0.0, 1.0),
        gaze_box.map(|b| b.to_string()).unwrap_or_default()
    );
    let mut classes = [0; 2];
    for l in &labels {
        classes[l.class] += 1;
    }
    Ok(Written {
        classes,
        gaze_row,
        gaze_on_box: gaze_box.is_some(),
        background: labels.is_empty(),
    })
}

#[cfg(test)]
mod tests;
