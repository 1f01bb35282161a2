//! The training and validation loader: letterbox, mosaic, affine, HSV and flip augmentation on
//! worker threads, batched as `f32` NCHW images plus `[batch_index, class, cx, cy, w, h]` targets.
//!
//! Every sample is a pure function of `(seed, epoch, position in the epoch)`: its random numbers
//! come from its own generator, so batches are identical whatever the number of workers, and an
//! epoch can be replayed exactly (resumable training).

mod transform;

use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

use fast_image_resize::Resizer;
use rand::{Rng, SeedableRng, seq::SliceRandom};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

pub use transform::{
    Letterbox, PAD_VALUE, PxLabel, ScaleShift, fit_size, letterbox_image, letterbox_planar,
    planar_into,
};
use transform::{
    flip_horizontal, grey_canvas, hsv_jitter, letterbox_resized, place_scaled, resize_long_side,
    to_grey, to_norm, to_px, transform_labels,
};

use crate::boxes::Label;
use crate::config::{DataConfig, Split};
use crate::error::{Error, Result};
use crate::scan::{ImageRecord, Problem, Severity, scan_split, verify_images};

/// Augmentation strengths (Ultralytics `default.yaml` hyperparameters).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Hue gain (fraction), `hsv_h`.
    pub hsv_h: f32,
    /// Saturation gain (fraction), `hsv_s`.
    pub hsv_s: f32,
    /// Value gain (fraction), `hsv_v`.
    pub hsv_v: f32,
    /// Left-right flip probability, `fliplr`.
    pub fliplr: f32,
    /// Scale range +- (fraction), `scale`.
    pub scale: f32,
    /// Translation +- (fraction of the image size), `translate`.
    pub translate: f32,
    /// Mosaic probability, `mosaic`.
    pub mosaic: f32,
    /// Probability of turning an image grey (BT.601 luma in every channel): teaches shapes and
    /// contrast rather than the training set's colours. Not an Ultralytics hyperparameter; 0 (the
    /// default) draws no random number, so other settings' samples stay as they were.
    pub grayscale: f32,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            hsv_h: 0.015,
            hsv_s: 0.7,
            hsv_v: 0.4,
            fliplr: 0.5,
            scale: 0.5,
            translate: 0.1,
            mosaic: 1.0,
            grayscale: 0.0,
        }
    }
}

/// Whether this epoch builds 4-image mosaics (training turns it off for its last epochs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mosaic {
    /// Mosaic with the configured probability.
    On,
    /// Never mosaic.
    Off,
}

/// Keep decoded, resized images in memory after their first use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Cache {
    /// Decode from disk every time.
    #[default]
    None,
    /// Keep every image in RAM (at its loaded size, long side = imgsz).
    Ram,
}

/// Loader settings.
#[derive(Debug, Clone)]
pub struct LoaderConfig {
    /// Square input size, a multiple of 32.
    pub imgsz: u32,
    /// Images per batch.
    pub batch_size: usize,
    /// Reshuffle the images every epoch.
    pub shuffle: bool,
    /// The seed every random choice derives from.
    pub seed: u64,
    /// Worker threads decoding and augmenting.
    pub workers: usize,
    /// Batches prepared ahead of the consumer.
    pub prefetch: usize,
    /// Training augmentation; `None` = validation (letterbox only).
    pub augment: Option<AugmentConfig>,
    /// Image cache.
    pub cache: Cache,
}

impl Default for LoaderConfig {
    fn default() -> Self {
        Self {
            imgsz: 640,
            batch_size: 16,
            shuffle: true,
            seed: 0,
            workers: std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(2),
            prefetch: 2,
            augment: Some(AugmentConfig::default()),
            cache: Cache::None,
        }
    }
}

/// One image as the model will see it.
#[derive(Debug, Clone)]
pub struct Sample {
    /// `imgsz` x `imgsz` RGB.
    pub image: image::RgbImage,
    /// Boxes, normalised to the sample image and clipped to [0, 1].
    pub labels: Vec<Label>,
    /// The image file (the first of four for a mosaic).
    pub source: PathBuf,
    /// How the original maps into the sample (validation samples; `None` when augmented).
    pub letterbox: Option<Letterbox>,
}

