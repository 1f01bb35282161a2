//! Decoding frames without trusting them: the format from the first bytes, the declared size from
//! the header before any pixel is decoded (a 65 KB PNG can declare 23000 x 23000, 1.6 GB of RGB),
//! and `image::Limits` on the decoder itself as a second fence. A PNG is read by the png crate
//! with its ICC profile and text chunks skipped, never inflated: a 143 KB frame carrying a
//! 140 MiB iCCP chunk took some 350 ms to read, its header check on an async worker included.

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

/// A PNG reader that skips the chunks a frame does not need (ICC profile, text), so none of
/// them is inflated, and allocates at most what `limits` allows.
fn png_reader(bytes: &[u8], max_pixels: u64) -> Result<png::Reader<Cursor<&[u8]>>> {
    let budget = limits(max_pixels).max_alloc.unwrap_or(u64::MAX);
    let mut decoder = png::Decoder::new_with_limits(
        Cursor::new(bytes),
        png::Limits {
            bytes: usize::try_from(budget).unwrap_or(usize::MAX),
        },
    );
    decoder.set_ignore_iccp_chunk(true);
    decoder.set_ignore_text_chunk(true);
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    decoder
        .read_info()
        .map_err(|e| Error::Image(format!("the Png header cannot be read: {e}")))
}

/// A PNG decoded to RGB (alpha dropped, as `into_rgb8` does).
fn decode_png(bytes: &[u8], max_pixels: u64) -> Result<RgbImage> {
    let mut reader = png_reader(bytes, max_pixels)?;
    let cannot =
        |e: png::DecodingError| Error::Image(format!("the Png body cannot be decoded: {e}"));
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| Error::Image("the Png body is too large to decode".into()))?;
    let mut buf = vec![0; size];
    let frame = reader.next_frame(&mut buf).map_err(cannot)?;
    buf.truncate(frame.buffer_size());
    let channels = match frame.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => {
            return Err(Error::Image("the Png palette was not expanded".into()));
        }
    };
    let rgb: Vec<u8> = buf
        .chunks_exact(channels)
        .flat_map(|p| match channels {
            1 | 2 => [p[0], p[0], p[0]],
            _ => [p[0], p[1], p[2]],
        })
        .collect();
    RgbImage::from_raw(frame.width, frame.height, rgb)
        .ok_or_else(|| Error::Image("the Png body holds fewer pixels than its header".into()))
}

/// The size the header of a body of `format` declares, refused with [`Error::ImageTooLarge`]
/// above `max_pixels`. Reads the header only: cheap enough to run before the frame is queued.
pub(crate) fn check_size(bytes: &[u8], format: ImageFormat, max_pixels: u64) -> Result<(u32, u32)> {
    let (width, height) = if format == ImageFormat::Png {
        let reader = png_reader(bytes, max_pixels)?;
        let info = reader.info();
        (info.width, info.height)
    } else {
        reader(bytes, format, max_pixels)
            .into_dimensions()
            .map_err(|e| Error::Image(format!("the {format:?} header cannot be read: {e}")))?
    };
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
    if format == ImageFormat::Png {
        return decode_png(bytes, max_pixels);
    }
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
    fn icc_and_text_chunks_are_skipped_not_inflated_and_the_pixels_still_decode() {
        let max = crate::ServerConfig::default().max_image_pixels;
        let bomb = crate::attack::png_with_chunk(b"iCCP", 40);
        assert!(bomb.len() < 100 << 10, "{} bytes", bomb.len());
        // What the image crate's reader (png's defaults) did: inflate the whole profile.
        let mut plain = png::Decoder::new(Cursor::new(&bomb[..]));
        plain.set_transformations(png::Transformations::normalize_to_color8());
        let inflated = plain
            .read_info()
            .unwrap()
            .info()
            .icc_profile
            .as_ref()
            .map(|p| p.len());
        assert_eq!(inflated, Some(40 << 20));
        // The service's reader skips it, in the header check and the decode alike.
        assert!(png_reader(&bomb, max).unwrap().info().icc_profile.is_none());
        for kind in [b"iCCP", b"zTXt"] {
            let bomb = crate::attack::png_with_chunk(kind, 40);
            assert_eq!(check_size(&bomb, ImageFormat::Png, max).unwrap(), (64, 64));
            let rgb = decode_as(&bomb, ImageFormat::Png, max).unwrap();
            assert_eq!(rgb.get_pixel(5, 9), &image::Rgb([5, 9, 7]), "{kind:?}");
            let info = png_reader(&bomb, max).unwrap();
            assert!(info.info().compressed_latin1_text.is_empty(), "{kind:?}");
        }
        // Grey + alpha and RGBA frames come out as image's into_rgb8 gives them.
        let grey = image::GrayAlphaImage::from_fn(8, 8, |x, _| image::LumaA([x as u8 * 30, 9]));
        let rgba = image::RgbaImage::from_fn(8, 8, |x, y| image::Rgba([x as u8, y as u8, 3, 200]));
        for img in [
            image::DynamicImage::from(grey),
            image::DynamicImage::from(rgba),
        ] {
            let mut bytes = Vec::new();
            img.write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)
                .unwrap();
            assert_eq!(
                decode_as(&bytes, ImageFormat::Png, 64).unwrap(),
                img.to_rgb8()
            );
        }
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
