//! Test looks (`--look`): footage that differs from the renderer in kind, not only in colour, to
//! measure how a checkpoint transfers to a user's camera and site (issue 41). Neither look is in
//! any training set the project ships or recommends.
//!
//! - [`TestLook::Workshop`] changes materials, light and the hand model: a textured floor in
//!   perspective (tiles, planks or a steel checker plate), sunlight through window blinds laid
//!   across everything, knitted mitten gloves in place of fingered hands.
//! - [`TestLook::Lens`] changes the optics: the barrel distortion and colour fringes of a
//!   glasses' wide-angle scene camera, a sensor of half the resolution, defocus, and heavy JPEG.
//!   Boxes and gaze move with the picture. It is the look kept out of every decision: only the
//!   final measurement (`bench finetune`) sees it.
//!
//! Each look draws from its own random stream, so a seed still gives byte-identical output.

use gazegate_dataset::{Label, XyxyPx};
use image::{Rgb as Px, RgbImage};
use imageproc::geometric_transformations::{Border, Interpolation, warp_with};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::geom::{Pt, visible_label};
use super::palette::{pick, shade, vary};
use super::scene::{Carton, Rgb, Scene};
pub use super::workshop::{Blinds, FloorPattern, Workshop};

/// A look the renderer's own footage never has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TestLook {
    /// Other materials, light and hands (the look to tune on).
    Workshop,
    /// Other optics (the look kept for the final measurement).
    Lens,
}

impl TestLook {
    /// Its name on the command line and in folder names.
    pub fn name(self) -> &'static str {
        match self {
            TestLook::Workshop => "workshop",
            TestLook::Lens => "lens",
        }
    }
}

/// The random stream of image (or recording phase) `index`'s test look.
pub fn look_rng(seed: u64, index: usize) -> ChaCha8Rng {
    // A stream neither the scene's `image_rng` nor `restyle_rng` uses.
    super::image_rng(seed ^ 0x10c5_7e57_1a55_0041, index)
}

/// Dress `scene` in the workshop look: its floor and light, mittens on both hands.
pub fn dress_workshop(scene: &mut Scene, rng: &mut impl Rng) {
    let floor = match rng.random_range(0..3) {
        0 => FloorPattern::Tiles {
            side_m: rng.random_range(0.3..0.6),
            grout: vary(rng, &[[70, 70, 70], [200, 200, 196], [120, 100, 80]], 0.1),
        },
        1 => FloorPattern::Planks {
            width_m: rng.random_range(0.12..0.25),
        },
        _ => FloorPattern::CheckerPlate {
            pitch_m: rng.random_range(0.04..0.08),
        },
    };
    let b = &mut scene.backdrop;
    (b.floor_near, b.floor_far) = match floor {
        FloorPattern::Tiles { .. } => {
            let c = vary(rng, &[[190, 184, 170], [150, 60, 50], [90, 90, 96]], 0.1);
            (c, shade(c, 0.8))
        }
        FloorPattern::Planks { .. } => {
            let c = vary(rng, &[[160, 110, 64], [196, 150, 100], [110, 74, 44]], 0.1);
            (c, shade(c, 0.8))
        }
        FloorPattern::CheckerPlate { .. } => ([168, 170, 172], [130, 132, 136]),
    };
    let blinds = rng.random_bool(0.65).then(|| Blinds {
        angle: rng.random_range(-0.9..0.9f32) + std::f32::consts::FRAC_PI_2,
        period_px: scene.width as f32 * rng.random_range(0.05..0.12),
        shadow: rng.random_range(0.45..0.7),
    });
    scene.workshop = Some(Workshop { floor, blinds });
    let glove = pick(
        rng,
        &[
            [120, 120, 124],
            [40, 60, 110],
            [170, 40, 40],
            [230, 226, 210],
        ],
    );
    for hand in &mut scene.hands {
        hand.worker.glove = Some(vary(rng, &[glove], 0.06));
        hand.worker.mittens = true;
    }
}

