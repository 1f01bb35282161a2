//! Geometric and colour transforms of the training pipeline, following Ultralytics'
//! `data/augment.py` (`LetterBox`, `Mosaic._mosaic4`, `RandomPerspective` without rotation, shear
//! or perspective, `RandomHSV`, `RandomFlip`). Every geometric step is an axis-aligned scale plus
//! translation, so boxes map exactly through their corners.

use std::borrow::Cow;

use fast_image_resize::{FilterType, ResizeAlg, ResizeOptions, Resizer, images::CroppedImageMut};
use image::{Rgb, RgbImage};

use crate::boxes::{Label, XyxyPx};

/// Ultralytics' padding grey.
pub const PAD_VALUE: u8 = 114;

/// A box in pixels with its class, while it moves through the transforms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PxLabel {
    /// Class index.
    pub class: usize,
    /// Box in the current image's pixels.
    pub bbox: XyxyPx,
}

/// Pixel labels of an image of `w` x `h` from normalised ones.
pub fn to_px(labels: &[Label], w: u32, h: u32) -> Vec<PxLabel> {
    labels
        .iter()
        .map(|l| PxLabel {
            class: l.class,
            bbox: l.bbox.to_xyxy_px(w as f32, h as f32),
        })
        .collect()
}

/// Normalised labels of an image of `w` x `h`, clipped to [0, 1] (the loader's output contract).
pub fn to_norm(labels: &[PxLabel], w: u32, h: u32) -> Vec<Label> {
    labels
        .iter()
        .map(|l| {
            let b = l
                .bbox
                .clip(w as f32, h as f32)
                .to_xywh_norm(w as f32, h as f32);
            Label {
                class: l.class,
                bbox: b,
            }
        })
        .collect()
}

/// How an original image was fitted into a model input: `input = original * scale + pad`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Letterbox {
    /// Scale from original to input pixels.
    pub scale: f32,
    /// Left padding in input pixels.
    pub pad_x: f32,
    /// Top padding in input pixels.
    pub pad_y: f32,
    /// Original width.
    pub orig_width: u32,
    /// Original height.
    pub orig_height: u32,
    /// Resized (unpadded) width.
    pub new_width: u32,
    /// Resized (unpadded) height.
    pub new_height: u32,
}

impl Letterbox {
    /// Fit `orig` into `target` keeping the aspect ratio, padding evenly (Ultralytics `LetterBox`:
    /// `r = min(th / h, tw / w)`, unpadded size rounded, padding split with `round(d -+ 0.1)`).
    /// Without `scaleup` the image is never enlarged.
    pub fn fit(orig: (u32, u32), target: (u32, u32), scaleup: bool) -> Self {
        let (w, h) = (orig.0 as f64, orig.1 as f64);
        let mut r = (target.1 as f64 / h).min(target.0 as f64 / w);
        if !scaleup {
            r = r.min(1.0);
        }
        // Python's round() rounds halves to even; so do we, to land on the same pixel.
        let new_w = (w * r).round_ties_even().max(1.0) as u32;
        let new_h = (h * r).round_ties_even().max(1.0) as u32;
        let dw = (target.0 - new_w.min(target.0)) as f64 / 2.0;
        let dh = (target.1 - new_h.min(target.1)) as f64 / 2.0;
        Self {
            scale: r as f32,
            pad_x: (dw - 0.1).round_ties_even() as f32,
            pad_y: (dh - 0.1).round_ties_even() as f32,
            orig_width: orig.0,
            orig_height: orig.1,
            new_width: new_w,
            new_height: new_h,
        }
    }

    /// A box from original pixels to input pixels.
    pub fn forward(&self, b: XyxyPx) -> XyxyPx {
        XyxyPx {
            x1: b.x1 * self.scale + self.pad_x,
            y1: b.y1 * self.scale + self.pad_y,
            x2: b.x2 * self.scale + self.pad_x,
            y2: b.y2 * self.scale + self.pad_y,
        }
    }