/// A batch ready for the model.
#[derive(Debug, Clone)]
pub struct Batch {
    /// `[N, 3, H, W]` RGB in [0, 1], row-major.
    pub images: Vec<f32>,
    /// `[N, 3, H, W]`.
    pub shape: [usize; 4],
    /// One row per box: `[batch_index, class, cx, cy, w, h]`, normalised.
    pub targets: Vec<[f32; 6]>,
    /// The image files.
    pub sources: Vec<PathBuf>,
    /// Per image, the letterbox (validation batches).
    pub letterboxes: Vec<Option<Letterbox>>,
}

/// A decoded image at its loaded size and its labels in those pixels.
struct Loaded {
    image: image::RgbImage,
    labels: Vec<PxLabel>,
    orig: (u32, u32),
}

/// Images of one split, augmented and batched on worker threads.
#[derive(Clone)]
pub struct Loader {
    records: Arc<Vec<ImageRecord>>,
    cache: Arc<Vec<OnceLock<Arc<Loaded>>>>,
    config: Arc<LoaderConfig>,
    pool: Arc<rayon::ThreadPool>,
}

impl std::fmt::Debug for Loader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Loader")
            .field("images", &self.records.len())
            .field("config", &self.config)
            .finish()
    }
}

/// The images left out when a loader was built, with the reason.
pub type Skipped = Vec<Problem>;

impl Loader {
    /// A loader over one split of a dataset. Images that cannot be decoded or whose labels have
    /// errors are left out and returned; a split with no usable image is an error.
    pub fn from_split(
        data: &DataConfig,
        split: Split,
        config: LoaderConfig,
    ) -> Result<(Self, Skipped)> {
        let scan = scan_split(data, split)?.ok_or_else(|| Error::NoImages {
            what: format!("{}: split `{split}` is not defined", data.yaml.display()),
        })?;
        let mut skipped: Skipped = scan
            .problems
            .into_iter()
            .filter(|p| p.severity == Severity::Error)
            .collect();
        let labelled: Vec<ImageRecord> = scan
            .records
            .into_iter()
            .filter(|r| !r.has_label_errors)
            .collect();
        let bad_images = verify_images(&labelled);
        let bad: std::collections::BTreeSet<_> =
            bad_images.iter().map(|p| p.path.clone()).collect();
        skipped.extend(bad_images);
        let records: Vec<ImageRecord> = labelled
            .into_iter()
            .filter(|r| !bad.contains(&r.image))
            .collect();
        if records.is_empty() {
            return Err(Error::NoImages {
                what: format!("{}: split `{split}`", data.yaml.display()),
            });
        }
        Ok((Self::new(records, config)?, skipped))
    }

    /// A loader over the given images.
    pub fn new(records: Vec<ImageRecord>, config: LoaderConfig) -> Result<Self> {
        if config.imgsz == 0 || !config.imgsz.is_multiple_of(32) {
            return Err(Error::Invalid {
                name: "imgsz",
                message: format!("{} is not a positive multiple of 32", config.imgsz),
            });
        }
        if config.batch_size == 0 {
            return Err(Error::Invalid {
                name: "batch size",
                message: "must be at least 1".into(),
            });
        }
        if records.is_empty() {
            return Err(Error::NoImages {
                what: "loader".into(),
            });
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.workers.max(1))
            .thread_name(|i| format!("gazegate-loader-{i}"))
            .build()
            .map_err(|e| Error::Invalid {
                name: "workers",
                message: e.to_string(),
            })?;
        let cache = (0..records.len()).map(|_| OnceLock::new()).collect();
        Ok(Self {
            records: Arc::new(records),
            cache: Arc::new(cache),
            config: Arc::new(config),
            pool: Arc::new(pool),
        })
    }

    /// Number of images.
    pub fn len(&self) -> usize {
        self.records.len()
    }

    /// Whether there are no images (never true for a built loader).
    pub fn is_empty(&self) -> bool {
        self.records.is_empty()
    }

    /// Batches per epoch (the last one may be smaller).
    pub fn batches_per_epoch(&self) -> usize {
        self.records.len().div_ceil(self.config.batch_size)
    }

    /// The settings.
    pub fn config(&self) -> &LoaderConfig {
        &self.config
    }

    /// The images, in dataset order.
    pub fn records(&self) -> &[ImageRecord] {
        &self.records
    }

