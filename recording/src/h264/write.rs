//! [`H264Writer`]: RGB frames encoded by OpenH264 (constrained baseline) into an MP4 muxed by the
//! `mp4` crate, written under a temporary name and renamed into place only when finished. Every
//! build has it: test recordings in the layout of the glasses, and annotated videos, need no
//! FFmpeg.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use image::RgbImage;
use openh264::encoder::{Encoder, EncoderConfig, FrameRate, FrameType, QpRange, RateControlMode};
use openh264::formats::{RgbSliceU8, YUVBuffer};

use super::avc;
use crate::error::{Error, Result};

/// Track time base: milliseconds, so frames keep their own (possibly uneven) times.
const TIMESCALE: u32 = 1000;

/// The quantiser of every frame (0 lossless ... 51 coarsest; x264's default CRF is about 23).
const QP: u8 = 24;

/// An MP4 being written; [`H264Writer::finish`] completes it and moves it into place.
pub struct H264Writer {
    dest: PathBuf,
    tmp: PathBuf,
    /// The muxer, until [`H264Writer::finish`] takes it to close the file.
    muxer: Option<mp4::Mp4Writer<BufWriter<File>>>,
    encoder: Encoder,
    /// The frame size given, and the even size encoded (4:2:0 needs even sides).
    size: (u32, u32),
    coded: (u32, u32),
    period_ms: u32,
    track_added: bool,
    /// The last frame, held until the next one gives its duration.
    pending: Option<(u64, bool, Vec<u8>)>,
    finished: bool,
}