    /// A box from input pixels back to original pixels, clipped to the original image.
    pub fn inverse(&self, b: XyxyPx) -> XyxyPx {
        XyxyPx {
            x1: (b.x1 - self.pad_x) / self.scale,
            y1: (b.y1 - self.pad_y) / self.scale,
            x2: (b.x2 - self.pad_x) / self.scale,
            y2: (b.y2 - self.pad_y) / self.scale,
        }
        .clip(self.orig_width as f32, self.orig_height as f32)
    }
}

/// Scale plus translation: `out = s * p + (tx, ty)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaleShift {
    /// Scale (same on both axes).
    pub s: f32,
    /// X offset in output pixels.
    pub tx: f32,
    /// Y offset in output pixels.
    pub ty: f32,
}

impl ScaleShift {
    /// Apply to a box.
    pub fn apply(&self, b: XyxyPx) -> XyxyPx {
        XyxyPx {
            x1: b.x1 * self.s + self.tx,
            y1: b.y1 * self.s + self.ty,
            x2: b.x2 * self.s + self.tx,
            y2: b.y2 * self.s + self.ty,
        }
    }
}

/// Draw the `crop` region (source pixels `[x0, x1) x [y0, y1)`) of `src` into `dst`, mapped by `m`;
/// the parts that fall outside `dst` are dropped, and `dst` keeps its pixels elsewhere.
pub fn place_scaled(
    resizer: &mut Resizer,
    src: &RgbImage,
    crop: [u32; 4],
    m: ScaleShift,
    dst: &mut RgbImage,
) {
    let [cx0, cy0, cx1, cy1] = crop.map(|v| v as f32);
    let (dw, dh) = (dst.width() as f32, dst.height() as f32);
    // Output rectangle, rounded to whole pixels and clipped to the destination.
    let ox0 = (cx0 * m.s + m.tx).round().clamp(0.0, dw);
    let oy0 = (cy0 * m.s + m.ty).round().clamp(0.0, dh);
    let ox1 = (cx1 * m.s + m.tx).round().clamp(0.0, dw);
    let oy1 = (cy1 * m.s + m.ty).round().clamp(0.0, dh);
    if ox1 - ox0 < 1.0 || oy1 - oy0 < 1.0 {
        return;
    }
    // The source window that lands exactly on that rectangle.
    let sx0 = ((ox0 - m.tx) / m.s).clamp(cx0, cx1) as f64;
    let sy0 = ((oy0 - m.ty) / m.s).clamp(cy0, cy1) as f64;
    let sx1 = ((ox1 - m.tx) / m.s).clamp(cx0, cx1) as f64;
    let sy1 = ((oy1 - m.ty) / m.s).clamp(cy0, cy1) as f64;
    if sx1 - sx0 <= 0.0 || sy1 - sy0 <= 0.0 {
        return;
    }
    let (ox0, oy0, ow, oh) = (
        ox0 as u32,
        oy0 as u32,
        (ox1 - ox0) as u32,
        (oy1 - oy0) as u32,
    );
    let mut view =
        CroppedImageMut::new(dst, ox0, oy0, ow, oh).expect("rectangle clipped to the destination");
    let options = ResizeOptions::new()
        .resize_alg(ResizeAlg::Convolution(FilterType::Bilinear))
        .crop(sx0, sy0, sx1 - sx0, sy1 - sy0);
    resizer
        .resize(src, &mut view, &options)
        .expect("same pixel type, non-empty crop");
}

/// The size of an image of `(w, h)` scaled to fit inside `(tw, th)` (Ultralytics `LetterBox`'s
/// `r = min(th / h, tw / w)`), keeping the aspect ratio. For a square target this is the long
/// side resize of Ultralytics `load_image`.
pub fn fit_size((w, h): (u32, u32), (tw, th): (u32, u32)) -> (u32, u32) {
    let r = (tw as f64 / w as f64).min(th as f64 / h as f64);
    (
        ((w as f64 * r).round() as u32).max(1),
        ((h as f64 * r).round() as u32).max(1),
    )
}

