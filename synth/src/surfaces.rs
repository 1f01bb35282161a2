//! Grime on the floor and walls and shadows cast across the whole picture
//! ([`super::randomize::Style::WideSurfaces`]): the renderer's backdrops are flat gradients and
//! its only shadows fall under the cartons, so a detector pretrained on them has never seen a
//! carton crossed by the edge of a shadow or standing on a floor with a texture. Plain data drawn
//! by `randomize`, read by the painter.

use image::RgbImage;
use rand::Rng;

use super::geom::Pt;
use super::palette::shade;

/// Grime and cast shadows of one image.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Surfaces {
    /// Brightness variation of the floor and walls (before anything stands on them).
    pub grime: Grime,
    /// Shadows of things out of view (a pillar, a person, a shelf), laid over everything.
    pub shadows: Vec<Shadow>,
}

/// Value noise of two octaves: a brightness factor per grid node, bilinear between them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Grime {
    /// Grid spacing of the coarse octave, pixels (the fine one is a quarter of it).
    pub cell_px: f32,
    /// Nodes per row of each octave's grid.
    cols: [usize; 2],
    /// Factors of the coarse, then the fine octave, row by row.
    nodes: [Vec<f32>; 2],
}

/// One cast shadow: a polygon whose inside keeps `k` of its light, with a soft edge.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Shadow {
    /// The outline, image pixels, convex, in order.
    pub outline: Vec<Pt>,
    /// Brightness inside (1 = no shadow).
    pub k: f32,
    /// Width of the penumbra, pixels.
    pub soft_px: f32,
}

impl Surfaces {
    /// Grime everywhere (amplitude 5-30 %), and 1-3 shadows in two images of three.
    pub fn random(width: u32, height: u32, rng: &mut impl Rng) -> Surfaces {
        let grime = Grime::random(width, height, rng);
        let n = if rng.random_bool(2.0 / 3.0) {
            rng.random_range(1..=3)
        } else {
            0
        };
        let shadows = (0..n).map(|_| Shadow::random(width, height, rng)).collect();
        Surfaces { grime, shadows }
    }
}

impl Grime {
    fn random(width: u32, height: u32, rng: &mut impl Rng) -> Grime {
        let cell_px = rng.random_range(0.08..0.3) * width as f32;
        let amplitude = rng.random_range(0.05..0.3f32);
        let [(c0, coarse), (c1, fine)] = [cell_px, cell_px / 4.0].map(|cell| {
            let c = (width as f32 / cell).ceil() as usize + 2;
            let r = (height as f32 / cell).ceil() as usize + 2;
            (
                c,
                (0..c * r).map(|_| rng.random_range(-1.0..1.0f32)).collect(),
            )
        });
        let scale = |v: Vec<f32>, a: f32| v.into_iter().map(|n| 1.0 + a * n).collect();
        Grime {
            cell_px,
            cols: [c0, c1],
            nodes: [scale(coarse, amplitude), scale(fine, amplitude / 2.0)],
        }
    }

    /// The brightness factor at pixel (x, y).
    pub fn factor(&self, x: f32, y: f32) -> f32 {
        let octave = |i: usize, cell: f32| {
            let (u, v) = (x / cell, y / cell);
            let (c, r) = (u.floor() as usize, v.floor() as usize);
            let (fu, fv) = (u - c as f32, v - r as f32);
            let n = |cc: usize, rr: usize| self.nodes[i][rr * self.cols[i] + cc];
            let top = n(c, r) * (1.0 - fu) + n(c + 1, r) * fu;
            let bottom = n(c, r + 1) * (1.0 - fu) + n(c + 1, r + 1) * fu;
            top * (1.0 - fv) + bottom * fv
        };
        octave(0, self.cell_px) * octave(1, self.cell_px / 4.0)
    }

    /// Multiply every pixel of `img` by the grime at it.
    pub fn apply(&self, img: &mut RgbImage) {
        for (x, y, px) in img.enumerate_pixels_mut() {
            px.0 = shade(px.0, self.factor(x as f32, y as f32));
        }
    }
}

