//! Pre-processing shared by every inference caller: decode (EXIF orientation applied), letterbox
//! onto grey 114 exactly as the validation loader does (the same `gazegate_dataset` code, so
//! training, validation and inference see identical pixels), RGB, `/255`, NCHW.

use std::cell::RefCell;
use std::path::Path;

use fast_image_resize::Resizer;
use gazegate_dataset::Letterbox;
use image::RgbImage;
use rayon::prelude::*;

use crate::Error;

/// One image ready for the model.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The letterboxed RGB, the model input's size.
    pub image: RgbImage,
    /// How the original maps into it (for un-letterboxing the boxes).
    pub letterbox: Letterbox,
}

/// Decode an image file (EXIF orientation applied; truncated JPEGs refused).
///
/// # Errors
/// [`Error::Image`] naming the file.
pub fn decode(path: &Path) -> Result<RgbImage, Error> {
    gazegate_dataset::load_rgb(path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Decode image bytes, naming `path` in errors.
pub fn decode_bytes(bytes: &[u8], path: &Path) -> Result<RgbImage, Error> {
    gazegate_dataset::decode_rgb(bytes, path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Letterbox into a `size` (`(w, h)`) input (Ultralytics `LetterBox` with `auto=False`, as in
/// val).
pub fn letterbox(image: &RgbImage, size: (u32, u32)) -> Prepared {
    let (image, letterbox) = gazegate_dataset::letterbox_image(image, size);
    Prepared { image, letterbox }
}

/// `[N, 3, H, W]` floats in `[0, 1]` from letterboxed images of one size (planar RGB).
pub fn to_nchw(images: &[&RgbImage]) -> Vec<f32> {
    let (w, h) = images.first().map(|i| i.dimensions()).unwrap_or((0, 0));
    let per_image = 3 * (w * h) as usize;
    let mut out = vec![0f32; images.len() * per_image];
    if per_image > 0 {
        out.par_chunks_mut(per_image)
            .zip(images.par_iter())
            .for_each(|(dst, img)| gazegate_dataset::planar_into(img, dst));
    }
    out
}

thread_local! {
    /// One resizer per thread keeps its scratch buffers between images.
    static RESIZER: RefCell<Resizer> = RefCell::new(Resizer::new());
}

/// Decoded images straight to the model input of `size` (`(w, h)`): `[N, 3, h, w]` floats and each
/// image's [`Letterbox`]. The values are exactly `to_nchw` of [`letterbox`] (the loader's pixels),
/// but the letterboxed canvas is never built and no value is written twice
/// (`gazegate_dataset::letterbox_planar`).
pub fn prepare_batch(images: &[RgbImage], size: (u32, u32)) -> (Vec<f32>, Vec<Letterbox>) {
    let mut input = Vec::with_capacity(images.len() * 3 * size.0 as usize * size.1 as usize);
    let letterboxes = RESIZER.with_borrow_mut(|resizer| {
        images
            .iter()
            .map(|img| gazegate_dataset::letterbox_planar(resizer, img, size, &mut input))
            .collect()
    });
    (input, letterboxes)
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
        let p = letterbox(&img, (64, 64));
        assert_eq!(p.image.dimensions(), (64, 64));
        assert_eq!(p.letterbox.pad_y, 16.0);
        assert_eq!(p.letterbox.pad_x, 0.0);
        assert!((p.letterbox.scale - 0.64).abs() < 1e-6);
        assert_eq!(p.image.get_pixel(5, 2).0, [114, 114, 114]);
        assert_eq!(p.image.get_pixel(32, 32).0, [200, 10, 30]);
    }

    #[test]
    fn a_prepared_batch_is_the_letterboxed_images_in_nchw() {
        let a = RgbImage::from_fn(90, 60, |x, y| Rgb([x as u8, y as u8, (x * y) as u8]));
        let b = RgbImage::from_fn(40, 70, |x, y| Rgb([(x + y) as u8, 200, x as u8]));
        for size in [(64, 64), (64, 48)] {
            let (input, letterboxes) = prepare_batch(&[a.clone(), b.clone()], size);
            let (pa, pb) = (letterbox(&a, size), letterbox(&b, size));
            assert_eq!(pa.image.dimensions(), size);
            assert_eq!(letterboxes, vec![pa.letterbox, pb.letterbox]);
            assert_eq!(input, to_nchw(&[&pa.image, &pb.image]));
        }
    }

    #[test]
    fn nchw_is_planar_rgb_over_255() {
        let img = RgbImage::from_fn(2, 1, |x, _| {
            if x == 0 {
                Rgb([255, 0, 51])
            } else {
                Rgb([0, 102, 0])
            }
        });
        let v = to_nchw(&[&img]);
        assert_eq!(v, vec![1.0, 0.0, 0.0, 0.4, 0.2, 0.0]);
    }
}