/// Resize so the long side is `target` (Ultralytics `load_image`), keeping the aspect ratio.
pub fn resize_long_side(resizer: &mut Resizer, src: &RgbImage, target: u32) -> RgbImage {
    resize_fit_cow(resizer, src, (target, target)).into_owned()
}

/// Resize to fit inside `target` (`(w, h)`, [`fit_size`]), borrowing `src` when it already has
/// the size (no copy).
pub fn resize_fit_cow<'a>(
    resizer: &mut Resizer,
    src: &'a RgbImage,
    target: (u32, u32),
) -> Cow<'a, RgbImage> {
    let (w, h) = fit_size(src.dimensions(), target);
    if (w, h) == src.dimensions() {
        return Cow::Borrowed(src);
    }
    let mut out = RgbImage::new(w, h);
    let options = ResizeOptions::new().resize_alg(ResizeAlg::Convolution(FilterType::Bilinear));
    resizer
        .resize(src, &mut out, &options)
        .expect("same pixel type");
    Cow::Owned(out)
}

/// Where an image already resized to fit `target` (`resized` pixels, from an `orig` image)
/// lands in the `target` input (`(w, h)`): centred, never scaled again; the scale is relative
/// to `orig`.
fn letterbox_of_resized(resized: (u32, u32), orig: (u32, u32), target: (u32, u32)) -> Letterbox {
    let fit = Letterbox::fit(resized, target, false);
    Letterbox {
        scale: resized.0 as f32 / orig.0 as f32,
        orig_width: orig.0,
        orig_height: orig.1,
        ..fit
    }
}

/// Place an image already resized to fit `target` (by [`resize_long_side`] for a square one)
/// into a grey canvas of `target` (`(w, h)`), centred; the returned [`Letterbox`] maps from the
/// `orig` image it came from. The validation loader and inference both use this, so they see
/// identical pixels.
pub fn letterbox_resized(
    resizer: &mut Resizer,
    resized: &RgbImage,
    orig: (u32, u32),
    target: (u32, u32),
) -> (RgbImage, Letterbox) {
    let (w, h) = resized.dimensions();
    let letterbox = letterbox_of_resized((w, h), orig, target);
    let m = ScaleShift {
        s: 1.0,
        tx: letterbox.pad_x,
        ty: letterbox.pad_y,
    };
    let mut canvas = grey_canvas(target.0, target.1);
    place_scaled(resizer, resized, [0, 0, w, h], m, &mut canvas);
    (canvas, letterbox)
}

/// Letterbox a decoded image into a `target` (`(w, h)`) input exactly as the validation loader
/// does for a square one (Ultralytics `LetterBox` after `load_image`): bilinear resize to fit,
/// centred on grey 114. A rectangular target is Ultralytics' `imgsz=(h, w)`.
pub fn letterbox_image(image: &RgbImage, target: (u32, u32)) -> (RgbImage, Letterbox) {
    let mut resizer = Resizer::new();
    let resized = resize_fit_cow(&mut resizer, image, target);
    letterbox_resized(&mut resizer, &resized, image.dimensions(), target)
}

/// [`letterbox_image`] straight into a planar `[3, th, tw]` float input (`v / 255`, the values
/// [`planar_into`] gives for `letterbox_image`'s pixels), appended to `out`. The canvas is never
/// built and every value is written once: the resized pixels are converted row by row and the
/// padding is a constant run. This is the inference path; a zero-filled buffer (or the canvas)
/// costs a whole extra pass over the input's memory, as much as the conversion itself.
pub fn letterbox_planar(
    resizer: &mut Resizer,
    image: &RgbImage,
    target: (u32, u32),
    out: &mut Vec<f32>,
) -> Letterbox {
    let (tw, th) = (target.0 as usize, target.1 as usize);
    let resized = resize_fit_cow(resizer, image, target);
    let letterbox = letterbox_of_resized(resized.dimensions(), image.dimensions(), target);
    // The same rectangle `place_scaled` copies into: the resized image at the padding offset.
    let (x0, y0) = (letterbox.pad_x as usize, letterbox.pad_y as usize);
    let (w, h) = (resized.width() as usize, resized.height() as usize);
    let unit = unit_table();
    let pad = unit[PAD_VALUE as usize];
    out.reserve(3 * tw * th);
    let start = out.len();
    for c in 0..3 {
        out.extend(std::iter::repeat_n(pad, y0 * tw + x0));
        for (y, row) in resized.as_raw().chunks_exact(3 * w).enumerate() {
            if y > 0 {
                out.extend(std::iter::repeat_n(pad, tw - w));
            }
            out.extend(row.chunks_exact(3).map(|px| unit[px[c] as usize]));
        }
        out.extend(std::iter::repeat_n(pad, tw - w - x0 + (th - y0 - h) * tw));
    }
    debug_assert_eq!(out.len() - start, 3 * tw * th);
    letterbox
}

