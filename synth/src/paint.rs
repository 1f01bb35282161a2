//! Rendering a [`Scene`] into pixels: flat-shaded polygons filled by `imageproc`, painted far to
//! near, then one blur pass (motion or defocus) and one pass of lighting and sensor noise. Every
//! per-pixel loop here is a single sweep over the buffer; nothing is drawn per pixel by hand.

use image::{Rgb as Px, RgbImage};
use imageproc::drawing::{
    Canvas, draw_hollow_polygon_mut, draw_line_segment_mut, draw_polygon_mut,
};
use imageproc::point::Point;
use rand::Rng;

use super::geom::{Cuboid, Face, Pt, capsule, ellipse, quad_point, sub_quad};
use super::looks::{cast_blinds, floor_colour};
use super::palette::shade;
use super::scene::{
    BlurDirection, Carton, Clutter, Decal, DecalKind, Grasp, Hand, HandPartKind, HandRole, Rgb,
    Scene, Surface, Tape,
};

/// A canvas that darkens what is under a polygon (shadows) instead of covering it.
struct Darken<'a> {
    img: &'a mut RgbImage,
    /// Multiplier in 1/256.
    k: u32,
}

impl Canvas for Darken<'_> {
    type Pixel = Px<u8>;

    fn dimensions(&self) -> (u32, u32) {
        self.img.dimensions()
    }

    fn get_pixel(&self, x: u32, y: u32) -> Px<u8> {
        *self.img.get_pixel(x, y)
    }

    fn draw_pixel(&mut self, x: u32, y: u32, _color: Px<u8>) {
        let p = self.img.get_pixel_mut(x, y);
        for c in &mut p.0 {
            *c = ((*c as u32 * self.k) >> 8) as u8;
        }
    }
}

fn to_points(poly: &[Pt]) -> Vec<Point<i32>> {
    let mut out: Vec<Point<i32>> = Vec::with_capacity(poly.len());
    for p in poly {
        if !p.x.is_finite() || !p.y.is_finite() {
            return Vec::new();
        }
        let q = Point::new(
            p.x.round().clamp(-1e6, 1e6) as i32,
            p.y.round().clamp(-1e6, 1e6) as i32,
        );
        if out.last() != Some(&q) {
            out.push(q);
        }
    }
    while out.len() > 1 && out.first() == out.last() {
        out.pop();
    }
    out
}

fn fill<C: Canvas<Pixel = Px<u8>>>(canvas: &mut C, poly: &[Pt], colour: Rgb) {
    let pts = to_points(poly);
    if pts.len() >= 3 {
        draw_polygon_mut(canvas, &pts, Px(colour));
    }
}

fn outline(img: &mut RgbImage, poly: &[Pt], colour: Rgb) {
    if poly.len() >= 2 && poly.iter().all(|p| p.x.abs() < 1e6 && p.y.abs() < 1e6) {
        let pts: Vec<Point<f32>> = poly.iter().map(|p| Point::new(p.x, p.y)).collect();
        draw_hollow_polygon_mut(img, &pts, Px(colour));
    }
}

fn darken(img: &mut RgbImage, poly: &[Pt], k: f32) {
    fill(
        &mut Darken {
            img,
            k: (k.clamp(0.0, 1.0) * 256.0) as u32,
        },
        poly,
        [0, 0, 0],
    );
}

/// A polygon given in face-local `(u, v)` coordinates, mapped onto the face.
fn on_face(q: &[Pt; 4], uv: &[(f32, f32)]) -> Vec<Pt> {
    uv.iter().map(|&(u, v)| quad_point(q, u, v)).collect()
}

impl Scene {
    /// Draw the scene; `rng` supplies sensor noise only. (Here, beside the painter, so the scene
    /// model does not depend on how it is drawn.)
    pub fn render(&self, rng: &mut impl Rng) -> RgbImage {
        render(self, rng)
    }
}

