//! Frames as camera JPEGs: what the scene recordings hold, what replay sends for a video
//! frame and what annotated copies are written as.

/// JPEG with 4:2:0 chroma subsampling, as camera JPEGs are, at `quality`.
pub fn encode_jpeg(img: &image::RgbImage, quality: u8) -> std::result::Result<Vec<u8>, String> {
    let (w, h) = (u16::try_from(img.width()), u16::try_from(img.height()));
    let (Ok(w), Ok(h)) = (w, h) else {
        return Err(format!(
            "{}x{} is larger than JPEG allows (65535)",
            img.width(),
            img.height()
        ));
    };
    let mut out = Vec::with_capacity(img.as_raw().len() / 8);
    let mut encoder = jpeg_encoder::Encoder::new(&mut out, quality);
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::R_4_2_0);
    encoder
        .encode(img.as_raw(), w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| e.to_string())?;
    Ok(out)
}