/// `v / 255` for every byte: a table gives the exact quotient without a division per value.
fn unit_table() -> [f32; 256] {
    std::array::from_fn(|v| v as f32 / 255.0)
}

/// One row of interleaved RGB into three planes.
fn planar_row(row: &[u8], r: &mut [f32], g: &mut [f32], b: &mut [f32], unit: &[f32; 256]) {
    for (((px, r), g), b) in row.chunks_exact(3).zip(r).zip(g).zip(b) {
        *r = unit[px[0] as usize];
        *g = unit[px[1] as usize];
        *b = unit[px[2] as usize];
    }
}

/// An RGB image as planar `[3, H, W]` floats `v / 255` (the model's input layout) into `dst`.
///
/// # Panics
/// When `dst` does not hold exactly `3 * W * H` values.
pub fn planar_into(image: &RgbImage, dst: &mut [f32]) {
    let plane = image.width() as usize * image.height() as usize;
    assert_eq!(
        dst.len(),
        3 * plane,
        "a [3, {}, {}] input holds {} values",
        image.height(),
        image.width(),
        3 * plane
    );
    let (r, rest) = dst.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    planar_row(image.as_raw(), r, g, b, &unit_table());
}

/// A `w` x `h` image filled with the padding grey.
pub fn grey_canvas(w: u32, h: u32) -> RgbImage {
    RgbImage::from_pixel(w, h, Rgb([PAD_VALUE; 3]))
}

/// Map labels through `m`, clip them to `w` x `h`, and keep those that are still real objects
/// (Ultralytics `box_candidates`: width and height over 2 px, at least 10% of the scaled area
/// left, aspect ratio under 100).
pub fn transform_labels(labels: &[PxLabel], m: ScaleShift, w: u32, h: u32) -> Vec<PxLabel> {
    labels
        .iter()
        .filter_map(|l| {
            let moved = m.apply(l.bbox);
            let clipped = moved.clip(w as f32, h as f32);
            let (w1, h1) = (l.bbox.width() * m.s, l.bbox.height() * m.s);
            let (w2, h2) = (clipped.width(), clipped.height());
            let eps = 1e-16;
            let aspect = (w2 / (h2 + eps)).max(h2 / (w2 + eps));
            let keep = w2 > 2.0 && h2 > 2.0 && w2 * h2 / (w1 * h1 + eps) > 0.1 && aspect < 100.0;
            keep.then_some(PxLabel {
                class: l.class,
                bbox: clipped,
            })
        })
        .collect()
}

/// Mirror left-right, in place, and the labels with it.
pub fn flip_horizontal(img: &mut RgbImage, labels: &mut [PxLabel]) {
    image::imageops::flip_horizontal_in_place(img);
    let w = img.width() as f32;
    for l in labels {
        let b = l.bbox;
        l.bbox = XyxyPx {
            x1: w - b.x2,
            y1: b.y1,
            x2: w - b.x1,
            y2: b.y2,
        };
    }
}

