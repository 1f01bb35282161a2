//! `gazegate dataset preview`: a grid of loader output with boxes and class names, like a
//! training-batch preview, so a user sees exactly what the model will be trained on.

use std::path::Path;

use crate::boxes::Label;
use crate::draw::{draw_box, grid};
use crate::error::{Error, Result};
use crate::loader::{Loader, Mosaic, Sample};

/// Draw a sample's labels onto a copy of its image.
pub fn annotate_sample(sample: &Sample, names: &[String]) -> image::RgbImage {
    let mut img = sample.image.clone();
    let (w, h) = (img.width() as f32, img.height() as f32);
    for Label { class, bbox } in &sample.labels {
        let name = names.get(*class).map(String::as_str).unwrap_or("?");
        draw_box(&mut img, bbox.to_xyxy_px(w, h), *class, name);
    }
    img
}

/// Write a PNG grid of the first `count` samples of `epoch` (atomically).
pub fn write_preview(
    loader: &Loader,
    names: &[String],
    count: usize,
    epoch: u64,
    mosaic: Mosaic,
    out: &Path,
) -> Result<usize> {
    let count = count.min(loader.len()).max(1);
    let samples: Vec<image::RgbImage> = (0..count)
        .map(|p| {
            loader
                .sample(epoch, p, mosaic)
                .map(|s| annotate_sample(&s, names))
        })
        .collect::<Result<_>>()?;
    write_grid(&samples, out)?;
    Ok(count)
}

/// Write `images` (one size) as a PNG grid about as wide as tall, atomically.
pub fn write_grid(images: &[image::RgbImage], out: &Path) -> Result<()> {
    let cols = (images.len() as f64).sqrt().ceil() as usize;
    let picture = grid(images, cols);
    let mut png = Vec::new();
    picture
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| Error::Image {
            path: out.to_path_buf(),
            message: e.to_string(),
        })?;
    gazegate_report::write_atomic(out, png).map_err(Error::from)
}