/// The floor's colour at pixel (`x`, `y`) where the plain floor there is `base`; `vanishing` is
/// the horizon's point straight ahead.
pub(crate) fn floor_colour(floor: FloorPattern, vanishing: Pt, x: f32, y: f32, base: Rgb) -> Rgb {
    let below = y - vanishing.y;
    if below < 2.0 {
        return base;
    }
    // Floor coordinates in metres for an eye height of 1.6 m and a focal length of the frame's
    // width: across is (x - vx) * eye / below, depth is focal * eye / below.
    let eye = 1.6;
    let across = (x - vanishing.x) * eye / below;
    let depth = 640.0 * eye / below;
    // Far away the pattern would alias: fade it out with its scale on screen.
    let fade = (below / 60.0).clamp(0.0, 1.0);
    let line = |v: f32, period: f32, width: f32| {
        let f = (v / period).rem_euclid(1.0);
        (f.min(1.0 - f) * period) < width
    };
    // Half a pixel's footprint on the floor, across and in depth, so thin lines never vanish
    // between samples.
    let (px_across, px_depth) = (0.5 * eye / below, 0.5 * depth / below);
    let k = match floor {
        FloorPattern::Tiles { side_m, grout } => {
            let on_grout = line(across, side_m, px_across.max(0.006))
                || line(depth, side_m, px_depth.max(0.006));
            if on_grout {
                return std::array::from_fn(|c| {
                    let (a, b) = (f32::from(base[c]), f32::from(grout[c]));
                    (a + (b - a) * fade).round() as u8
                });
            }
            let odd = ((across / side_m).floor() + (depth / side_m).floor()) as i64 % 2 != 0;
            if odd { 0.9 } else { 1.0 }
        }
        FloorPattern::Planks { width_m } => {
            let plank = (across / width_m).floor();
            let grain =
                (depth * 7.0 + plank * 1.7).sin() * 0.5 + (depth * 23.0 + plank).sin() * 0.3;
            if line(across, width_m, px_across.max(0.003)) {
                0.5
            } else {
                0.92 + 0.06 * grain + 0.04 * (plank * 12.9898).sin()
            }
        }
        FloorPattern::CheckerPlate { pitch_m } => {
            let u = (across + depth) / pitch_m;
            let v = (across - depth) / pitch_m;
            let lug = (u.rem_euclid(1.0) - 0.5).abs() < 0.12 && v.rem_euclid(2.0) < 1.0;
            if lug { 1.25 } else { 1.0 }
        }
    };
    shade(base, 1.0 + (k - 1.0) * fade)
}

/// Lay the blinds' shadows over the picture (after painting, before exposure).
pub(crate) fn cast_blinds(img: &mut RgbImage, blinds: Blinds) {
    let (dx, dy) = (blinds.angle.cos(), blinds.angle.sin());
    let soft = 0.12;
    for (x, y, px) in img.enumerate_pixels_mut() {
        let t = ((x as f32 * dx + y as f32 * dy) / blinds.period_px).rem_euclid(1.0);
        // Lit for half the period, shadowed for the other half, with soft edges between.
        let d = (t - 0.5).abs();
        let lit = ((d - 0.25) / soft + 0.5).clamp(0.0, 1.0);
        px.0 = shade(px.0, blinds.shadow + (1.0 - blinds.shadow) * lit);
    }
}

/// The optics of one pair of glasses: barrel distortion, colour fringes, resolution, defocus and
/// compression. A recording keeps one lens; a data set draws one per image.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Lens {
    /// Barrel strength: an output point at normalised radius r shows the scene at
    /// `r (1 + k r^2) / (1 + k)` (radius 1 at the frame's corner, which stays put).
    pub k: f32,
    /// Lateral chromatic aberration: red is magnified by `1 + fringe` and blue by `1 - fringe`.
    pub fringe: f32,
    /// The sensor's resolution as a share of the frame's (the picture is sampled down and up).
    pub resolution: f32,
    /// Defocus, Gaussian sigma in output pixels.
    pub defocus_px: f32,
    /// JPEG quality the frames are written at.
    pub jpeg_quality: u8,
}

