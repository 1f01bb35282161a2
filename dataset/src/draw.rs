//! Boxes and class names drawn onto images: loader previews and annotated predictions.

use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_rect_mut, draw_hollow_rect_mut, draw_text_mut, text_size};
use imageproc::rect::Rect;

use crate::boxes::XyxyPx;

/// A distinct colour per class (first two: green for grasped, orange for not grasped).
pub fn class_colour(class: usize) -> Rgb<u8> {
    const PALETTE: [[u8; 3]; 8] = [
        [40, 200, 70],
        [255, 140, 0],
        [30, 144, 255],
        [220, 20, 60],
        [148, 0, 211],
        [0, 206, 209],
        [255, 215, 0],
        [139, 69, 19],
    ];
    Rgb(PALETTE[class % PALETTE.len()])
}

/// Draw a box (2 px outline) with a filled caption above it (inside when there is no room).
pub fn draw_box(img: &mut RgbImage, bbox: XyxyPx, class: usize, caption: &str) {
    let font = gazegate_report::font();
    let colour = class_colour(class);
    let (w, h) = (img.width() as f32, img.height() as f32);
    let b = bbox.clip(w - 1.0, h - 1.0);
    for inset in 0..2 {
        let (x, y) = (b.x1 as i32 + inset, b.y1 as i32 + inset);
        let (bw, bh) = (
            (b.width() as i32 - 2 * inset).max(1),
            (b.height() as i32 - 2 * inset).max(1),
        );
        draw_hollow_rect_mut(img, Rect::at(x, y).of_size(bw as u32, bh as u32), colour);
    }
    if caption.is_empty() {
        return;
    }
    let scale = (h / 40.0).clamp(10.0, 18.0);
    let (tw, th) = text_size(scale, &font, caption);
    let ty = if b.y1 as i32 - th as i32 - 2 >= 0 {
        b.y1 as i32 - th as i32 - 2
    } else {
        b.y1 as i32 + 2
    };
    let tx = (b.x1 as i32).min(img.width() as i32 - tw as i32 - 2).max(0);
    draw_filled_rect_mut(img, Rect::at(tx, ty).of_size(tw + 2, th + 2), colour);
    draw_text_mut(img, Rgb([255, 255, 255]), tx + 1, ty, scale, &font, caption);
}

/// Tile images into a grid `cols` wide (all images the size of the first).
pub fn grid(images: &[RgbImage], cols: usize) -> RgbImage {
    let (w, h) = images.first().map(|i| i.dimensions()).unwrap_or((1, 1));
    let cols = cols.max(1).min(images.len().max(1));
    let rows = images.len().div_ceil(cols).max(1);
    let mut out = RgbImage::from_pixel(w * cols as u32, h * rows as u32, Rgb([255, 255, 255]));
    for (i, img) in images.iter().enumerate() {
        let (x, y) = ((i % cols) as i64 * w as i64, (i / cols) as i64 * h as i64);
        image::imageops::replace(&mut out, img, x, y);
    }
    out
}