/// Draw the scene (see the module docs); `rng` supplies sensor noise.
pub(super) fn render(scene: &Scene, rng: &mut impl Rng) -> RgbImage {
    let mut img = RgbImage::new(scene.width, scene.height);
    let light = scene.lighting.light_from;
    paint_backdrop(&mut img, scene);
    if let Some(surfaces) = &scene.surfaces {
        surfaces.grime.apply(&mut img);
    }

    for carton in scene
        .cartons
        .iter()
        .filter(|c| c.grasp == Grasp::Resting(Surface::Shelf))
    {
        paint_carton(&mut img, carton, light);
    }

    // Floor things, far (small row) to near.
    enum Item<'a> {
        Clutter(&'a Clutter),
        Bin,
        Carton(&'a Carton),
    }
    let mut items: Vec<(f32, Item)> = Vec::new();
    items.extend(
        scene
            .clutter
            .iter()
            .map(|c| (c.base_row(), Item::Clutter(c))),
    );
    if let Some(bin) = &scene.bin {
        items.push((bin.solid.front[2].y, Item::Bin));
    }
    items.extend(
        scene
            .cartons
            .iter()
            .filter(|c| c.grasp == Grasp::Resting(Surface::Floor))
            .map(|c| (c.base_row(), Item::Carton(c))),
    );
    items.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (_, item) in items {
        match item {
            Item::Clutter(c) => paint_clutter(&mut img, c, light),
            Item::Bin => {
                let bin = scene.bin.as_ref().expect("item comes from the bin");
                floor_shadow(&mut img, &bin.solid, light);
                paint_bin(&mut img, &bin.solid, bin.colour, light);
            }
            Item::Carton(c) => {
                floor_shadow(&mut img, &c.solid, light);
                paint_carton(&mut img, c, light);
            }
        }
    }

    for carton in scene
        .cartons
        .iter()
        .filter(|c| matches!(c.grasp, Grasp::Held(_)))
    {
        paint_carton(&mut img, carton, light);
    }
    for hand in &scene.hands {
        paint_hand(&mut img, hand, light);
    }

    for shadow in scene.surfaces.iter().flat_map(|s| &s.shadows) {
        shadow.apply(&mut img);
    }
    if let Some(blinds) = scene.workshop.and_then(|w| w.blinds) {
        cast_blinds(&mut img, blinds);
    }
    let l = &scene.lighting;
    if let Some(blur) = l.motion_blur {
        line_blur(&mut img, blur.direction, blur.length as usize);
    } else if l.defocus > 0 {
        let len = 2 * l.defocus as usize + 1;
        line_blur(&mut img, BlurDirection::Horizontal, len);
        line_blur(&mut img, BlurDirection::Vertical, len);
    }
    expose(&mut img, l, rng);
    img
}

fn paint_backdrop(img: &mut RgbImage, scene: &Scene) {
    let (w, h) = (scene.width as usize, scene.height as usize);
    let b = &scene.backdrop;
    let wall_row = b.wall.map_or(0.0, |(_, row)| row.clamp(0.0, h as f32));
    let floor_start = wall_row.max(scene.vanishing.y.min(0.0));
    let mut row = vec![0u8; w * 3];
    let buf: &mut [u8] = img.as_mut();
    for y in 0..h {
        let yf = y as f32;
        let colour = match b.wall {
            Some((wall, _)) if yf < wall_row => shade(wall, 0.92 + 0.1 * yf / wall_row.max(1.0)),
            _ => {
                let t = ((yf - floor_start) / (h as f32 - floor_start).max(1.0)).clamp(0.0, 1.0);
                let (far, near) = (b.floor_far, b.floor_near);
                [0, 1, 2].map(|c| (far[c] as f32 + (near[c] as f32 - far[c] as f32) * t) as u8)
            }
        };
        let floor = scene
            .workshop
            .filter(|_| b.wall.is_none() || yf >= wall_row);
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            let c = match floor {
                Some(ws) => floor_colour(ws.floor, scene.vanishing, x as f32, yf, colour),
                None => colour,
            };
            px.copy_from_slice(&c);
        }
        buf[y * w * 3..(y + 1) * w * 3].copy_from_slice(&row);
    }
    if let Some((wall, _)) = b.wall {
        let skirt = (0.012 * h as f32).max(1.0);
        let wf = w as f32;
        fill(
            img,
            &[
                Pt::new(0.0, wall_row - skirt),
                Pt::new(wf, wall_row - skirt),
                Pt::new(wf, wall_row),
                Pt::new(0.0, wall_row),
            ],
            shade(wall, 0.55),
        );
    }
    for (outline, k) in &b.stains {
        darken(img, outline, *k);
    }
    for (quad, colour) in &b.wall_features {
        fill(img, quad, *colour);
        outline(img, quad, shade(*colour, 0.6));
    }
    for (quad, colour) in &b.markings {
        fill(img, quad, *colour);
    }
    if let Some(rack) = &b.rack {
        for u in &rack.uprights {
            fill(img, u, rack.upright_colour);
        }
        for beam in &rack.beams {
            // The shelf deck behind the beam, then the beam.
            let deck_h = (beam[3].y - beam[0].y) * 2.5;
            let deck = [
                beam[0].add_scaled(Pt::new(0.0, -1.0), deck_h),
                beam[1].add_scaled(Pt::new(0.0, -1.0), deck_h),
                beam[1],
                beam[0],
            ];
            fill(img, &deck, [96, 98, 100]);
            fill(img, beam, rack.beam_colour);
        }
    }
}

