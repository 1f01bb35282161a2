//! A frame as a video decoder hands it out, whichever decoder it is.

use image::RgbImage;

/// One decoded frame.
#[derive(Debug, Clone)]
pub struct DecodedFrame {
    /// Presentation time in seconds (the stream's clock; Tobii's scene clock).
    pub t_s: f64,
    /// The pixels.
    pub image: RgbImage,
}
