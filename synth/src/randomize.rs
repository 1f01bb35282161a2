//! Domain randomisation (`dataset synth --randomize`): the same scene draws, restyled far beyond
//! the renderer's own variety, so a detector pretrained on them meets footage that looks unlike
//! any one renderer. What changes is how a scene looks and where it is seen from: lighting
//! (exposure, white balance, gradient, vignette), the camera (its height, a turn of the head in
//! roll, pitch and yaw, sensor noise, motion and defocus blur, JPEG quality, gamma), the board
//! and tape of every carton, skin tones and gloves. A turn moves the labels and the gaze with the
//! picture.
//!
//! Two styles draw from disjoint colour sets: [`Style::Wide`] for pretraining and
//! [`Style::HeldOut`] (boards, tapes and gloves of other colours under a stronger colour cast)
//! for measuring how a checkpoint transfers to a look it never saw.
//!
//! It draws from its own random stream, so a seed still gives byte-identical output.

use gazegate_dataset::{Label, XyxyPx};
use image::RgbImage;
use imageproc::geometric_transformations::{Border, Interpolation, Projection, warp};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::geom::visible_label;
use super::palette::{pick, vary};
use super::scene::{BlurDirection, MotionBlur, Rgb, Scene, Tape};
use super::surfaces::Surfaces;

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

/// Boards, tapes and gloves of the held-out style: purple, teal, pink, orange and lime boards;
/// green, purple, orange and cyan tapes; red, purple, pink and leather gloves. None is near a
/// colour of [`Style::Wide`] or of the renderer.
const HELD_OUT_BOARDS: [Rgb; 5] = [
    [120, 70, 140],
    [40, 130, 130],
    [220, 130, 160],
    [236, 128, 36],
    [150, 200, 60],
];
const HELD_OUT_TAPES: [Rgb; 4] = [
    [40, 160, 60],
    [130, 50, 160],
    [250, 140, 30],
    [40, 190, 210],
];
const HELD_OUT_GLOVES: [Rgb; 4] = [
    [190, 30, 30],
    [110, 60, 160],
    [230, 120, 170],
    [120, 80, 45],
];

/// Which randomised look [`randomize`] draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Style {
    /// The pretraining style: boards, tapes and gloves from the warehouse's usual colours, white
    /// balance within ±25% warm or cold.
    #[default]
    Wide,
    /// A style [`Style::Wide`] never shows: other board, tape and glove colours and a colour cast
    /// of 30-45% (sodium or cold LED light); every carton's board changes.
    HeldOut,
    /// [`Style::Wide`], but gloves of any colour (hue anywhere on the circle, saturation
    /// 0.25-0.9, value 0.3-0.95) instead of its seven: the hand on the carton is what tells a
    /// grasp, and gloves come in every colour.
    WideGloves,
    /// [`Style::WideGloves`] on textured surfaces under cast shadows: grime on the floor and
    /// walls, and in two images of three 1-3 shadows of things out of view (bands and blobs with
    /// soft or hard edges) over everything, cartons and hands included.
    WideSurfaces,
}

struct Palettes {
    boards: &'static [Rgb],
    tapes: &'static [Rgb],
    gloves: &'static [Rgb],
    /// The range of the white balance's warm (or, negated, cold) shift.
    cast: std::ops::Range<f32>,
    /// The probability that a carton's board changes.
    new_board: f64,
    /// Gloves of any colour rather than from `gloves`.
    any_glove: bool,
}

impl Style {
    fn palettes(self) -> Palettes {
        match self {
            Style::Wide | Style::WideGloves | Style::WideSurfaces => Palettes {
                boards: &BOARDS,
                tapes: &TAPES,
                gloves: &GLOVES,
                cast: 0.0..0.25,
                new_board: 0.6,
                any_glove: self != Style::Wide,
            },
            Style::HeldOut => Palettes {
                boards: &HELD_OUT_BOARDS,
                tapes: &HELD_OUT_TAPES,
                gloves: &HELD_OUT_GLOVES,
                cast: 0.3..0.45,
                new_board: 1.0,
                any_glove: false,
            },
        }
    }
}

/// The skin range, lightest to darkest: tones are drawn along it, not from a few fixed ones.
const SKIN_RANGE: [Rgb; 2] = [[250, 218, 196], [72, 46, 32]];