/// Brightness of each face under light from above and to one side.
fn face_light(face: Face, light_from: f32) -> f32 {
    match face {
        Face::Top => 1.0,
        Face::Front => 0.84,
        Face::Left => 0.7 - 0.14 * light_from,
        Face::Right => 0.7 + 0.14 * light_from,
        Face::Bottom => 0.45,
    }
}

fn floor_shadow(img: &mut RgbImage, solid: &Cuboid, light: f32) {
    let (f, b) = (solid.front, solid.back);
    let height = (f[3].y - f[0].y).abs();
    let shift = Pt::new(-light * 0.25 * height, 0.0);
    let grow = 0.06 * height;
    let quad = [
        b[3].add_scaled(shift, 1.0),
        b[2].add_scaled(shift, 1.0),
        Pt::new(f[2].x + grow, f[2].y + grow * 0.5),
        Pt::new(f[3].x - grow, f[3].y + grow * 0.5),
    ];
    darken(img, &quad, 0.62);
}

fn paint_carton(img: &mut RgbImage, carton: &Carton, light: f32) {
    let solid = &carton.solid;
    let faces = solid.visible_faces();
    let flaps = !matches!(carton.look.tape, Tape::None);
    for &face in &faces {
        let q = solid.face(face);
        let k = face_light(face, light);
        fill(img, &q, shade(carton.look.board, k));
        if face == Face::Top && flaps {
            // The gap where the top flaps meet.
            let (a, b) = (quad_point(&q, 0.5, 0.0), quad_point(&q, 0.5, 1.0));
            draw_line_segment_mut(
                img,
                (a.x, a.y),
                (b.x, b.y),
                Px(shade(carton.look.board, k * 0.6)),
            );
        }
        paint_tape(img, &q, face, carton.look.tape, k);
        for decal in carton.look.decals.iter().filter(|d| d.face == face) {
            paint_decal(img, &q, decal, carton.look.board, k);
        }
    }
    for &face in &faces {
        outline(
            img,
            &solid.face(face),
            shade(carton.look.board, face_light(face, light) * 0.72),
        );
    }
}

fn paint_tape(img: &mut RgbImage, q: &[Pt; 4], face: Face, tape: Tape, k: f32) {
    let mut strips: Vec<[f32; 4]> = Vec::new();
    let colour = match tape {
        Tape::None => return,
        Tape::Seam { colour, width } | Tape::HTape { colour, width } => {
            let hw = width / 2.0;
            match face {
                Face::Top => strips.push([0.5 - hw, 0.0, 0.5 + hw, 1.0]),
                Face::Front => strips.push([0.5 - hw, 0.0, 0.5 + hw, 0.22]),
                _ => {}
            }
            if let Tape::HTape { .. } = tape {
                match face {
                    Face::Top => {
                        strips.extend([[0.0, 0.0, 1.0, width], [0.0, 1.0 - width, 1.0, 1.0]])
                    }
                    Face::Front | Face::Left | Face::Right => strips.push([0.0, 0.0, 1.0, 0.12]),
                    _ => {}
                }
            }
            colour
        }
        Tape::Band { colour, width } => {
            let hw = width / 2.0;
            match face {
                Face::Top => strips.push([0.0, 0.5 - hw, 1.0, 0.5 + hw]),
                Face::Left | Face::Right => strips.push([0.5 - hw, 0.0, 0.5 + hw, 0.3]),
                _ => {}
            }
            colour
        }
    };
    for [u0, v0, u1, v1] in strips {
        fill(img, &sub_quad(q, u0, v0, u1, v1), shade(colour, k * 1.04));
    }
}

/// Bar widths of the printed barcode (alternating bar, space), in narrow-bar units.
const BARCODE: [u8; 22] = [
    2, 1, 1, 1, 3, 1, 1, 2, 2, 1, 1, 3, 1, 1, 2, 2, 3, 1, 1, 1, 2, 1,
];