/// Ultralytics `RandomHSV` (8.3.79 on): lookup tables in OpenCV's 8-bit HSV space (H in
/// [0, 180)). `gains` are `1 + U(-1, 1) * gain`: saturation and value are multiplied by theirs,
/// hue is turned by `(gain - 1) * 180` (a rotation of the colour circle: `--hsv-h 0.5` reaches
/// every hue; before 8.3.79 hue was multiplied too, which leaves reds and browns where they are).
pub fn hsv_jitter(img: &mut RgbImage, gains: [f32; 3]) {
    let mut lut_h = [0u8; 256];
    let mut lut_s = [0u8; 256];
    let mut lut_v = [0u8; 256];
    let turn = (gains[0] - 1.0) * 180.0;
    for x in 0..256 {
        let xf = x as f32;
        lut_h[x] = (xf + turn).rem_euclid(180.0) as u8;
        lut_s[x] = (xf * gains[1]).clamp(0.0, 255.0) as u8;
        lut_v[x] = (xf * gains[2]).clamp(0.0, 255.0) as u8;
    }
    // Per-pixel divisions dominate the conversion; reciprocal tables take them out.
    let recip: [f32; 256] = std::array::from_fn(|d| if d == 0 { 0.0 } else { 1.0 / d as f32 });
    // Neighbouring pixels often share a colour (flat surfaces, the padding grey), so a small
    // direct-mapped memo of colour -> jittered colour skips most conversions; results are exact.
    const MEMO: usize = 4096;
    let mut memo_key = vec![u32::MAX; MEMO];
    let mut memo_val = vec![[0u8; 3]; MEMO];
    for px in img.chunks_exact_mut(3) {
        let key = (px[0] as u32) << 16 | (px[1] as u32) << 8 | px[2] as u32;
        let slot = (key.wrapping_mul(0x9E37_79B1) >> 20) as usize & (MEMO - 1);
        if memo_key[slot] != key {
            let [h, s, v] = rgb_to_hsv_with([px[0], px[1], px[2]], &recip);
            memo_key[slot] = key;
            memo_val[slot] = hsv_to_rgb([lut_h[h as usize], lut_s[s as usize], lut_v[v as usize]]);
        }
        px.copy_from_slice(&memo_val[slot]);
    }
}

/// Every pixel replaced by its BT.601 luma in all three channels (OpenCV's `COLOR_RGB2GRAY`
/// weights, rounded).
pub fn to_grey(img: &mut RgbImage) {
    for px in img.chunks_exact_mut(3) {
        let y =
            (299 * u32::from(px[0]) + 587 * u32::from(px[1]) + 114 * u32::from(px[2]) + 500) / 1000;
        px.fill(y as u8);
    }
}

/// OpenCV `COLOR_RGB2HSV` for 8-bit images: H = degrees / 2, S and V in [0, 255].
///
/// Rounding is done as `(x + 0.5) as u8` on non-negative values: `f32::round` is a libm call on
/// baseline x86-64 and made this the slowest step of the loader.
#[cfg(test)]
pub fn rgb_to_hsv(rgb: [u8; 3]) -> [u8; 3] {
    let recip: [f32; 256] = std::array::from_fn(|d| if d == 0 { 0.0 } else { 1.0 / d as f32 });
    rgb_to_hsv_with(rgb, &recip)
}

/// [`rgb_to_hsv`] with a table of `1 / d` for d in 0..256.
#[inline]
fn rgb_to_hsv_with([r, g, b]: [u8; 3], recip: &[f32; 256]) -> [u8; 3] {
    let v = r.max(g).max(b);
    let min = r.min(g).min(b);
    let diff = v - min;
    let s = (255.0 * diff as f32 * recip[v as usize] + 0.5) as u8;
    let (rf, gf, bf) = (r as f32, g as f32, b as f32);
    let sixty = 60.0 * recip[diff as usize];
    let mut h = if v == r {
        (gf - bf) * sixty
    } else if v == g {
        120.0 + (bf - rf) * sixty
    } else {
        240.0 + (rf - gf) * sixty
    };
    if h < 0.0 {
        h += 360.0;
    }
    let h = (h * 0.5 + 0.5) as u32;
    [if h >= 180 { (h - 180) as u8 } else { h as u8 }, s, v]
}