impl Lens {
    /// A lens of the wide-angle kind eye trackers carry.
    pub fn random(rng: &mut impl Rng) -> Lens {
        Lens {
            k: rng.random_range(0.15..0.35),
            fringe: rng.random_range(0.002..0.006),
            resolution: rng.random_range(0.45..0.7),
            defocus_px: rng.random_range(0.6..1.6),
            jpeg_quality: rng.random_range(20..=45),
        }
    }

    /// Where the lens shows the scene's point `p` (pixels) in a `width` x `height` frame.
    pub fn forward(&self, width: u32, height: u32, p: Pt) -> Pt {
        let (c, r0) = centre_and_radius(width, height);
        let v = p.minus(c);
        let rs = v.norm() / r0;
        if rs == 0.0 {
            return p;
        }
        // Solve r (1 + k r^2) / (1 + k) = rs for r by Newton's method (monotone in r).
        let k = self.k;
        let mut r = rs;
        for _ in 0..8 {
            let f = r * (1.0 + k * r * r) / (1.0 + k) - rs;
            r -= f / ((1.0 + 3.0 * k * r * r) / (1.0 + k));
        }
        c.add_scaled(v, r / rs)
    }

    /// The scene's point the lens shows at output pixel `q`, for a channel magnified by `m`.
    fn source(&self, width: u32, height: u32, q: (f32, f32), m: f32) -> (f32, f32) {
        let (c, r0) = centre_and_radius(width, height);
        let (vx, vy) = (q.0 - c.x, q.1 - c.y);
        let r2 = (vx * vx + vy * vy) / (r0 * r0);
        let s = (1.0 + self.k * r2) / (1.0 + self.k) / m;
        (c.x + vx * s, c.y + vy * s)
    }

    /// The picture as this lens and sensor give it.
    pub fn apply(&self, img: &RgbImage) -> RgbImage {
        let (w, h) = img.dimensions();
        let channel = |m: f32| {
            warp_with(
                img,
                |x, y| self.source(w, h, (x, y), m),
                Interpolation::Bilinear,
                Border::Replicate,
            )
        };
        let (red, green, blue) = (
            channel(1.0 + self.fringe),
            channel(1.0),
            channel(1.0 - self.fringe),
        );
        let mut out = RgbImage::from_fn(w, h, |x, y| {
            Px([
                red.get_pixel(x, y)[0],
                green.get_pixel(x, y)[1],
                blue.get_pixel(x, y)[2],
            ])
        });
        let (sw, sh) = (
            ((w as f32 * self.resolution).round() as u32).max(8),
            ((h as f32 * self.resolution).round() as u32).max(8),
        );
        let small = image::imageops::resize(&out, sw, sh, image::imageops::FilterType::Triangle);
        out = image::imageops::resize(&small, w, h, image::imageops::FilterType::CatmullRom);
        imageproc::filter::gaussian_blur_f32(&out, self.defocus_px)
    }

    /// The scene's cartons' boxes as this lens shows them, in [`Scene::cartons`] order; `None`
    /// when under 2 px a side.
    pub fn labels(&self, scene: &Scene) -> Vec<Option<Label>> {
        let (wf, hf) = (scene.width as f32, scene.height as f32);
        scene
            .cartons
            .iter()
            .map(|carton| {
                let b = self.carton_box(scene.width, scene.height, carton);
                visible_label(carton.class(), b, wf, hf)
            })
            .collect()
    }

    /// A carton's box (pixels) as this lens shows it: the bounds of its silhouette's mapped
    /// outline (edges bow, so each is sampled), clipped to the frame.
    pub fn carton_box(&self, width: u32, height: u32, carton: &Carton) -> XyxyPx {
        let outline = carton.solid.silhouette();
        let mapped: Vec<Pt> = outline
            .iter()
            .zip(outline.iter().cycle().skip(1))
            .flat_map(|(&a, &b)| (0..8).map(move |i| a.lerp(b, i as f32 / 8.0)))
            .map(|p| self.forward(width, height, p))
            .collect();
        super::geom::bounds(mapped).clip(width as f32, height as f32)
    }
}

