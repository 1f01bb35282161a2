//! Domain randomisation (`dataset synth --randomize`): the same scenes, restyled far beyond the
//! renderer's own variety, so a detector pretrained on them meets footage that looks unlike any
//! one renderer. A scene's geometry and labels are kept; what changes is how it looks: lighting
//! (exposure, white balance, gradient, vignette), the camera (sensor noise, motion and defocus
//! blur, JPEG quality, gamma, a roll of the head), the board and tape of every carton, skin tones
//! and gloves. A roll turns the labels and the gaze with the picture.
//!
//! It draws from its own random stream, so `--randomize` restyles exactly the scenes the same
//! seed gives without it, and a seed still gives byte-identical output.

use gazegate_dataset::{Label, XyxyPx};
use image::RgbImage;
use imageproc::geometric_transformations::{Border, Interpolation, Projection, warp};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::palette::{pick, vary};
use super::scene::{BlurDirection, MotionBlur, Rgb, Scene, Tape};

/// Carton boards beyond brown kraft: white-coated, grey recycled, dark, and dyed boards.
const BOARDS: [Rgb; 10] = [
    [232, 228, 218],
    [200, 198, 190],
    [140, 136, 128],
    [112, 80, 52],
    [90, 62, 40],
    [176, 60, 50],
    [60, 96, 150],
    [70, 120, 80],
    [220, 190, 70],
    [30, 30, 32],
];

/// Tapes beyond brown and clear: white, printed red / blue / yellow, black.
const TAPES: [Rgb; 6] = [
    [240, 240, 236],
    [200, 40, 40],
    [40, 80, 180],
    [236, 200, 40],
    [28, 28, 30],
    [190, 170, 130],
];

/// Glove colours of warehouse work: nitrile blue and black, hi-vis orange and yellow, grey and
/// white knit, green.
const GLOVES: [Rgb; 7] = [
    [60, 110, 200],
    [30, 30, 34],
    [240, 120, 30],
    [220, 220, 50],
    [150, 150, 150],
    [236, 236, 230],
    [60, 140, 80],
];

/// The skin range, lightest to darkest: tones are drawn along it, not from a few fixed ones.
const SKIN_RANGE: [Rgb; 2] = [[250, 218, 196], [72, 46, 32]];

/// How one image is restyled beyond the scene itself: the JPEG quality it is written at and a
/// gamma for its tones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Restyle {
    /// JPEG quality, 35 to 95.
    pub jpeg_quality: u8,
    /// Gamma applied to the rendered image (1 = none).
    pub gamma: f32,
    /// The head's roll, degrees clockwise (0 in half the frames, else up to ±8).
    pub roll_deg: f32,
}

/// The random stream of image `index`'s restyling (apart from the scene's own).
pub fn restyle_rng(seed: u64, index: usize) -> ChaCha8Rng {
    // A stream the scene's `image_rng` never uses.
    super::image_rng(seed ^ 0x5eed_d0a1_7a11_0c8e, index)
}