fn paint_barcode(img: &mut RgbImage, q: &[Pt; 4], rect: [f32; 4], k: f32) {
    let [u0, v0, u1, v1] = rect;
    fill(img, &sub_quad(q, u0, v0, u1, v1), shade([240, 240, 236], k));
    let total: f32 = BARCODE.iter().map(|&b| b as f32).sum();
    let (pad_u, pad_v) = ((u1 - u0) * 0.08, (v1 - v0) * 0.15);
    let unit = (u1 - u0 - 2.0 * pad_u) / total;
    let mut u = u0 + pad_u;
    for (i, &b) in BARCODE.iter().enumerate() {
        let width = b as f32 * unit;
        if i % 2 == 0 {
            fill(
                img,
                &sub_quad(q, u, v0 + pad_v, u + width, v1 - pad_v),
                shade([20, 20, 22], k),
            );
        }
        u += width;
    }
}

fn paint_decal(img: &mut RgbImage, q: &[Pt; 4], decal: &Decal, board: Rgb, k: f32) {
    let [u0, v0, u1, v1] = decal.rect;
    let (du, dv) = (u1 - u0, v1 - v0);
    let at = |u: f32, v: f32| (u0 + u * du, v0 + v * dv);
    match &decal.kind {
        DecalKind::ShippingLabel => {
            fill(img, &sub_quad(q, u0, v0, u1, v1), shade([244, 244, 240], k));
            for (i, len) in [0.8, 0.6, 0.7].into_iter().enumerate() {
                let v = 0.1 + i as f32 * 0.14;
                let (a0, b0) = at(0.08, v);
                let (a1, b1) = at(0.08 + len * 0.84, v + 0.07);
                fill(img, &sub_quad(q, a0, b0, a1, b1), shade([70, 70, 74], k));
            }
            let (a0, b0) = at(0.08, 0.55);
            let (a1, b1) = at(0.92, 0.92);
            paint_barcode(img, q, [a0, b0, a1, b1], k);
        }
        DecalKind::Barcode => paint_barcode(img, q, decal.rect, k),
        DecalKind::Arrows(colour) => {
            for centre in [0.3, 0.7] {
                let arrow = [
                    (centre - 0.06, 0.45),
                    (centre + 0.06, 0.45),
                    (centre + 0.06, 0.8),
                    (centre - 0.06, 0.8),
                ]
                .map(|(u, v)| at(u, v));
                let head = [(centre - 0.16, 0.5), (centre, 0.0), (centre + 0.16, 0.5)]
                    .map(|(u, v)| at(u, v));
                fill(img, &on_face(q, &arrow), shade(*colour, k));
                fill(img, &on_face(q, &head), shade(*colour, k));
            }
            let bar = [(0.1, 0.88), (0.9, 0.88), (0.9, 1.0), (0.1, 1.0)].map(|(u, v)| at(u, v));
            fill(img, &on_face(q, &bar), shade(*colour, k));
        }
        DecalKind::Text(text, colour) => paint_text(img, q, decal.rect, text, shade(*colour, k)),
        DecalKind::Print { band, logo } => {
            fill(img, &sub_quad(q, u0, v0, u1, v1), shade(*band, k));
            let circle: Vec<(f32, f32)> = ellipse(Pt::new(0.25, 0.5), 0.12, 0.3, 0.0, 14)
                .iter()
                .map(|p| at(p.x, p.y))
                .collect();
            fill(img, &on_face(q, &circle), shade(*logo, k));
            let (a0, b0) = at(0.45, 0.4);
            let (a1, b1) = at(0.9, 0.6);
            fill(img, &sub_quad(q, a0, b0, a1, b1), shade(*logo, k * 0.9));
        }
        DecalKind::HandHole => {
            let (a, b) = (at(0.0, 0.5), at(1.0, 0.5));
            let slot: Vec<(f32, f32)> = capsule(Pt::new(a.0, a.1), Pt::new(b.0, b.1), dv, dv)
                .iter()
                .map(|p| (p.x, p.y))
                .collect();
            fill(img, &on_face(q, &slot), shade(board, k * 0.22));
        }
    }
}