/// How one image is restyled beyond the scene itself: the JPEG quality it is written at, a
/// gamma for its tones and a turn of the head.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Restyle {
    /// JPEG quality, 35 to 95.
    pub jpeg_quality: u8,
    /// Gamma applied to the rendered image (1 = none).
    pub gamma: f32,
    /// How the head turns beyond the scene's own view.
    pub turn: HeadTurn,
}

/// A turn of the head, degrees; each axis is 0 in half the frames, else up to ±8.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadTurn {
    /// About the line of sight: the picture turns clockwise (positive).
    pub roll_deg: f32,
    /// Up (positive) or down.
    pub pitch_deg: f32,
    /// Right (positive) or left.
    pub yaw_deg: f32,
}

/// The camera's height for a randomised scene, metres: a crouching to a tall worker.
pub fn eye_height(rng: &mut impl Rng) -> f32 {
    rng.random_range(1.0..2.0)
}

/// The random stream of image `index`'s restyling (apart from the scene's own).
pub fn restyle_rng(seed: u64, index: usize) -> ChaCha8Rng {
    // A stream the scene's `image_rng` never uses.
    super::image_rng(seed ^ 0x5eed_d0a1_7a11_0c8e, index)
}

/// Restyle `scene` in place in `style` and choose how its image is finished.
pub fn randomize(scene: &mut Scene, style: Style, rng: &mut impl Rng) -> Restyle {
    let p = style.palettes();
    let w = scene.width as f32;
    let l = &mut scene.lighting;
    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let warm = sign * rng.random_range(p.cast.clone());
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
        if rng.random_bool(p.new_board) {
            carton.look.board = vary(rng, p.boards, 0.1);
        }
        let colour = vary(rng, p.tapes, 0.08);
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
    let glove = rng.random_bool(0.5).then(|| match p.any_glove {
        true => any_colour(rng),
        false => vary(rng, p.gloves, 0.1),
    });
    for hand in &mut scene.hands {
        hand.worker.skin = skin;
        hand.worker.glove = glove;
    }
    if style == Style::WideSurfaces {
        scene.surfaces = Some(Surfaces::random(scene.width, scene.height, rng));
    }
    Restyle {
        jpeg_quality: rng.random_range(35..=95),
        gamma: rng.random_range(0.7..1.4),
        turn: HeadTurn {
            roll_deg: up_to_8_deg(rng),
            pitch_deg: up_to_8_deg(rng),
            yaw_deg: up_to_8_deg(rng),
        },
    }
}

/// A colour of any hue, saturation 0.25-0.9 and value 0.3-0.95 (HSV to RGB).
fn any_colour(rng: &mut impl Rng) -> Rgb {
    let h = rng.random_range(0.0..6.0f32);
    let (s, v) = (
        rng.random_range(0.25..0.9f32),
        rng.random_range(0.3..0.95f32),
    );
    let c = v * s;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    [r, g, b].map(|k| ((k + v - c) * 255.0).round() as u8)
}

fn up_to_8_deg(rng: &mut impl Rng) -> f32 {
    if rng.random_bool(0.5) {
        rng.random_range(-8.0..8.0)
    } else {
        0.0
    }
}

