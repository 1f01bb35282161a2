//! Pre-processing shared by every inference caller: decode (EXIF orientation applied), letterbox
//! onto grey 114 exactly as the validation loader does (the same `gazegate_dataset` code, so
//! training, validation and inference see identical pixels), RGB, `/255`, NCHW.

use std::path::Path;

use gazegate_dataset::Letterbox;
use image::RgbImage;
use rayon::prelude::*;

use crate::Error;

/// One image ready for the model.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// `imgsz` x `imgsz` letterboxed RGB.
    pub image: RgbImage,
    /// How the original maps into it (for un-letterboxing the boxes).
    pub letterbox: Letterbox,
}

/// Decode an image file (EXIF orientation applied; truncated JPEGs refused).
///
/// # Errors
/// [`Error::Image`] naming the file.
pub fn decode(path: &Path) -> Result<RgbImage, Error> {
    gazegate_dataset::load_rgb(path).map_err(|e| Error::Image { path: path.to_path_buf(), reason: e.to_string() })
}

/// Decode image bytes, naming `path` in errors.
pub fn decode_bytes(bytes: &[u8], path: &Path) -> Result<RgbImage, Error> {
    gazegate_dataset::decode_rgb(bytes, path).map_err(|e| Error::Image { path: path.to_path_buf(), reason: e.to_string() })
}

/// Letterbox into `imgsz` x `imgsz` (Ultralytics `LetterBox` with `auto=False`, as in val).
pub fn letterbox(image: &RgbImage, imgsz: u32) -> Prepared {
    let (image, letterbox) = gazegate_dataset::letterbox_image(image, imgsz);
    Prepared { image, letterbox }
}

/// `[N, 3, H, W]` floats in `[0, 1]` from letterboxed images of one size (planar RGB).
pub fn to_nchw(images: &[&RgbImage]) -> Vec<f32> {
    let (w, h) = images.first().map(|i| i.dimensions()).unwrap_or((0, 0));
    let plane = (w * h) as usize;
    let mut out = vec![0f32; images.len() * 3 * plane];
    if plane == 0 {
        return out;
    }
    // A table keeps the exact `v / 255` of the loader's collate without a division per value.
    let unit: [f32; 256] = std::array::from_fn(|v| v as f32 / 255.0);
    out.par_chunks_mut(3 * plane).zip(images.par_iter()).for_each(|(dst, img)| {
        let (r, rest) = dst.split_at_mut(plane);
        let (g, b) = rest.split_at_mut(plane);
        for (k, px) in img.as_raw().chunks_exact(3).enumerate() {
            r[k] = unit[px[0] as usize];
            g[k] = unit[px[1] as usize];
            b[k] = unit[px[2] as usize];
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Rgb;

    #[test]
    fn letterbox_pads_with_grey_and_keeps_the_aspect() {
        // 100x50 into 64: scale 0.64 -> 64x32, padded 16 rows top and bottom (Ultralytics'
        // round(dh -+ 0.1) split of 32 rows).
        let img = RgbImage::from_pixel(100, 50, Rgb([200, 10, 30]));
        let p = letterbox(&img, 64);
        assert_eq!(p.image.dimensions(), (64, 64));
        assert_eq!(p.letterbox.pad_y, 16.0);
        assert_eq!(p.letterbox.pad_x, 0.0);
        assert!((p.letterbox.scale - 0.64).abs() < 1e-6);
        assert_eq!(p.image.get_pixel(5, 2).0, [114, 114, 114]);
        assert_eq!(p.image.get_pixel(32, 32).0, [200, 10, 30]);
    }

    #[test]
    fn nchw_is_planar_rgb_over_255() {
        let img = RgbImage::from_fn(2, 1, |x, _| if x == 0 { Rgb([255, 0, 51]) } else { Rgb([0, 102, 0]) });
        let v = to_nchw(&[&img]);
        assert_eq!(v, vec![1.0, 0.0, 0.0, 0.4, 0.2, 0.0]);
    }
}
