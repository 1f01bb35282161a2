//! Decoding frames without trusting them: the format from the first bytes, the declared size from
//! the header before any pixel is decoded (a 65 KB PNG can declare 23000 x 23000, 1.6 GB of RGB),
//! and `image::Limits` on the decoder itself as a second fence.

use std::io::Cursor;

use image::{ImageFormat, ImageReader, Limits, RgbImage};

use crate::error::{Error, Result};

/// The format of a body, which must be JPEG or PNG (from its first bytes).
pub(crate) fn image_format(bytes: &[u8]) -> Result<ImageFormat> {
    let format = image::guess_format(bytes)
        .map_err(|_| Error::Image("the body is not a JPEG or PNG image".into()))?;
    if !matches!(format, ImageFormat::Jpeg | ImageFormat::Png) {
        return Err(Error::Image(format!(
            "the body is a {format:?} image; send JPEG or PNG"
        )));
    }
    Ok(format)
}

/// What the decoder may allocate for an image of `max_pixels`: its widest native layout (RGBA,
/// 16 bits a channel) plus a little for the decoder's own state.
fn limits(max_pixels: u64) -> Limits {
    let mut limits = Limits::default();
    limits.max_alloc = Some(max_pixels.saturating_mul(8).saturating_add(16 << 20));
    limits
}

fn reader(bytes: &[u8], format: ImageFormat, max_pixels: u64) -> ImageReader<Cursor<&[u8]>> {
    let mut reader = ImageReader::with_format(Cursor::new(bytes), format);
    reader.limits(limits(max_pixels));
    reader
}

/// The size the header of a body of `format` declares, refused with [`Error::ImageTooLarge`]
/// above `max_pixels`. Reads the header only: cheap enough to run before the frame is queued.
pub(crate) fn check_size(bytes: &[u8], format: ImageFormat, max_pixels: u64) -> Result<(u32, u32)> {
    let (width, height) = reader(bytes, format, max_pixels)
        .into_dimensions()
        .map_err(|e| Error::Image(format!("the {format:?} header cannot be read: {e}")))?;
    if u64::from(width) * u64::from(height) > max_pixels {
        let format = if format == ImageFormat::Png {
            "PNG"
        } else {
            "JPEG"
        };
        return Err(Error::ImageTooLarge {
            format,
            width,
            height,
            max: max_pixels,
        });
    }
    Ok((width, height))
}

/// An encoded JPEG or PNG whose header has been read and whose declared size is within the cap:
/// the only kind of frame the scheduler queues.
#[derive(Debug, Clone)]
pub struct CheckedImage {
    bytes: bytes::Bytes,
    format: ImageFormat,
    size: (u32, u32),
    max_pixels: u64,
}

impl CheckedImage {
    /// Check a body: JPEG or PNG, its header readable, at most `max_pixels` declared.
    pub fn new(bytes: bytes::Bytes, max_pixels: u64) -> Result<Self> {
        let format = image_format(&bytes)?;
        let size = check_size(&bytes, format, max_pixels)?;
        Ok(Self {
            bytes,
            format,
            size,
            max_pixels,
        })
    }

    /// The size its header declares.
    pub fn size(&self) -> (u32, u32) {
        self.size
    }

    /// Decode to RGB (the decoder's allocations capped for `max_pixels`).
    pub fn decode(&self) -> Result<RgbImage> {
        decode_as(&self.bytes, self.format, self.max_pixels)
    }
}

/// Decode a body of a known format to RGB, checking its size first.
pub(crate) fn decode_as(bytes: &[u8], format: ImageFormat, max_pixels: u64) -> Result<RgbImage> {
    check_size(bytes, format, max_pixels)?;
    let im = reader(bytes, format, max_pixels)
        .decode()
        .map_err(|e| Error::Image(format!("the {format:?} body cannot be decoded: {e}")))?;
    Ok(im.into_rgb8())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(w: u32, h: u32) -> Vec<u8> {
        let mut out = Vec::new();
        RgbImage::new(w, h)
            .write_to(&mut Cursor::new(&mut out), ImageFormat::Png)
            .unwrap();
        out
    }

    #[test]
    fn frames_over_the_pixel_cap_are_refused_from_their_header_naming_the_size() {
        let small = png(40, 30);
        assert_eq!(
            decode_as(&small, ImageFormat::Png, 1200)
                .unwrap()
                .dimensions(),
            (40, 30),
            "exactly at the cap decodes"
        );
        let e = decode_as(&small, ImageFormat::Png, 1199).unwrap_err();
        assert!(
            matches!(
                e,
                Error::ImageTooLarge {
                    width: 40,
                    height: 30,
                    max: 1199,
                    ..
                }
            ),
            "{e}"
        );
        assert!(
            e.to_string().contains("40 x 30 = 1200 pixels")
                && e.to_string().contains("max_image_pixels"),
            "{e}"
        );
        let mut jpeg = Vec::new();
        RgbImage::new(64, 64)
            .write_to(&mut Cursor::new(&mut jpeg), ImageFormat::Jpeg)
            .unwrap();
        assert!(matches!(
            check_size(&jpeg, ImageFormat::Jpeg, 4095),
            Err(Error::ImageTooLarge { format: "JPEG", .. })
        ));
        assert!(
            matches!(
                check_size(&small[..20], ImageFormat::Png, 1200),
                Err(Error::Image(_))
            ),
            "a cut header is a bad image"
        );
    }
}