impl HeadTurn {
    /// How the picture of a `width` x `height` pinhole camera moves under this turn, `None` for
    /// no turn. A pure rotation of a pinhole camera moves its image by the homography
    /// H = K R K^-1, exact for any scene; it is zoomed just enough about the centre that the
    /// turned picture still fills the frame (no empty corners, as a real camera has none).
    pub fn projection(&self, width: u32, height: u32) -> Option<Projection> {
        if *self == HeadTurn::default() {
            return None;
        }
        let (w, h) = (width as f32, height as f32);
        // The sampler's nominal focal length (0.8 of the width, ±10%).
        let f = 0.8 * w;
        let (cr, sr) = (
            self.roll_deg.to_radians().cos(),
            self.roll_deg.to_radians().sin(),
        );
        let (cp, sp) = (
            self.pitch_deg.to_radians().cos(),
            self.pitch_deg.to_radians().sin(),
        );
        let (cy, sy) = (
            self.yaw_deg.to_radians().cos(),
            self.yaw_deg.to_radians().sin(),
        );
        let roll = [cr, -sr, 0.0, sr, cr, 0.0, 0.0, 0.0, 1.0];
        let pitch = [1.0, 0.0, 0.0, 0.0, cp, sp, 0.0, -sp, cp];
        let yaw = [cy, 0.0, -sy, 0.0, 1.0, 0.0, sy, 0.0, cy];
        let k = [f, 0.0, w / 2.0, 0.0, f, h / 2.0, 0.0, 0.0, 1.0];
        let k_inv = [
            1.0 / f,
            0.0,
            -w / (2.0 * f),
            0.0,
            1.0 / f,
            -h / (2.0 * f),
            0.0,
            0.0,
            1.0,
        ];
        let hom = [k, roll, pitch, yaw, k_inv]
            .into_iter()
            .reduce(mat3)
            .expect("five factors");
        let hom = Projection::from_matrix(hom)?;
        let zoomed = |z: f32| {
            Projection::translate(w / 2.0, h / 2.0)
                * Projection::scale(z, z)
                * Projection::translate(-w / 2.0, -h / 2.0)
                * hom
        };
        // The output's corners must come from inside the source; 8° a side needs a zoom of
        // about 1.6 at most, so the search ends well before 3.
        let inside = |p: Projection| {
            let back = p.invert();
            [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
                .into_iter()
                .all(|c| {
                    let (x, y) = back * c;
                    (-0.5..=w + 0.5).contains(&x) && (-0.5..=h + 0.5).contains(&y)
                })
        };
        let zoom = (0..200)
            .map(|i| 1.0 + 0.01 * i as f32)
            .find(|&z| inside(zoomed(z)))
            .unwrap_or(3.0);
        Some(zoomed(zoom))
    }
}

/// The product `a b` of two row-major 3x3 matrices.
fn mat3(a: [f32; 9], b: [f32; 9]) -> [f32; 9] {
    std::array::from_fn(|i| {
        let (r, c) = (i / 3, i % 3);
        (0..3).map(|k| a[r * 3 + k] * b[k * 3 + c]).sum()
    })
}

/// `img` turned by `projection`.
pub fn turn_image(img: &RgbImage, projection: Projection) -> RgbImage {
    warp(img, projection, Interpolation::Bilinear, Border::Replicate)
}

/// The labels turned with the picture: each box the bounds of its turned corners, clipped to the
/// frame. A box that leaves the frame (or keeps under 2 px a side) is `None`, so indices into the
/// labels stay valid.
pub fn turn_labels(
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
            visible_label(l.class, turned, w, h)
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The gloves `style` puts on 400 scenes of recordings' phases (those with gloves).
    fn gloves(style: Style) -> Vec<Rgb> {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        (0..400)
            .filter_map(|_| {
                let mut scene = crate::recording::phase_scene(&mut rng, 160, 120, Some(1.6));
                randomize(&mut scene, style, &mut rng);
                scene.hands.first().and_then(|h| h.worker.glove)
            })
            .collect()
    }

    /// Which sixth of the hue circle `c` lies in (none for a grey).
    fn sextant([r, g, b]: Rgb) -> Option<u8> {
        let (r, g, b) = (f32::from(r), f32::from(g), f32::from(b));
        let (max, min) = (r.max(g).max(b), r.min(g).min(b));
        if max - min < 20.0 {
            return None;
        }
        let h = if max == r {
            ((g - b) / (max - min)).rem_euclid(6.0)
        } else if max == g {
            (b - r) / (max - min) + 2.0
        } else {
            (r - g) / (max - min) + 4.0
        };
        Some(h as u8)
    }

    #[test]
    fn wide_gloves_come_in_every_hue_where_the_wide_style_has_its_seven() {
        let any = gloves(Style::WideGloves);
        let seen: std::collections::BTreeSet<u8> = any.iter().filter_map(|&c| sextant(c)).collect();
        assert_eq!(seen.len(), 6, "every sixth of the hue circle: {seen:?}");
        // The wide style's gloves stay near its palette (varied by 10 % and a few levels).
        for c in gloves(Style::Wide) {
            let near = GLOVES
                .iter()
                .any(|p| (0..3).all(|i| (i32::from(p[i]) - i32::from(c[i])).abs() <= 40));
            assert!(near, "{c:?} is none of the wide style's gloves");
        }
        // And some of the any-colour gloves are far from every one of them.
        let far = any.iter().filter(|c| {
            GLOVES
                .iter()
                .all(|p| (0..3).any(|i| (i32::from(p[i]) - i32::from(c[i])).abs() > 60))
        });
        assert!(far.count() > any.len() / 4, "{any:?}");
    }
}
