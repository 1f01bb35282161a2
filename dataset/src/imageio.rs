//! Decoding images the way a camera meant them: EXIF orientation applied, truncated files caught.

use std::path::Path;

use image::{DynamicImage, ImageDecoder, ImageReader, RgbImage};

use crate::error::{Error, Result};

/// Decode an image file to RGB with its EXIF orientation applied.
///
/// A JPEG without its end-of-image marker is rejected: decoders fill the missing rows with grey
/// and report success, which would silently train on half images.
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    // 256 MiB, far past any encoded training image.
    let bytes =
        gazegate_report::bounded::read(path, gazegate_report::bounded::FileBound::of(256 << 20))
            .map_err(crate::error::io(path))?;
    decode_rgb(&bytes, path)
}

/// Decode image bytes (named by `path` in errors) to RGB with EXIF orientation applied.
pub fn decode_rgb(bytes: &[u8], path: &Path) -> Result<RgbImage> {
    let err = |message: String| Error::Image {
        path: path.to_path_buf(),
        message,
    };
    let reader = ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| err(format!("unreadable image: {e}")))?;
    let format = reader
        .format()
        .ok_or_else(|| err("unreadable image: unknown format".into()))?;
    if format == image::ImageFormat::Jpeg && !jpeg_is_complete(bytes) {
        return Err(err("truncated JPEG (no end-of-image marker)".into()));
    }
    let mut decoder = reader
        .into_decoder()
        .map_err(|e| err(format!("unreadable image: {e}")))?;
    let orientation = decoder
        .orientation()
        .unwrap_or(image::metadata::Orientation::NoTransforms);
    let mut img =
        DynamicImage::from_decoder(decoder).map_err(|e| err(format!("corrupt image: {e}")))?;
    img.apply_orientation(orientation);
    if img.width() < 10 || img.height() < 10 {
        return Err(err(format!(
            "image is {}x{} pixels, smaller than 10x10",
            img.width(),
            img.height()
        )));
    }
    Ok(img.into_rgb8())
}

/// The end-of-image marker may be followed by padding, so look at the last few bytes.
fn jpeg_is_complete(bytes: &[u8]) -> bool {
    let tail = &bytes[bytes.len().saturating_sub(32)..];
    tail.windows(2).any(|w| w == [0xFF, 0xD9])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg(w: u32, h: u32) -> Vec<u8> {
        let img = RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 8) as u8, (y * 8) as u8, 128]));
        let mut out = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut out),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
        out
    }

    #[test]
    fn a_complete_jpeg_decodes() {
        let img = decode_rgb(&jpeg(32, 16), Path::new("a.jpg")).unwrap();
        assert_eq!(img.dimensions(), (32, 16));
    }

    #[test]
    fn a_truncated_jpeg_is_rejected_by_name() {
        let bytes = jpeg(32, 16);
        let err = decode_rgb(&bytes[..bytes.len() / 2], Path::new("half.jpg"))
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("half.jpg: truncated JPEG"), "{err}");
    }

    #[test]
    fn text_is_not_an_image() {
        let err = decode_rgb(b"hello", Path::new("x.png"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("x.png: unreadable image"), "{err}");
    }

    #[test]
    fn exif_orientation_rotates_the_pixels() {
        // A 32x16 JPEG with an APP1 Exif segment saying "rotate 90 CW" (orientation 6) must come
        // out 16x32. The segment is built by hand: TIFF header, one IFD entry 0x0112 SHORT = 6.
        let plain = jpeg(32, 16);
        let mut tiff = vec![
            b'M', b'M', 0, 42, 0, 0, 0, 8, 0, 1, 0x01, 0x12, 0, 3, 0, 0, 0, 1, 0, 6, 0, 0, 0, 0, 0,
            0,
        ];
        let mut app1 = b"Exif\0\0".to_vec();
        app1.append(&mut tiff);
        let len = (app1.len() + 2) as u16;
        let mut bytes = vec![0xFF, 0xD8, 0xFF, 0xE1, (len >> 8) as u8, len as u8];
        bytes.extend_from_slice(&app1);
        bytes.extend_from_slice(&plain[2..]);
        let img = decode_rgb(&bytes, Path::new("rotated.jpg")).unwrap();
        assert_eq!(img.dimensions(), (16, 32));
    }
}