    /// The dataset index at each position of an epoch.
    pub fn epoch_order(&self, epoch: u64) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.records.len()).collect();
        if self.config.shuffle {
            order.shuffle(&mut ChaCha8Rng::seed_from_u64(mix(
                self.config.seed,
                epoch,
                u64::MAX,
            )));
        }
        order
    }

    /// The sample at `position` of `epoch`: deterministic for the loader's seed.
    pub fn sample(&self, epoch: u64, position: usize, mosaic: Mosaic) -> Result<Sample> {
        let order = self.epoch_order(epoch);
        self.sample_at(order[position], epoch, position, mosaic)
    }

    fn sample_at(
        &self,
        index: usize,
        epoch: u64,
        position: usize,
        mosaic: Mosaic,
    ) -> Result<Sample> {
        let mut rng = ChaCha8Rng::seed_from_u64(mix(self.config.seed, epoch, position as u64));
        let mut resizer = Resizer::new();
        let s = self.config.imgsz;
        let Some(aug) = &self.config.augment else {
            return self.letterboxed(index, &mut resizer);
        };
        let use_mosaic =
            mosaic == Mosaic::On && aug.mosaic > 0.0 && rng.random::<f32>() < aug.mosaic;
        let (mut image, mut labels) = if use_mosaic {
            let others: Vec<usize> = (0..3)
                .map(|_| rng.random_range(0..self.records.len()))
                .collect();
            self.mosaic(index, &others, aug, &mut rng, &mut resizer)?
        } else {
            self.affine_single(index, aug, &mut rng, &mut resizer)?
        };
        let gains = [
            1.0 + rng.random_range(-1.0f32..=1.0) * aug.hsv_h,
            1.0 + rng.random_range(-1.0f32..=1.0) * aug.hsv_s,
            1.0 + rng.random_range(-1.0f32..=1.0) * aug.hsv_v,
        ];
        if aug.hsv_h > 0.0 || aug.hsv_s > 0.0 || aug.hsv_v > 0.0 {
            hsv_jitter(&mut image, gains);
        }
        if rng.random::<f32>() < aug.fliplr {
            flip_horizontal(&mut image, &mut labels);
        }
        if aug.grayscale > 0.0 && rng.random::<f32>() < aug.grayscale {
            to_grey(&mut image);
        }
        Ok(Sample {
            image,
            labels: to_norm(&labels, s, s),
            source: self.records[index].image.clone(),
            letterbox: None,
        })
    }

    /// Validation: the whole image letterboxed into `imgsz` x `imgsz`.
    fn letterboxed(&self, index: usize, resizer: &mut Resizer) -> Result<Sample> {
        let s = self.config.imgsz;
        let loaded = self.loaded(index, resizer)?;
        let (canvas, letterbox) = letterbox_resized(resizer, &loaded.image, loaded.orig, (s, s));
        let m = ScaleShift {
            s: 1.0,
            tx: letterbox.pad_x,
            ty: letterbox.pad_y,
        };
        let labels = transform_labels(&loaded.labels, m, s, s);
        Ok(Sample {
            image: canvas,
            labels: to_norm(&labels, s, s),
            source: self.records[index].image.clone(),
            letterbox: Some(letterbox),
        })
    }

    /// One image, letterboxed then scaled and shifted at random (the non-mosaic training path).
    fn affine_single(
        &self,
        index: usize,
        aug: &AugmentConfig,
        rng: &mut ChaCha8Rng,
        resizer: &mut Resizer,
    ) -> Result<(image::RgbImage, Vec<PxLabel>)> {
        let s = self.config.imgsz as f32;
        let loaded = self.loaded(index, resizer)?;
        let (w, h) = loaded.image.dimensions();
        let fit = Letterbox::fit((w, h), (self.config.imgsz, self.config.imgsz), true);
        // The letterboxed image has its centre at s/2; the affine scales about that centre and
        // moves it to a random point near the middle of the output.
        let (sc, tx, ty) = random_affine(aug, rng, s);
        let m = ScaleShift {
            s: sc * fit.scale,
            tx: sc * (fit.pad_x - s / 2.0) + tx,
            ty: sc * (fit.pad_y - s / 2.0) + ty,
        };
        let pre = ScaleShift {
            s: fit.scale,
            tx: fit.pad_x,
            ty: fit.pad_y,
        };
        let labels: Vec<PxLabel> =
            transform_labels(&loaded.labels, pre, self.config.imgsz, self.config.imgsz);
        let post = ScaleShift {
            s: sc,
            tx: tx - sc * s / 2.0,
            ty: ty - sc * s / 2.0,
        };
        let mut out = grey_canvas(self.config.imgsz, self.config.imgsz);
        place_scaled(resizer, &loaded.image, [0, 0, w, h], m, &mut out);
        Ok((
            out,
            transform_labels(&labels, post, self.config.imgsz, self.config.imgsz),
        ))
    }

    /// Ultralytics `Mosaic._mosaic4` followed by `RandomPerspective` with a border of -s/2: four
    /// images around a random centre of a 2s x 2s canvas, scaled and shifted into s x s.
    fn mosaic(
        &self,
        index: usize,
        others: &[usize],
        aug: &AugmentConfig,
        rng: &mut ChaCha8Rng,
        resizer: &mut Resizer,
    ) -> Result<(image::RgbImage, Vec<PxLabel>)> {
        let s = self.config.imgsz as i64;
        let sf = s as f32;
        let xc = rng.random_range(s as f32 / 2.0..1.5 * s as f32) as i64;
        let yc = rng.random_range(s as f32 / 2.0..1.5 * s as f32) as i64;
        let (sc, tx, ty) = random_affine(aug, rng, sf);
        // canvas -> output: out = sc * (p - s) + (tx, ty), the canvas centre being (s, s).
        let to_out = |padw: f32, padh: f32| ScaleShift {
            s: sc,
            tx: sc * (padw - sf) + tx,
            ty: sc * (padh - sf) + ty,
        };
        let mut out = grey_canvas(s as u32, s as u32);
        let mut labels = Vec::new();
        for (i, idx) in std::iter::once(index)
            .chain(others.iter().copied())
            .enumerate()
        {
            let loaded = self.loaded(idx, resizer)?;
            let (w, h) = (loaded.image.width() as i64, loaded.image.height() as i64);
            let (a, b) = match i {
                0 => {
                    let a = [(xc - w).max(0), (yc - h).max(0), xc, yc];
                    (a, [w - (a[2] - a[0]), h - (a[3] - a[1]), w, h])
                }
                1 => {
                    let a = [xc, (yc - h).max(0), (xc + w).min(2 * s), yc];
                    (a, [0, h - (a[3] - a[1]), w.min(a[2] - a[0]), h])
                }
                2 => {
                    let a = [(xc - w).max(0), yc, xc, (2 * s).min(yc + h)];
                    (a, [w - (a[2] - a[0]), 0, w, (a[3] - a[1]).min(h)])
                }
                _ => {
                    let a = [xc, yc, (xc + w).min(2 * s), (2 * s).min(yc + h)];
                    (a, [0, 0, w.min(a[2] - a[0]), (a[3] - a[1]).min(h)])
                }
            };
            let (padw, padh) = ((a[0] - b[0]) as f32, (a[1] - b[1]) as f32);
            if b[2] > b[0] && b[3] > b[1] {
                let crop = [b[0] as u32, b[1] as u32, b[2] as u32, b[3] as u32];
                place_scaled(resizer, &loaded.image, crop, to_out(padw, padh), &mut out);
            }
            // Labels: shifted onto the canvas and clipped to it (as the mosaic does), then mapped.
            let on_canvas = transform_labels(
                &loaded.labels,
                ScaleShift {
                    s: 1.0,
                    tx: padw,
                    ty: padh,
                },
                2 * s as u32,
                2 * s as u32,
            );
            labels.extend(transform_labels(
                &on_canvas,
                to_out(0.0, 0.0),
                s as u32,
                s as u32,
            ));
        }
        Ok((out, labels))
    }

    /// The image decoded and resized so its long side is `imgsz`, from the cache when enabled.
    fn loaded(&self, index: usize, resizer: &mut Resizer) -> Result<Arc<Loaded>> {
        if self.config.cache == Cache::Ram
            && let Some(hit) = self.cache[index].get()
        {
            return Ok(hit.clone());
        }
        let record = &self.records[index];
        let original = crate::imageio::load_rgb(&record.image)?;
        let orig = original.dimensions();
        let image = resize_long_side(resizer, &original, self.config.imgsz);
        let labels = to_px(&record.labels, image.width(), image.height());
        let loaded = Arc::new(Loaded {
            image,
            labels,
            orig,
        });
        if self.config.cache == Cache::Ram {
            let _ = self.cache[index].set(loaded.clone());
        }
        Ok(loaded)
    }

    /// Build a batch from samples (the pixel conversion runs in parallel on the current rayon
    /// pool: at 640 it costs as much as the augmentation).
    pub fn collate(samples: Vec<Sample>) -> Batch {
        let n = samples.len();
        let (w, h) = samples
            .first()
            .map(|s| s.image.dimensions())
            .unwrap_or((0, 0));
        let plane = (w * h) as usize;
        let mut images = vec![0f32; n * 3 * plane];
        if plane > 0 {
            images
                .par_chunks_mut(3 * plane)
                .zip(samples.par_iter())
                .for_each(|(dst, s)| planar_into(&s.image, dst));
        }
        let mut targets = Vec::new();
        let mut sources = Vec::with_capacity(n);
        let mut letterboxes = Vec::with_capacity(n);
        for (i, s) in samples.into_iter().enumerate() {
            for l in &s.labels {
                targets.push([
                    i as f32,
                    l.class as f32,
                    l.bbox.cx,
                    l.bbox.cy,
                    l.bbox.w,
                    l.bbox.h,
                ]);
            }
            sources.push(s.source);
            letterboxes.push(s.letterbox);
        }
        Batch {
            images,
            shape: [n, 3, h as usize, w as usize],
            targets,
            sources,
            letterboxes,
        }
    }

    /// Batch `b` of `epoch`, built on the worker threads.
    pub fn batch(&self, epoch: u64, b: usize, mosaic: Mosaic) -> Result<Batch> {
        let order = self.epoch_order(epoch);
        self.batch_from_order(&order, epoch, b, mosaic)
    }

    fn batch_from_order(
        &self,
        order: &[usize],
        epoch: u64,
        b: usize,
        mosaic: Mosaic,
    ) -> Result<Batch> {
        let bs = self.config.batch_size;
        let positions: Vec<usize> = (b * bs..((b + 1) * bs).min(order.len())).collect();
        self.pool.install(|| {
            let samples = positions
                .par_iter()
                .map(|&p| self.sample_at(order[p], epoch, p, mosaic))
                .collect::<Result<Vec<_>>>()?;
            Ok(Self::collate(samples))
        })
    }

    /// Every batch of `epoch`, in order, prepared ahead by a producer thread (at most `prefetch`
    /// batches wait in memory). Dropping the iterator stops the producer.
    pub fn epoch(&self, epoch: u64, mosaic: Mosaic) -> EpochBatches {
        self.epoch_from(epoch, 0, mosaic)
    }

    /// Like [`Loader::epoch`], starting at batch `first` (resuming an interrupted epoch).
    pub fn epoch_from(&self, epoch: u64, first: usize, mosaic: Mosaic) -> EpochBatches {
        let (tx, rx) = crossbeam_channel::bounded(self.config.prefetch.max(1));
        let this = self.clone();
        let total = self.batches_per_epoch();
        let producer = std::thread::Builder::new()
            .name("gazegate-loader".into())
            .spawn(move || {
                let order = this.epoch_order(epoch);
                for b in first..total {
                    let batch = this.batch_from_order(&order, epoch, b, mosaic);
                    let failed = batch.is_err();
                    if tx.send(batch).is_err() || failed {
                        break;
                    }
                }
            })
            .expect("spawn the loader thread");
        EpochBatches {
            rx,
            _producer: producer,
            remaining: total.saturating_sub(first),
        }
    }
}

