//! The colours scenes are drawn from (board, skin, sleeves, gloves, tape, plastics, floors,
//! walls, prints) and the small helpers that vary them.

use rand::Rng;

/// An sRGB colour.
pub type Rgb = [u8; 3];

pub(crate) fn shade(c: Rgb, k: f32) -> Rgb {
    c.map(|v| (v as f32 * k).round().clamp(0.0, 255.0) as u8)
}

pub(crate) fn jitter(rng: &mut impl Rng, c: Rgb, amount: f32) -> Rgb {
    let k = 1.0 + rng.random_range(-amount..amount);
    let mut out = shade(c, k);
    for v in &mut out {
        *v = (*v as f32 + rng.random_range(-6.0..6.0f32))
            .round()
            .clamp(0.0, 255.0) as u8;
    }
    out
}

/// A colour from `palette`, varied a little.
pub(crate) fn vary(rng: &mut impl Rng, palette: &[Rgb], amount: f32) -> Rgb {
    let c = pick(rng, palette);
    jitter(rng, c, amount)
}

pub(crate) fn pick<T: Copy>(rng: &mut impl Rng, items: &[T]) -> T {
    items[rng.random_range(0..items.len())]
}

pub(crate) const KRAFT: [Rgb; 5] = [
    [184, 139, 94],
    [198, 156, 109],
    [166, 124, 82],
    [205, 170, 125],
    [150, 108, 70],
];
pub(crate) const SKIN: [Rgb; 8] = [
    [241, 204, 178],
    [224, 172, 140],
    [198, 144, 106],
    [170, 118, 82],
    [141, 94, 62],
    [110, 72, 48],
    [232, 190, 160],
    [186, 128, 92],
];
pub(crate) const SLEEVES: [Rgb; 8] = [
    [40, 48, 70],
    [28, 28, 30],
    [90, 90, 96],
    [200, 200, 204],
    [150, 40, 30],
    [35, 80, 60],
    [230, 120, 20],
    [210, 220, 40],
];
pub(crate) const GLOVES: [Rgb; 5] = [
    [200, 200, 196],
    [60, 70, 150],
    [230, 200, 40],
    [70, 70, 74],
    [220, 110, 40],
];
pub(crate) const TAPES: [Rgb; 4] = [
    [196, 160, 112],
    [150, 110, 70],
    [222, 214, 196],
    [160, 150, 130],
];
pub(crate) const PLASTICS: [Rgb; 6] = [
    [40, 90, 170],
    [80, 84, 90],
    [190, 40, 36],
    [50, 140, 70],
    [230, 180, 30],
    [30, 30, 34],
];
pub(crate) const FLOORS: [Rgb; 5] = [
    [150, 150, 146],
    [120, 122, 120],
    [110, 130, 118],
    [172, 168, 160],
    [140, 128, 112],
];
pub(crate) const WALLS: [Rgb; 5] = [
    [214, 214, 206],
    [190, 196, 200],
    [222, 212, 190],
    [160, 172, 180],
    [200, 190, 180],
];
pub(crate) const PRINTS: [Rgb; 6] = [
    [30, 80, 160],
    [190, 30, 40],
    [30, 130, 70],
    [240, 240, 236],
    [240, 150, 20],
    [20, 20, 24],
];
pub(crate) const WORDS: [&str; 6] = ["KITCHEN", "BOOKS", "OFFICE", "TOOLS", "PARTS", "DISHES"];