/// Text from the 8x8 bitmap font, each run of set pixels in a glyph row one quad on the face.
fn paint_text(img: &mut RgbImage, q: &[Pt; 4], rect: [f32; 4], text: &str, colour: Rgb) {
    use font8x8::UnicodeFonts;
    let [u0, v0, u1, v1] = rect;
    let n = text.chars().count().max(1) as f32;
    let (cell_u, cell_v) = ((u1 - u0) / (n * 8.0), (v1 - v0) / 8.0);
    // Too small to print legibly: a smudge reads better than noise.
    let px = (quad_point(q, u0 + cell_u, v0).minus(quad_point(q, u0, v0))).norm();
    if px < 0.6 {
        fill(
            img,
            &sub_quad(q, u0, v0 + 0.3 * (v1 - v0), u1, v1 - 0.3 * (v1 - v0)),
            shade(colour, 1.2),
        );
        return;
    }
    for (ci, ch) in text.chars().enumerate() {
        let Some(glyph) = font8x8::BASIC_FONTS.get(ch) else {
            continue;
        };
        for (row, bits) in glyph.iter().enumerate() {
            let mut col = 0;
            while col < 8 {
                if bits & (1 << col) == 0 {
                    col += 1;
                    continue;
                }
                let start = col;
                while col < 8 && bits & (1 << col) != 0 {
                    col += 1;
                }
                let ua = u0 + (ci as f32 * 8.0 + start as f32) * cell_u;
                let ub = u0 + (ci as f32 * 8.0 + col as f32) * cell_u;
                let va = v0 + row as f32 * cell_v;
                fill(img, &sub_quad(q, ua, va, ub, va + cell_v), colour);
            }
        }
    }
}

fn paint_bin(img: &mut RgbImage, solid: &Cuboid, colour: Rgb, light: f32) {
    for face in solid.visible_faces() {
        let q = solid.face(face);
        let k = face_light(face, light);
        fill(img, &q, shade(colour, k));
        match face {
            Face::Top => {
                // Rim, then the dark inside with the lit inner back wall.
                fill(
                    img,
                    &sub_quad(&q, 0.06, 0.08, 0.94, 0.92),
                    shade(colour, 0.35),
                );
                fill(
                    img,
                    &sub_quad(&q, 0.06, 0.08, 0.94, 0.4),
                    shade(colour, 0.62),
                );
            }
            Face::Front => {
                fill(
                    img,
                    &sub_quad(&q, 0.36, 0.1, 0.64, 0.22),
                    shade(colour, 0.2),
                );
                for u in [0.15, 0.3, 0.7, 0.85] {
                    let (a, b) = (quad_point(&q, u, 0.3), quad_point(&q, u, 0.95));
                    draw_line_segment_mut(img, (a.x, a.y), (b.x, b.y), Px(shade(colour, k * 0.75)));
                }
            }
            _ => {}
        }
        outline(img, &q, shade(colour, k * 0.7));
    }
}

fn paint_clutter(img: &mut RgbImage, clutter: &Clutter, light: f32) {
    match clutter {
        Clutter::Pallet(solid) => {
            let wood = [192, 162, 112];
            floor_shadow(img, solid, light);
            for face in solid.visible_faces() {
                let q = solid.face(face);
                let k = face_light(face, light);
                fill(img, &q, shade(wood, k));
                match face {
                    Face::Front => {
                        for (a, b) in [(0.1, 0.45), (0.55, 0.9)] {
                            fill(img, &sub_quad(&q, a, 0.3, b, 1.0), shade(wood, 0.22));
                        }
                    }
                    Face::Top => {
                        for i in 1..7 {
                            let u = i as f32 / 7.0;
                            fill(
                                img,
                                &sub_quad(&q, u - 0.02, 0.0, u + 0.02, 1.0),
                                shade(wood, 0.35),
                            );
                        }
                    }
                    _ => {}
                }
            }
        }
        Clutter::Cone { base, height } => {
            let (b, h) = (*base, *height);
            fill(
                img,
                &[
                    Pt::new(b.x - 0.38 * h, b.y),
                    Pt::new(b.x + 0.38 * h, b.y),
                    Pt::new(b.x + 0.38 * h, b.y - 0.06 * h),
                    Pt::new(b.x - 0.38 * h, b.y - 0.06 * h),
                ],
                [30, 30, 30],
            );
            let at = |t: f32, s: f32| {
                Pt::new(
                    b.x + s * 0.25 * h * (1.0 - t),
                    b.y - 0.06 * h - t * 0.94 * h,
                )
            };
            fill(
                img,
                &[at(0.0, -1.0), at(0.0, 1.0), at(1.0, 0.2), at(1.0, -0.2)],
                [240, 96, 24],
            );
            fill(
                img,
                &[at(0.4, -1.0), at(0.4, 1.0), at(0.58, 1.0), at(0.58, -1.0)],
                [236, 236, 230],
            );
        }
        Clutter::TapeRoll {
            centre,
            radius,
            colour,
        } => {
            let r = *radius;
            fill(img, &ellipse(*centre, r, 0.5 * r, 0.0, 16), *colour);
            fill(
                img,
                &ellipse(*centre, 0.7 * r, 0.35 * r, 0.0, 14),
                [176, 140, 100],
            );
            darken(img, &ellipse(*centre, 0.55 * r, 0.27 * r, 0.0, 12), 0.6);
        }
        Clutter::Sheet { quad, colour } => fill(img, quad, *colour),
        Clutter::Strap {
            path,
            width,
            colour,
        } => {
            for pair in path.windows(2) {
                fill(img, &capsule(pair[0], pair[1], *width, *width), *colour);
            }
        }
    }
}