/// The batches of one epoch, in order.
pub struct EpochBatches {
    rx: crossbeam_channel::Receiver<Result<Batch>>,
    _producer: std::thread::JoinHandle<()>,
    remaining: usize,
}

impl Iterator for EpochBatches {
    type Item = Result<Batch>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.remaining == 0 {
            return None;
        }
        let item = self.rx.recv().ok()?;
        self.remaining = if item.is_err() { 0 } else { self.remaining - 1 };
        Some(item)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        (self.remaining, Some(self.remaining))
    }
}

/// Scale in `[1 - scale, 1 + scale]` and the output position of the image centre,
/// `U(0.5 -+ translate) * s` (Ultralytics `RandomPerspective` with rotation, shear and
/// perspective at 0).
fn random_affine(aug: &AugmentConfig, rng: &mut ChaCha8Rng, s: f32) -> (f32, f32, f32) {
    let sc = rng
        .random_range(1.0 - aug.scale..=1.0 + aug.scale)
        .max(1e-3);
    let tx = rng.random_range(0.5 - aug.translate..=0.5 + aug.translate) * s;
    let ty = rng.random_range(0.5 - aug.translate..=0.5 + aug.translate) * s;
    (sc, tx, ty)
}

/// SplitMix64-style mixing of the seed with an epoch and a position, so neighbouring samples get
/// unrelated streams.
fn mix(seed: u64, epoch: u64, position: u64) -> u64 {
    let mut z = seed
        ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ position.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