impl Shadow {
    /// A convex quadrilateral or triangle: a band across the frame (a pillar or a beam) half
    /// the time, else a blob somewhere in it (a person, a shelf end).
    fn random(width: u32, height: u32, rng: &mut impl Rng) -> Shadow {
        let (w, h) = (width as f32, height as f32);
        let outline = if rng.random_bool(0.5) {
            // A band: two far-apart points on a line through the frame, widened.
            let angle = rng.random_range(0.0..std::f32::consts::PI);
            let (dx, dy) = (angle.cos(), angle.sin());
            let centre = Pt::new(rng.random_range(0.0..w), rng.random_range(0.0..h));
            let reach = w + h;
            let half = rng.random_range(0.04..0.25) * w;
            let (nx, ny) = (-dy * half, dx * half);
            let taper = rng.random_range(0.5..1.5);
            vec![
                Pt::new(centre.x - dx * reach + nx, centre.y - dy * reach + ny),
                Pt::new(
                    centre.x + dx * reach + nx * taper,
                    centre.y + dy * reach + ny * taper,
                ),
                Pt::new(
                    centre.x + dx * reach - nx * taper,
                    centre.y + dy * reach - ny * taper,
                ),
                Pt::new(centre.x - dx * reach - nx, centre.y - dy * reach - ny),
            ]
        } else {
            // A blob: 3 or 4 points round a centre, in angular order (so convex enough).
            let centre = Pt::new(rng.random_range(0.0..w), rng.random_range(0.0..h));
            let n = rng.random_range(3..=4);
            let start = rng.random_range(0.0..std::f32::consts::TAU);
            (0..n)
                .map(|i| {
                    let a = start
                        + std::f32::consts::TAU * (i as f32 + rng.random_range(-0.2..0.2))
                            / n as f32;
                    let r = rng.random_range(0.2..0.6) * w;
                    Pt::new(centre.x + r * a.cos(), centre.y + r * a.sin())
                })
                .collect()
        };
        Shadow {
            outline,
            k: rng.random_range(0.35..0.8),
            soft_px: rng.random_range(0.5..8.0),
        }
    }

    /// Darken `img` inside the outline, ramping from the edge over `soft_px`.
    pub fn apply(&self, img: &mut RgbImage) {
        let wind = self.winding();
        for (x, y, px) in img.enumerate_pixels_mut() {
            let d = self.signed_depth(Pt::new(x as f32 + 0.5, y as f32 + 0.5), wind);
            let inside = (d / self.soft_px.max(0.01) + 0.5).clamp(0.0, 1.0);
            if inside > 0.0 {
                px.0 = shade(px.0, 1.0 - (1.0 - self.k) * inside);
            }
        }
    }

    /// The outline's winding: 1 or -1 (the sign of its area), so depth is positive inside.
    fn winding(&self) -> f32 {
        let n = self.outline.len();
        let area2: f32 = (0..n)
            .map(|i| {
                let (a, b) = (self.outline[i], self.outline[(i + 1) % n]);
                a.x * b.y - b.x * a.y
            })
            .sum();
        area2.signum()
    }

    /// How deep `p` lies inside the outline, pixels (negative outside): the smallest signed
    /// distance to an edge, edges taken in the outline's winding `wind`.
    fn signed_depth(&self, p: Pt, wind: f32) -> f32 {
        let n = self.outline.len();
        (0..n)
            .map(|i| {
                let (a, b) = (self.outline[i], self.outline[(i + 1) % n]);
                let (ex, ey) = (b.x - a.x, b.y - a.y);
                let len = (ex * ex + ey * ey).sqrt().max(1e-6);
                wind * (ex * (p.y - a.y) - ey * (p.x - a.x)) / len
            })
            .fold(f32::INFINITY, f32::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn a_shadow_darkens_its_inside_to_k_and_leaves_the_outside_lit() {
        let shadow = Shadow {
            outline: vec![
                Pt::new(10.0, 10.0),
                Pt::new(50.0, 10.0),
                Pt::new(50.0, 50.0),
                Pt::new(10.0, 50.0),
            ],
            k: 0.5,
            soft_px: 2.0,
        };
        let mut img = RgbImage::from_pixel(64, 64, image::Rgb([200, 200, 200]));
        shadow.apply(&mut img);
        assert_eq!(img.get_pixel(30, 30).0, [100, 100, 100]);
        assert_eq!(img.get_pixel(2, 2).0, [200, 200, 200]);
        assert_eq!(img.get_pixel(60, 30).0, [200, 200, 200]);
        // The penumbra lies between.
        let edge = img.get_pixel(10, 30).0[0];
        assert!(edge > 100 && edge < 200, "edge pixel {edge}");
        // The same outline wound the other way casts the same shadow.
        let mut reversed = shadow.clone();
        reversed.outline.reverse();
        let mut img2 = RgbImage::from_pixel(64, 64, image::Rgb([200, 200, 200]));
        reversed.apply(&mut img2);
        assert_eq!(img, img2);
    }

    #[test]
    fn grime_stays_within_its_amplitude_and_varies_across_the_picture() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let g = Grime::random(320, 240, &mut rng);
            let fs: Vec<f32> = (0..240)
                .step_by(7)
                .flat_map(|y| (0..320).step_by(7).map(move |x| (x as f32, y as f32)))
                .map(|(x, y)| g.factor(x, y))
                .collect();
            let (lo, hi) = fs
                .iter()
                .fold((f32::MAX, f32::MIN), |(a, b), &f| (a.min(f), b.max(f)));
            assert!(
                lo >= 0.7 * 0.85 - 1e-4 && hi <= 1.3 * 1.15 + 1e-4,
                "{lo}..{hi}"
            );
            assert!(hi - lo > 0.02, "grime too flat: {lo}..{hi}");
        }
    }
}