fn paint_hand(img: &mut RgbImage, hand: &Hand, light: f32) {
    let parts = hand.parts();
    let hw = hand.width;
    // A hand on a box casts a tight contact shadow; a hand in the air a faint, offset one.
    let (offset, strength) = match hand.role {
        HandRole::Holding(_) => (Pt::new(-light * 0.07 * hw, 0.1 * hw), 0.6),
        HandRole::Reaching(_) => (Pt::new(-light * 0.35 * hw, 0.45 * hw), 0.82),
        HandRole::Idle => (Pt::new(0.0, 0.0), 1.0),
    };
    if strength < 1.0 {
        for part in parts.iter().filter(|p| {
            matches!(
                p.kind,
                HandPartKind::Palm | HandPartKind::Finger | HandPartKind::Thumb
            )
        }) {
            let moved: Vec<Pt> = part
                .shape
                .iter()
                .map(|p| p.add_scaled(offset, 1.0))
                .collect();
            darken(img, &moved, strength);
        }
    }
    let bare = hand.worker.glove.is_none() && !hand.worker.mittens;
    for part in &parts {
        fill(img, &part.shape, part.colour);
        // Edges separate the fingers and round the sleeve.
        outline(img, &part.shape, shade(part.colour, 0.7));
        if bare && part.kind == HandPartKind::Finger {
            // Fingernail near the tip: the shape's 4th and 5th vertices are the tip.
            let tip = part.shape[3].lerp(part.shape[4], 0.5);
            let base = part.shape[1].lerp(part.shape[6], 0.5);
            let nail_centre = tip.lerp(base, 0.22);
            let d = tip.minus(base).unit();
            let r = 0.06 * hw;
            let nail = ellipse(nail_centre, r * 1.3, r, d.y.atan2(d.x), 8);
            let c = part.colour;
            fill(
                img,
                &nail,
                [
                    c[0].saturating_add(28),
                    c[1].saturating_add(22),
                    c[2].saturating_add(22),
                ],
            );
        }
    }
}

/// Box blur of `len` pixels along one direction, one running sum per line (cost independent of
/// the length); borders clamp.
fn line_blur(img: &mut RgbImage, direction: BlurDirection, len: usize) {
    if len < 2 {
        return;
    }
    let (w, h) = (img.width() as isize, img.height() as isize);
    let (dx, dy): (isize, isize) = match direction {
        BlurDirection::Horizontal => return row_blur(img, len),
        BlurDirection::Vertical => return column_blur(img, len),
        BlurDirection::Diagonal => (1, 1),
        BlurDirection::AntiDiagonal => (1, -1),
    };
    let mut starts: Vec<(isize, isize)> = Vec::new();
    match (dx, dy) {
        (1, 0) => starts.extend((0..h).map(|y| (0, y))),
        (0, 1) => starts.extend((0..w).map(|x| (x, 0))),
        (1, 1) => {
            starts.extend((0..h).map(|y| (0, y)));
            starts.extend((1..w).map(|x| (x, 0)));
        }
        _ => {
            starts.extend((0..h).map(|y| (0, y)));
            starts.extend((1..w).map(|x| (x, h - 1)));
        }
    }
    let before = (len - 1) / 2;
    let after = len - 1 - before;
    let inv = (1u32 << 16) / len as u32;
    let buf: &mut [u8] = img.as_mut();
    let mut line: Vec<usize> = Vec::with_capacity((w.max(h)) as usize);
    let mut vals: Vec<[u8; 3]> = Vec::with_capacity(line.capacity());
    for (sx, sy) in starts {
        line.clear();
        let (mut x, mut y) = (sx, sy);
        while x >= 0 && x < w && y >= 0 && y < h {
            line.push(((y * w + x) * 3) as usize);
            x += dx;
            y += dy;
        }
        let n = line.len();
        if n < 2 {
            continue;
        }
        vals.clear();
        vals.extend(line.iter().map(|&i| [buf[i], buf[i + 1], buf[i + 2]]));
        let at = |k: isize| vals[k.clamp(0, n as isize - 1) as usize];
        let mut sum = [0u32; 3];
        for j in -(before as isize)..=(after as isize) {
            let v = at(j);
            for c in 0..3 {
                sum[c] += v[c] as u32;
            }
        }
        for (k, &i) in line.iter().enumerate() {
            for c in 0..3 {
                buf[i + c] = ((sum[c] * inv + (1 << 15)) >> 16).min(255) as u8;
            }
            let (add, sub) = (
                at(k as isize + after as isize + 1),
                at(k as isize - before as isize),
            );
            for c in 0..3 {
                sum[c] = sum[c] + add[c] as u32 - sub[c] as u32;
            }
        }
    }
}