/// The frame's centre and its half diagonal (the normalising radius).
fn centre_and_radius(width: u32, height: u32) -> (Pt, f32) {
    let (w, h) = (width as f32, height as f32);
    (Pt::new(w / 2.0, h / 2.0), (w * w + h * h).sqrt() / 2.0)
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    fn lens() -> Lens {
        Lens {
            k: 0.3,
            fringe: 0.004,
            resolution: 0.5,
            defocus_px: 1.0,
            jpeg_quality: 30,
        }
    }

    #[test]
    fn forward_inverts_the_warps_mapping_and_keeps_the_corners_and_centre() {
        let l = lens();
        for q in [
            (10.0, 20.0),
            (300.0, 10.0),
            (160.0, 120.0),
            (0.0, 0.0),
            (319.0, 239.0),
        ] {
            let s = l.source(320, 240, q, 1.0);
            let back = l.forward(320, 240, Pt::new(s.0, s.1));
            assert!(
                (back.x - q.0).abs() < 1e-3 && (back.y - q.1).abs() < 1e-3,
                "{q:?} -> {s:?} -> {back:?}"
            );
        }
        let corner = l.forward(320, 240, Pt::new(0.0, 0.0));
        assert!(corner.x.abs() < 1e-3 && corner.y.abs() < 1e-3);
    }

    #[test]
    fn barrel_distortion_pushes_points_between_centre_and_corner_outwards() {
        // The edge's midpoint of the scene shows further out than it is: straight lines bow.
        let l = lens();
        let p = l.forward(320, 240, Pt::new(80.0, 120.0));
        assert!(p.x < 80.0 - 5.0, "{p:?}");
        assert!((p.y - 120.0).abs() < 1e-3);
    }

    #[test]
    fn a_lens_moves_every_carton_box_with_the_picture() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let scene = (0..50)
            .map(|_| Scene::random(&mut rng, 320, 240))
            .find(|s| !s.cartons.is_empty())
            .unwrap();
        let l = lens();
        let plain = scene.labels();
        let seen = l.labels(&scene);
        assert_eq!(seen.len(), plain.len());
        let img = l.apply(&scene.render(&mut rng));
        assert_eq!(img.dimensions(), (320, 240));
        for (a, b) in plain.iter().zip(&seen) {
            let b = b.expect("a carton this big stays in view");
            // Barrel distortion draws everything towards the centre.
            let (da, db) = (
                (a.bbox.cx - 0.5).hypot(a.bbox.cy - 0.5),
                (b.bbox.cx - 0.5).hypot(b.bbox.cy - 0.5),
            );
            assert!(db <= da + 1e-3, "{a:?} -> {b:?}");
        }
    }

    #[test]
    fn the_workshop_dresses_floor_light_and_hands() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut scene = (0..200)
            .map(|_| Scene::random(&mut rng, 320, 240))
            .find(|s| !s.hands.is_empty())
            .unwrap();
        let before = scene.render(&mut ChaCha8Rng::seed_from_u64(1));
        dress_workshop(&mut scene, &mut ChaCha8Rng::seed_from_u64(2));
        assert!(scene.workshop.is_some());
        assert!(
            scene
                .hands
                .iter()
                .all(|h| h.worker.mittens && h.worker.glove.is_some())
        );
        let after = scene.render(&mut ChaCha8Rng::seed_from_u64(1));
        assert_ne!(before, after);
    }

    #[test]
    fn blinds_darken_bands_and_leave_others_lit() {
        let mut img = RgbImage::from_pixel(64, 8, Px([200, 200, 200]));
        cast_blinds(
            &mut img,
            Blinds {
                angle: 0.0,
                period_px: 16.0,
                shadow: 0.5,
            },
        );
        let row: Vec<u8> = (0..16).map(|x| img.get_pixel(x, 0)[0]).collect();
        assert_eq!(row.iter().max(), Some(&200), "{row:?}");
        assert_eq!(row.iter().min(), Some(&100), "{row:?}");
    }
}