impl H264Writer {
    /// Start an MP4 of `width` x `height` RGB frames at a nominal `fps` (an odd side loses its
    /// last row or column).
    pub fn create(dest: &Path, width: u32, height: u32, fps: f64) -> Result<Self> {
        let err = |m: String| Error::Video {
            path: dest.to_path_buf(),
            message: m,
        };
        let coded = (width & !1, height & !1);
        if coded.0 < 16 || coded.1 < 16 || !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
            return Err(err(format!(
                "cannot encode {width}x{height} frames at {fps} fps"
            )));
        }
        let tmp = crate::partial::partial_path(dest)?;
        let file = File::create(&tmp).map_err(crate::error::io(&tmp))?;
        let brand = |s: &str| s.parse().expect("a four-character code");
        let config = mp4::Mp4Config {
            major_brand: brand("isom"),
            minor_version: 512,
            compatible_brands: ["isom", "iso2", "avc1", "mp41"].map(brand).to_vec(),
            timescale: TIMESCALE,
        };
        let muxer = mp4::Mp4Writer::write_start(BufWriter::new(file), &config)
            .map_err(|e| err(format!("starting the MP4: {e}")))?;
        // A constant quantiser, no rate control (which needs frame skipping, and a skipped
        // frame would leave a gap in the recording's times): QP 24 keeps edges and colours
        // clean enough to detect on at a fraction of a JPEG sequence's size.
        let config = EncoderConfig::new()
            .rate_control_mode(RateControlMode::Off)
            .qp(QpRange::new(QP, QP))
            .max_frame_rate(FrameRate::from_hz(fps as f32))
            .skip_frames(false);
        let encoder = Encoder::with_api_config(openh264::OpenH264API::from_source(), config)
            .map_err(|e| err(format!("starting the H.264 encoder: {e}")))?;
        Ok(Self {
            dest: dest.to_path_buf(),
            tmp,
            muxer: Some(muxer),
            encoder,
            size: (width, height),
            coded,
            period_ms: (1000.0 / fps).round().max(1.0) as u32,
            track_added: false,
            pending: None,
            finished: false,
        })
    }

    fn muxer_mut(&mut self) -> &mut mp4::Mp4Writer<BufWriter<File>> {
        self.muxer.as_mut().expect("open until finished")
    }

    fn err(&self, message: String) -> Error {
        Error::Video {
            path: self.dest.clone(),
            message,
        }
    }

    /// Append a frame shown at `t_s` seconds (times must increase by at least 1 ms).
    pub fn write(&mut self, image: &RgbImage, t_s: f64) -> Result<()> {
        if image.dimensions() != self.size {
            return Err(self.err(format!(
                "frame of {:?} in a video of {:?}",
                image.dimensions(),
                self.size
            )));
        }
        let ms = (t_s.max(0.0) * 1000.0).round() as u64;
        let ms = match &self.pending {
            Some((last, ..)) if ms <= *last => last + 1,
            _ => ms,
        };
        let (w, h) = (self.coded.0 as usize, self.coded.1 as usize);
        let cropped: Vec<u8> = if self.coded == self.size {
            image.as_raw().clone()
        } else {
            image
                .as_raw()
                .chunks_exact(self.size.0 as usize * 3)
                .take(h)
                .flat_map(|row| &row[..w * 3])
                .copied()
                .collect()
        };
        let yuv = YUVBuffer::from_rgb8_source(RgbSliceU8::new(&cropped, (w, h)));
        let stream = self
            .encoder
            .encode_at(&yuv, openh264::Timestamp::from_millis(ms))
            .map_err(|e| Error::Video {
                path: self.dest.clone(),
                message: format!("encoding the frame at {t_s} s: {e}"),
            })?;
        let sync = matches!(stream.frame_type(), FrameType::IDR | FrameType::I);
        let (sample, sps, pps) = avc::annex_b_to_avcc(&stream.to_vec());
        if !self.track_added {
            self.add_track(sps, pps)?;
        }
        self.push_sample(ms, sync, sample)
    }

    /// The video track, once the first frame has given its parameter sets.
    fn add_track(&mut self, sps: Vec<Vec<u8>>, pps: Vec<Vec<u8>>) -> Result<()> {
        let (Some(sps), Some(pps)) = (sps.into_iter().next(), pps.into_iter().next()) else {
            return Err(self.err("the encoder's first frame has no parameter sets".into()));
        };
        let avc = mp4::AvcConfig {
            width: self.coded.0 as u16,
            height: self.coded.1 as u16,
            seq_param_set: sps,
            pic_param_set: pps,
        };
        let track = mp4::TrackConfig {
            track_type: mp4::TrackType::Video,
            timescale: TIMESCALE,
            language: "und".into(),
            media_conf: mp4::MediaConfig::AvcConfig(avc),
        };
        self.muxer_mut()
            .add_track(&track)
            .map_err(|e| self.err(format!("adding the video track: {e}")))?;
        self.track_added = true;
        Ok(())
    }

    /// Write the held frame (its duration now known) and hold this one.
    fn push_sample(&mut self, ms: u64, sync: bool, bytes: Vec<u8>) -> Result<()> {
        if let Some((start, is_sync, bytes)) = self.pending.take() {
            let duration = u32::try_from(ms - start).unwrap_or(u32::MAX);
            self.mux(start, duration, is_sync, bytes)?;
        }
        self.pending = Some((ms, sync, bytes));
        Ok(())
    }

    fn mux(&mut self, start: u64, duration: u32, is_sync: bool, bytes: Vec<u8>) -> Result<()> {
        let sample = mp4::Mp4Sample {
            start_time: start,
            duration,
            rendering_offset: 0,
            is_sync,
            bytes: bytes::Bytes::from(bytes),
        };
        self.muxer_mut()
            .write_sample(1, &sample)
            .map_err(|e| self.err(format!("writing the frame at {start} ms: {e}")))
    }

    /// Write the last frame and the MP4 index, and move the file into place.
    pub fn finish(mut self) -> Result<()> {
        if let Some((start, is_sync, bytes)) = self.pending.take() {
            self.mux(start, self.period_ms, is_sync, bytes)?;
        }
        if !self.track_added {
            return Err(self.err("no frames written".into()));
        }
        let mut muxer = self.muxer.take().expect("open until finished");
        muxer
            .write_end()
            .map_err(|e| self.err(format!("writing the index: {e}")))?;
        let tmp = &self.tmp;
        // Flushed and closed before the rename.
        drop(
            muxer
                .into_writer()
                .into_inner()
                .map_err(|e| crate::error::io(tmp)(e.into_error()))?,
        );
        crate::partial::commit(tmp, &self.dest)?;
        self.finished = true;
        Ok(())
    }
}

impl Drop for H264Writer {
    /// An unfinished video leaves nothing behind.
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}