/// The inverse of [`rgb_to_hsv`].
#[inline]
pub fn hsv_to_rgb([h, s, v]: [u8; 3]) -> [u8; 3] {
    let sector = (h as u32 / 30) % 6;
    let f = (h as u32 - 30 * (h as u32 / 30)) as f32 / 30.0;
    let sf = s as f32 / 255.0;
    let vf = v as f32;
    let p = vf * (1.0 - sf);
    let q = vf * (1.0 - sf * f);
    let t = vf * (1.0 - sf * (1.0 - f));
    let (r, g, b) = match sector {
        0 => (vf, t, p),
        1 => (q, vf, p),
        2 => (p, vf, t),
        3 => (p, q, vf),
        4 => (t, p, vf),
        _ => (vf, p, q),
    };
    [(r + 0.5) as u8, (g + 0.5) as u8, (b + 0.5) as u8]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letterbox_matches_ultralytics_rounding() {
        // 640x480 into 320x320: r = 0.5, 320x240, 40 px of padding top and bottom.
        let lb = Letterbox::fit((640, 480), (320, 320), true);
        assert_eq!(
            (lb.new_width, lb.new_height, lb.pad_x, lb.pad_y),
            (320, 240, 0.0, 40.0)
        );
        // odd padding: 100x61 into 64x64 -> r = 0.64, 64x39, dh = 12.5 -> top 12, bottom 13
        let lb = Letterbox::fit((100, 61), (64, 64), true);
        assert_eq!((lb.new_width, lb.new_height, lb.pad_y), (64, 39, 12.0));
        // no upscaling when asked
        let lb = Letterbox::fit((32, 16), (64, 64), false);
        assert_eq!(
            (lb.scale, lb.new_width, lb.pad_x, lb.pad_y),
            (1.0, 32, 16.0, 24.0)
        );
    }

    #[test]
    fn the_planar_letterbox_is_the_canvas_letterbox_converted() {
        // Landscape, portrait, odd padding, already the right size, smaller than the input, and
        // a strip: the inference path must give the loader's pixels exactly.
        // Rectangular inputs too: a 4:3 frame into 320x256 (pads 8 rows each side), a portrait
        // one into a landscape input (pads the columns), a strip into a tall input.
        let cases = [
            (640, 480, (320, 320)),
            (480, 640, (320, 320)),
            (100, 61, (64, 64)),
            (320, 200, (320, 320)),
            (50, 30, (96, 96)),
            (201, 13, (64, 64)),
            (640, 480, (320, 256)),
            (480, 640, (320, 256)),
            (201, 13, (32, 96)),
        ];
        let mut resizer = Resizer::new();
        for (w, h, (tw, th)) in cases {
            let img = RgbImage::from_fn(w, h, |x, y| {
                Rgb([(x * 7 + y) as u8, (y * 5) as u8, (x ^ y) as u8])
            });
            let (canvas, expected) = letterbox_image(&img, (tw, th));
            assert_eq!(canvas.dimensions(), (tw, th));
            let mut want = vec![0f32; 3 * (tw * th) as usize];
            planar_into(&canvas, &mut want);
            let mut got = vec![-1.0];
            let lb = letterbox_planar(&mut resizer, &img, (tw, th), &mut got);
            assert_eq!(got.remove(0), -1.0, "appends after what is there");
            assert_eq!(lb, expected, "{w}x{h} into {tw}x{th}");
            let differ = want
                .iter()
                .zip(&got)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(differ, 0, "{w}x{h} into {tw}x{th}: {differ} values differ");
        }
        // 640x480 into 320x256 is Ultralytics' LetterBox((256, 320)): scale 0.5, 8 rows above.
        let lb = letterbox_planar(
            &mut resizer,
            &RgbImage::new(640, 480),
            (320, 256),
            &mut Vec::new(),
        );
        assert_eq!(
            (lb.scale, lb.new_width, lb.new_height, lb.pad_x, lb.pad_y),
            (0.5, 320, 240, 0.0, 8.0)
        );
    }

    #[test]
    fn letterboxed_boxes_map_back_to_the_original() {
        let lb = Letterbox::fit((640, 480), (320, 320), true);
        let b = XyxyPx {
            x1: 100.0,
            y1: 50.0,
            x2: 300.0,
            y2: 400.0,
        };
        let f = lb.forward(b);
        assert_eq!(
            f,
            XyxyPx {
                x1: 50.0,
                y1: 65.0,
                x2: 150.0,
                y2: 240.0
            }
        );
        let back = lb.inverse(f);
        assert!((back.x1 - b.x1).abs() < 1e-4 && (back.y2 - b.y2).abs() < 1e-4);
    }

    #[test]
    fn hsv_round_trip_is_close() {
        for rgb in [
            [0u8, 0, 0],
            [255, 255, 255],
            [200, 30, 40],
            [10, 200, 90],
            [30, 60, 250],
            [128, 128, 0],
        ] {
            let back = hsv_to_rgb(rgb_to_hsv(rgb));
            for c in 0..3 {
                assert!(
                    (back[c] as i32 - rgb[c] as i32).abs() <= 3,
                    "{rgb:?} -> {back:?}"
                );
            }
        }
        // OpenCV reference points: pure red (0, 255, 255), pure green (60, 255, 255), blue (120,
        // ...)
        assert_eq!(rgb_to_hsv([255, 0, 0]), [0, 255, 255]);
        assert_eq!(rgb_to_hsv([0, 255, 0]), [60, 255, 255]);
        assert_eq!(rgb_to_hsv([0, 0, 255]), [120, 255, 255]);
    }

    #[test]
    fn unit_gains_leave_the_image_nearly_unchanged() {
        let mut img = RgbImage::from_fn(16, 16, |x, y| Rgb([(x * 16) as u8, (y * 16) as u8, 77]));
        let orig = img.clone();
        hsv_jitter(&mut img, [1.0, 1.0, 1.0]);
        let max_diff = img
            .pixels()
            .zip(orig.pixels())
            .flat_map(|(a, b)| (0..3).map(move |c| (a.0[c] as i32 - b.0[c] as i32).abs()))
            .max();
        assert!(max_diff.unwrap() <= 3);
    }

    #[test]
    fn a_hue_gain_turns_every_colour_round_the_circle_reds_included() {
        // Half a turn (gain 1.5: 90 of OpenCV's 180 hue units): red becomes cyan, brown kraft
        // a blue. Multiplying the hue, as Ultralytics did before 8.3.79, left both where they
        // were (0 * 1.5 = 0).
        let mut img = RgbImage::from_fn(2, 1, |x, _| {
            if x == 0 {
                Rgb([200, 0, 0])
            } else {
                Rgb([150, 110, 70])
            }
        });
        hsv_jitter(&mut img, [1.5, 1.0, 1.0]);
        let [r, g, b] = img.get_pixel(0, 0).0;
        assert!(
            r < 10 && g > 190 && b > 190,
            "red turned to {:?}",
            [r, g, b]
        );
        let [r, _, b] = img.get_pixel(1, 0).0;
        assert!(b > r + 50, "kraft turned to {:?}", img.get_pixel(1, 0).0);
    }

    #[test]
    fn the_colour_memo_gives_the_same_pixels_as_converting_each_one() {
        // many repeated colours and many distinct ones, so the memo both hits and collides
        let img = RgbImage::from_fn(97, 61, |x, y| {
            let k = (x * 7919 + y * 104729) % 5003;
            if x % 3 == 0 {
                Rgb([114, 114, 114])
            } else {
                Rgb([(k % 256) as u8, (k / 7 % 256) as u8, (k / 31 % 256) as u8])
            }
        });
        let gains = [1.01, 0.6, 1.3];
        let mut fast = img.clone();
        hsv_jitter(&mut fast, gains);
        // Ultralytics 8.4's tables: `(x + r * 180) % 180` for hue, `clip(x * (r + 1))` else.
        let lut = |x: u8, g: f32, hue: bool| {
            if hue {
                (x as f32 + (g - 1.0) * 180.0).rem_euclid(180.0) as u8
            } else {
                (x as f32 * g).clamp(0.0, 255.0) as u8
            }
        };
        for (a, b) in img.pixels().zip(fast.pixels()) {
            let [h, s, v] = rgb_to_hsv(a.0);
            let expect = hsv_to_rgb([
                lut(h, gains[0], true),
                lut(s, gains[1], false),
                lut(v, gains[2], false),
            ]);
            assert_eq!(b.0, expect, "pixel {:?}", a.0);
        }
    }

    #[test]
    fn flipping_mirrors_boxes() {
        let mut img = RgbImage::new(100, 50);
        img.put_pixel(10, 5, Rgb([255, 0, 0]));
        let mut labels = vec![PxLabel {
            class: 1,
            bbox: XyxyPx {
                x1: 10.0,
                y1: 5.0,
                x2: 30.0,
                y2: 25.0,
            },
        }];
        flip_horizontal(&mut img, &mut labels);
        assert_eq!(img.get_pixel(89, 5).0, [255, 0, 0]);
        assert_eq!(
            labels[0].bbox,
            XyxyPx {
                x1: 70.0,
                y1: 5.0,
                x2: 90.0,
                y2: 25.0
            }
        );
    }

    #[test]
    fn boxes_that_leave_the_image_are_dropped_and_the_rest_clipped() {
        let labels = vec![
            PxLabel {
                class: 0,
                bbox: XyxyPx {
                    x1: 10.0,
                    y1: 10.0,
                    x2: 50.0,
                    y2: 50.0,
                },
            },
            PxLabel {
                class: 1,
                bbox: XyxyPx {
                    x1: 90.0,
                    y1: 10.0,
                    x2: 130.0,
                    y2: 50.0,
                },
            },
            PxLabel {
                class: 1,
                bbox: XyxyPx {
                    x1: 300.0,
                    y1: 10.0,
                    x2: 340.0,
                    y2: 50.0,
                },
            },
        ];
        let m = ScaleShift {
            s: 1.0,
            tx: 0.0,
            ty: 0.0,
        };
        let out = transform_labels(&labels, m, 100, 100);
        assert_eq!(out.len(), 2);
        assert_eq!(
            out[1].bbox,
            XyxyPx {
                x1: 90.0,
                y1: 10.0,
                x2: 100.0,
                y2: 50.0
            }
        );
        // 25% of the area left: kept; a sliver of 4% is dropped
        let sliver = vec![PxLabel {
            class: 0,
            bbox: XyxyPx {
                x1: 98.0,
                y1: 0.0,
                x2: 148.0,
                y2: 50.0,
            },
        }];
        assert!(transform_labels(&sliver, m, 100, 100).is_empty());
    }

    #[test]
    fn placing_a_scaled_crop_puts_pixels_where_the_map_says() {
        let mut resizer = Resizer::new();
        // a 20x20 source with a white 10x10 square at (5, 5)
        let src = RgbImage::from_fn(20, 20, |x, y| {
            if (5..15).contains(&x) && (5..15).contains(&y) {
                Rgb([255; 3])
            } else {
                Rgb([0; 3])
            }
        });
        let mut dst = grey_canvas(64, 64);
        let m = ScaleShift {
            s: 2.0,
            tx: 10.0,
            ty: 4.0,
        };
        place_scaled(&mut resizer, &src, [0, 0, 20, 20], m, &mut dst);
        // square maps to [20, 40) x [14, 34)
        assert_eq!(dst.get_pixel(30, 24).0, [255; 3]);
        assert_eq!(dst.get_pixel(12, 8).0, [0; 3]);
        assert_eq!(
            dst.get_pixel(5, 5).0,
            [PAD_VALUE; 3],
            "outside the placed image stays grey"
        );
        assert_eq!(dst.get_pixel(55, 50).0, [PAD_VALUE; 3]);
    }
}