/// Restyle `scene` in place and choose how its image is finished.
pub fn randomize(scene: &mut Scene, rng: &mut impl Rng) -> Restyle {
    let w = scene.width as f32;
    let l = &mut scene.lighting;
    let warm = rng.random_range(-0.25..0.25f32);
    l.exposure = rng.random_range(0.45..1.55);
    l.tint = [
        1.0 + warm,
        1.0 + rng.random_range(-0.1..0.1),
        1.0 - warm + rng.random_range(-0.05..0.05),
    ];
    l.vignette = rng.random_range(0.0..0.65);
    l.noise_sigma = rng.random_range(1.0..16.0);
    l.motion_blur = rng.random_bool(0.5).then(|| MotionBlur {
        direction: pick(
            rng,
            &[
                BlurDirection::Horizontal,
                BlurDirection::Vertical,
                BlurDirection::Diagonal,
                BlurDirection::AntiDiagonal,
            ],
        ),
        length: ((w / 640.0) * rng.random_range(3.0..22.0)).round().max(2.0) as u32,
    });
    l.defocus = rng.random_range(0..3);
    for carton in &mut scene.cartons {
        if rng.random_bool(0.6) {
            carton.look.board = vary(rng, &BOARDS, 0.1);
        }
        let colour = vary(rng, &TAPES, 0.08);
        match &mut carton.look.tape {
            Tape::None => {}
            Tape::Seam { colour: c, .. }
            | Tape::Band { colour: c, .. }
            | Tape::HTape { colour: c, .. } => {
                *c = colour;
            }
        }
    }
    let t = rng.random_range(0.0..1.0f32);
    let skin = std::array::from_fn(|i| {
        let (a, b) = (f32::from(SKIN_RANGE[0][i]), f32::from(SKIN_RANGE[1][i]));
        (a + (b - a) * t).round() as u8
    });
    let glove = rng.random_bool(0.5).then(|| vary(rng, &GLOVES, 0.1));
    for hand in &mut scene.hands {
        hand.worker.skin = skin;
        hand.worker.glove = glove;
    }
    Restyle {
        jpeg_quality: rng.random_range(35..=95),
        gamma: rng.random_range(0.7..1.4),
        roll_deg: if rng.random_bool(0.5) {
            rng.random_range(-8.0..8.0)
        } else {
            0.0
        },
    }
}

/// The roll of `deg` degrees about the frame's centre, zoomed just enough that the turned
/// picture still fills the frame (no empty corners, as a real camera has none).
pub fn roll(width: u32, height: u32, deg: f32) -> Projection {
    let (w, h) = (width as f32, height as f32);
    let t = deg.to_radians();
    let zoom = t.cos().abs() + t.sin().abs() * (w / h).max(h / w);
    Projection::translate(w / 2.0, h / 2.0)
        * Projection::rotate(t)
        * Projection::scale(zoom, zoom)
        * Projection::translate(-w / 2.0, -h / 2.0)
}

/// `img` turned by `projection`.
pub fn roll_image(img: &RgbImage, projection: Projection) -> RgbImage {
    warp(img, projection, Interpolation::Bilinear, Border::Replicate)
}

/// The labels turned with the picture: each box the bounds of its turned corners, clipped to the
/// frame. A box that leaves the frame (or keeps under 2 px a side) is `None`, so indices into the
/// labels stay valid.
pub fn roll_labels(
    labels: &[Label],
    projection: Projection,
    width: u32,
    height: u32,
) -> Vec<Option<Label>> {
    let (w, h) = (width as f32, height as f32);
    labels
        .iter()
        .map(|l| {
            let b = l.bbox.to_xyxy_px(w, h);
            let corners =
                [(b.x1, b.y1), (b.x2, b.y1), (b.x1, b.y2), (b.x2, b.y2)].map(|c| projection * c);
            let xs = corners.map(|c| c.0);
            let ys = corners.map(|c| c.1);
            let turned = XyxyPx {
                x1: xs.iter().copied().fold(f32::INFINITY, f32::min),
                y1: ys.iter().copied().fold(f32::INFINITY, f32::min),
                x2: xs.iter().copied().fold(f32::NEG_INFINITY, f32::max),
                y2: ys.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            }
            .clip(w, h);
            (turned.width() >= 2.0 && turned.height() >= 2.0).then(|| Label {
                class: l.class,
                bbox: turned.to_xywh_norm(w, h),
            })
        })
        .collect()
}

/// Apply `gamma` to every channel of `img`.
pub fn apply_gamma(img: &mut image::RgbImage, gamma: f32) {
    if (gamma - 1.0).abs() < 1e-3 {
        return;
    }
    let table: [u8; 256] = std::array::from_fn(|v| {
        ((v as f32 / 255.0).powf(gamma) * 255.0)
            .round()
            .clamp(0.0, 255.0) as u8
    });
    for p in img.pixels_mut() {
        p.0 = p.0.map(|v| table[usize::from(v)]);
    }
}