/// [`line_blur`] along rows: a running sum per channel over an edge-padded copy of each row.
fn row_blur(img: &mut RgbImage, len: usize) {
    let w = img.width() as usize;
    let before = (len - 1) / 2;
    let inv = (1u32 << 16) / len as u32;
    // Output x averages ext[x..x + len], where ext is the row with `before` copies of its first
    // pixel in front and `len - before` copies of its last behind.
    let mut ext = vec![0u8; (w + len) * 3];
    for row in img.as_mut().chunks_exact_mut(w * 3) {
        let (first, last) = (
            [row[0], row[1], row[2]],
            [row[w * 3 - 3], row[w * 3 - 2], row[w * 3 - 1]],
        );
        for k in 0..w + len {
            let px = if k < before {
                first
            } else if k >= before + w {
                last
            } else {
                let i = (k - before) * 3;
                [row[i], row[i + 1], row[i + 2]]
            };
            ext[k * 3..k * 3 + 3].copy_from_slice(&px);
        }
        let mut sum = [0u32; 3];
        for j in 0..len {
            for c in 0..3 {
                sum[c] += ext[j * 3 + c] as u32;
            }
        }
        for x in 0..w {
            for c in 0..3 {
                row[x * 3 + c] = ((sum[c] * inv + (1 << 15)) >> 16).min(255) as u8;
                sum[c] = sum[c] + ext[(x + len) * 3 + c] as u32 - ext[x * 3 + c] as u32;
            }
        }
    }
}

/// [`line_blur`] along columns: one running sum per column and channel, swept down the rows.
fn column_blur(img: &mut RgbImage, len: usize) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let stride = w * 3;
    let before = (len - 1) / 2;
    let after = len - 1 - before;
    let inv = (1u32 << 16) / len as u32;
    let src = img.as_raw().clone();
    let row = |k: isize| &src[k.clamp(0, h as isize - 1) as usize * stride..][..stride];
    let mut sums = vec![0u32; stride];
    for j in -(before as isize)..=after as isize {
        for (s, &v) in sums.iter_mut().zip(row(j)) {
            *s += v as u32;
        }
    }
    let buf: &mut [u8] = img.as_mut();
    for y in 0..h {
        for (o, &s) in buf[y * stride..(y + 1) * stride].iter_mut().zip(&sums) {
            *o = ((s * inv + (1 << 15)) >> 16).min(255) as u8;
        }
        let (add, sub) = (
            row((y + after + 1) as isize),
            row(y as isize - before as isize),
        );
        for ((s, &a), &b) in sums.iter_mut().zip(add).zip(sub) {
            *s = *s + a as u32 - b as u32;
        }
    }
}

/// Exposure, white balance, light gradient, vignette and sensor noise in one sweep. Gain is a
/// separable product of a row and a column factor; noise is logistic with the requested standard
/// deviation (close to Gaussian), one random byte per sample through a 256-entry table.
fn expose(img: &mut RgbImage, l: &super::scene::Lighting, rng: &mut impl Rng) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    // Column factor times white balance per sample, 8.8 fixed point; each row scales it by one
    // more 8.8 factor, so the sweep is integer arithmetic only.
    let col: Vec<u32> = (0..w * 3)
        .map(|i| {
            let nx = ((i / 3) as f32 + 0.5) / w as f32 * 2.0 - 1.0;
            ((1.0 + l.gradient.x * nx) * (1.0 - l.vignette * 0.5 * nx * nx) * l.tint[i % 3] * 256.0)
                .clamp(0.0, 1024.0) as u32
        })
        .collect();
    // Logistic quantiles scaled to standard deviation sigma: s = sigma * sqrt(3) / pi.
    let s = l.noise_sigma * 3f32.sqrt() / std::f32::consts::PI;
    let table: [i16; 256] = std::array::from_fn(|i| {
        let p = (i as f32 + 0.5) / 256.0;
        (s * (p / (1.0 - p)).ln()).round() as i16
    });
    let mut noise = vec![0u8; w * 3];
    let mut gains = vec![0u32; w * 3];
    let buf: &mut [u8] = img.as_mut();
    for y in 0..h {
        let ny = (y as f32 + 0.5) / h as f32 * 2.0 - 1.0;
        let row =
            (l.exposure * (1.0 + l.gradient.y * ny) * (1.0 - l.vignette * 0.5 * ny * ny) * 256.0)
                .clamp(0.0, 1024.0) as u32;
        for (g, &c) in gains.iter_mut().zip(&col) {
            *g = (row * c) >> 8;
        }
        rng.fill_bytes(&mut noise);
        let line = &mut buf[y * w * 3..(y + 1) * w * 3];
        for ((v, &g), &r) in line.iter_mut().zip(&gains).zip(&noise) {
            let lit = ((*v as u32 * g) >> 8) as i32 + table[r as usize] as i32;
            *v = lit.clamp(0, 255) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    /// Reference: mean over the `len` samples centred on each pixel along the direction, with
    /// positions clamped to the line's ends (as the running sums do).
    fn direct_blur(img: &RgbImage, (dx, dy): (i64, i64), len: usize) -> RgbImage {
        let (w, h) = (img.width() as i64, img.height() as i64);
        let before = (len as i64 - 1) / 2;
        let mut out = img.clone();
        for y in 0..h {
            for x in 0..w {
                // Walk back to the start of this pixel's line to know where it ends.
                let (mut k0, mut k1) = (0i64, 0i64);
                while (0..w).contains(&(x - (k0 + 1) * dx)) && (0..h).contains(&(y - (k0 + 1) * dy))
                {
                    k0 += 1;
                }
                while (0..w).contains(&(x + (k1 + 1) * dx)) && (0..h).contains(&(y + (k1 + 1) * dy))
                {
                    k1 += 1;
                }
                let mut sum = [0u32; 3];
                for j in -before..len as i64 - before {
                    let k = j.clamp(-k0, k1);
                    let p = img.get_pixel((x + k * dx) as u32, (y + k * dy) as u32);
                    for c in 0..3 {
                        sum[c] += p[c] as u32;
                    }
                }
                let inv = (1u32 << 16) / len as u32;
                out.put_pixel(
                    x as u32,
                    y as u32,
                    Px(sum.map(|s| ((s * inv + (1 << 15)) >> 16).min(255) as u8)),
                );
            }
        }
        out
    }

    #[test]
    fn line_blur_equals_a_direct_windowed_mean_in_every_direction() {
        let img = RgbImage::from_fn(13, 9, |x, y| {
            Px([
                (x * 19 + y * 7) as u8,
                (x * x + 3 * y) as u8,
                ((x ^ y) * 17) as u8,
            ])
        });
        let cases = [
            (BlurDirection::Horizontal, (1, 0)),
            (BlurDirection::Vertical, (0, 1)),
            (BlurDirection::Diagonal, (1, 1)),
            (BlurDirection::AntiDiagonal, (1, -1)),
        ];
        for (direction, step) in cases {
            for len in [2, 3, 6] {
                let mut got = img.clone();
                line_blur(&mut got, direction, len);
                assert_eq!(
                    got,
                    direct_blur(&img, step, len),
                    "{direction:?}, length {len}"
                );
            }
        }
    }

    #[test]
    fn exposure_without_noise_or_gradient_scales_every_pixel() {
        let mut img = RgbImage::from_pixel(8, 4, Px([100, 50, 200]));
        let lighting = super::super::scene::Lighting {
            exposure: 0.5,
            gradient: Pt::new(0.0, 0.0),
            tint: [1.0, 1.0, 1.0],
            vignette: 0.0,
            light_from: 0.0,
            noise_sigma: 0.0,
            motion_blur: None,
            defocus: 0,
        };
        expose(
            &mut img,
            &lighting,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(0),
        );
        assert!(
            img.pixels().all(|p| p.0 == [50, 25, 100]),
            "{:?}",
            img.get_pixel(0, 0)
        );
    }
}
