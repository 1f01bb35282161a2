//! Scene video through FFmpeg (`ffmpeg-next` over the system's libavformat / libavcodec /
//! libswscale; the `video` feature): [`VideoReader`] decodes a file's first video stream into RGB
//! frames with their presentation times, for the codecs and containers the built-in
//! [`crate::h264`] reader does not take; [`VideoWriter`] encodes RGB frames into an MP4 (MPEG-4
//! part 2 or H.264), written under a temporary name and renamed into place only when finished.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Once;

use ff::format::Pixel;
use ff::software::scaling;
use ffmpeg_next as ff;
use image::RgbImage;

use crate::decoded::DecodedFrame;
use crate::error::{Error, Result};

/// Initialise FFmpeg once, quietly: errors come back as values, a library never prints.
fn init() {
    static INIT: Once = Once::new();
    INIT.call_once(|| {
        let _ = ff::init();
        ff::util::log::set_level(ff::util::log::Level::Fatal);
    });
}

/// The demuxers a scene video may be read with: MP4 / QuickTime (Tobii, Pupil Labs, and what
/// [`VideoWriter`] writes) and Matroska / WebM. FFmpeg would otherwise run whichever of its
/// hundreds of demuxers claims the bytes, playlists and `concat` lists that open other files
/// among them.
pub const DEMUXERS: &str = "mov,mp4,m4a,3gp,3g2,mj2,matroska,webm";

/// Open `path` with only [`DEMUXERS`] allowed and only local files (FFmpeg's own
/// `format_whitelist` and `protocol_whitelist`, checked before a demuxer reads the header).
fn open_scene_container(path: &Path) -> Result<ff::format::context::Input> {
    let mut options = ff::Dictionary::new();
    options.set("format_whitelist", DEMUXERS);
    options.set("protocol_whitelist", "file");
    let input = ff::format::input_with_dictionary(path, options).map_err(video_err(
        path,
        "cannot open as a scene video (an MP4, MOV, MKV or WebM file)",
    ))?;
    let name = input.format().name().to_string();
    // FFmpeg enforces the list; the check makes the rule visible here too.
    if !name.split(',').all(|n| DEMUXERS.split(',').any(|d| d == n)) {
        return Err(Error::Video {
            path: path.to_path_buf(),
            message: format!("container `{name}` is not a scene video format"),
        });
    }
    Ok(input)
}

fn video_err(path: &Path, what: &str) -> impl FnOnce(ff::Error) -> Error + use<> {
    let (path, what) = (path.to_path_buf(), what.to_string());
    move |e| Error::Video {
        path,
        message: format!("{what}: {e}"),
    }
}

/// Frames of a video file in presentation order.
pub struct VideoReader {
    path: PathBuf,
    input: ff::format::context::Input,
    stream: usize,
    decoder: ff::decoder::Video,
    time_base: f64,
    frame_period: f64,
    scaler: Option<(scaling::Context, (Pixel, u32, u32))>,
    decoded: u64,
    draining: bool,
    done: bool,
    queue: VecDeque<DecodedFrame>,
}

impl VideoReader {
    /// Open `path` and its best video stream.
    pub fn open(path: &Path) -> Result<Self> {
        init();
        if let Err(e) = std::fs::metadata(path) {
            return Err(Error::Io {
                path: path.to_path_buf(),
                source: e,
            });
        }
        let input = open_scene_container(path)?;
        let stream = input
            .streams()
            .best(ff::media::Type::Video)
            .ok_or_else(|| Error::Video {
                path: path.to_path_buf(),
                message: "has no video stream".into(),
            })?;
        let index = stream.index();
        let time_base = f64::from(stream.time_base());
        let rate = f64::from(stream.avg_frame_rate());
        let frame_period = if rate.is_finite() && rate > 0.0 {
            1.0 / rate
        } else {
            0.04
        };
        let context = ff::codec::context::Context::from_parameters(stream.parameters())
            .map_err(video_err(path, "codec parameters"))?;
        let decoder = context
            .decoder()
            .video()
            .map_err(video_err(path, "no decoder for its codec"))?;
        Ok(Self {
            path: path.to_path_buf(),
            input,
            stream: index,
            decoder,
            time_base,
            frame_period,
            scaler: None,
            decoded: 0,
            draining: false,
            done: false,
            queue: VecDeque::new(),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Convert a decoded frame to RGB, (re)building the scaler when format or size change.
    fn rgb_of(&mut self, frame: &ff::frame::Video) -> Result<RgbImage> {
        let key = (frame.format(), frame.width(), frame.height());
        if self.scaler.as_ref().is_none_or(|(_, k)| *k != key) {
            let s = scaling::Context::get(
                key.0,
                key.1,
                key.2,
                Pixel::RGB24,
                key.1,
                key.2,
                scaling::Flags::BILINEAR,
            )
            .map_err(video_err(&self.path, "pixel format conversion"))?;
            self.scaler = Some((s, key));
        }
        let (scaler, _) = self.scaler.as_mut().expect("scaler just built");
        let mut rgb = ff::frame::Video::empty();
        scaler
            .run(frame, &mut rgb)
            .map_err(video_err(&self.path, "pixel format conversion"))?;
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let stride = rgb.stride(0);
        let data = rgb.data(0);
        let mut out = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            out.extend_from_slice(&data[y * stride..y * stride + w * 3]);
        }
        Ok(RgbImage::from_raw(w as u32, h as u32, out).expect("sized for the frame"))
    }

    /// Decode until one frame is ready or the stream ends.
    fn step(&mut self) -> Result<Option<DecodedFrame>> {
        loop {
            let mut frame = ff::frame::Video::empty();
            match self.decoder.receive_frame(&mut frame) {
                Ok(()) => {
                    let t_s = match frame.timestamp() {
                        Some(ts) => ts as f64 * self.time_base,
                        // No timestamps at all: the nominal rate from the first frame.
                        None => self.decoded as f64 * self.frame_period,
                    };
                    self.decoded += 1;
                    let image = self.rgb_of(&frame)?;
                    return Ok(Some(DecodedFrame { t_s, image }));
                }
                Err(ff::Error::Eof) => return Ok(None),
                Err(ff::Error::Other { errno }) if errno == ff::util::error::EAGAIN => {
                    if self.draining {
                        return Ok(None);
                    }
                }
                Err(e) => {
                    return Err(video_err(
                        &self.path,
                        &format!("decoding after frame {}", self.decoded),
                    )(e));
                }
            }
            let mut packet = ff::Packet::empty();
            match packet.read(&mut self.input) {
                Ok(()) => {
                    if packet.stream() == self.stream {
                        self.decoder.send_packet(&packet).map_err(video_err(
                            &self.path,
                            &format!("decoding after frame {}", self.decoded),
                        ))?;
                    }
                }
                Err(ff::Error::Eof) => {
                    self.decoder
                        .send_eof()
                        .map_err(video_err(&self.path, "flushing the decoder"))?;
                    self.draining = true;
                }
                Err(e) => {
                    return Err(video_err(
                        &self.path,
                        &format!("reading after frame {}", self.decoded),
                    )(e));
                }
            }
        }
    }
}

impl Iterator for VideoReader {
    type Item = Result<DecodedFrame>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Some(f) = self.queue.pop_front() {
            return Some(Ok(f));
        }
        if self.done {
            return None;
        }
        match self.step() {
            Ok(Some(f)) => Some(Ok(f)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                // One error, then the end: a broken stream is not retried forever.
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

/// The encoders [`VideoWriter`] offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoCodec {
    /// MPEG-4 part 2 (FFmpeg's own encoder, always built in).
    Mpeg4,
    /// H.264 through libx264 (what Tobii Glasses 3 and Pupil cameras record).
    H264,
}

/// An MP4 being written; [`VideoWriter::finish`] completes it and moves it into place.
pub struct VideoWriter {
    dest: PathBuf,
    tmp: PathBuf,
    output: ff::format::context::Output,
    encoder: ff::encoder::Video,
    scaler: scaling::Context,
    stream: usize,
    encoder_tb: ff::Rational,
    stream_tb: ff::Rational,
    size: (u32, u32),
    last_pts: Option<i64>,
    finished: bool,
}

/// Encoder time base: milliseconds, so frames keep their own (possibly uneven) times.
const TIME_BASE: ff::Rational = ff::Rational(1, 1000);

impl VideoWriter {
    /// Start an MP4 of `width` x `height` RGB frames (odd sizes are scaled to the even size
    /// 4:2:0 needs) at a nominal `fps`.
    pub fn create(
        dest: &Path,
        width: u32,
        height: u32,
        fps: f64,
        codec: VideoCodec,
    ) -> Result<Self> {
        init();
        let err = |m: String| Error::Video {
            path: dest.to_path_buf(),
            message: m,
        };
        if width < 2 || height < 2 || !(fps.is_finite() && fps > 0.0) {
            return Err(err(format!(
                "cannot encode {width}x{height} frames at {fps} fps"
            )));
        }
        let tmp = crate::partial::partial_path(dest)?;
        let found = match codec {
            VideoCodec::Mpeg4 => ff::encoder::find(ff::codec::Id::MPEG4),
            VideoCodec::H264 => ff::encoder::find_by_name("libx264")
                .or_else(|| ff::encoder::find(ff::codec::Id::H264)),
        };
        let found = found.ok_or_else(|| err(format!("this FFmpeg has no {codec:?} encoder")))?;
        let mut output =
            ff::format::output_as(&tmp, "mp4").map_err(video_err(dest, "cannot create"))?;
        let global_header = output
            .format()
            .flags()
            .contains(ff::format::Flags::GLOBAL_HEADER);
        let (w, h) = (width & !1, height & !1);
        let mut enc = ff::codec::context::Context::new_with_codec(found)
            .encoder()
            .video()
            .map_err(video_err(dest, "encoder"))?;
        enc.set_width(w);
        enc.set_height(h);
        enc.set_format(Pixel::YUV420P);
        enc.set_time_base(TIME_BASE);
        let rate = ff::Rational((fps * 1000.0).round() as i32, 1000).reduce();
        enc.set_frame_rate(Some(rate));
        // About 0.25 bit per pixel and frame: clean enough to detect on, small enough to keep.
        enc.set_bit_rate(((w as f64 * h as f64 * fps) / 4.0).max(64_000.0) as usize);
        if global_header {
            enc.set_flags(ff::codec::Flags::GLOBAL_HEADER);
        }
        let mut options = ff::Dictionary::new();
        if codec == VideoCodec::H264 {
            options.set("preset", "veryfast");
        }
        let encoder = enc
            .open_with(options)
            .map_err(video_err(dest, "opening the encoder"))?;
        let stream = {
            let mut ost = output
                .add_stream(found)
                .map_err(video_err(dest, "adding the stream"))?;
            ost.set_parameters(&encoder);
            ost.set_time_base(TIME_BASE);
            ost.set_avg_frame_rate(rate);
            ost.index()
        };
        output
            .write_header()
            .map_err(video_err(dest, "writing the header"))?;
        let stream_tb = output
            .stream(stream)
            .expect("stream just added")
            .time_base();
        let scaler = scaling::Context::get(
            Pixel::RGB24,
            width,
            height,
            Pixel::YUV420P,
            w,
            h,
            scaling::Flags::BILINEAR,
        )
        .map_err(video_err(dest, "pixel format conversion"))?;
        Ok(Self {
            dest: dest.to_path_buf(),
            tmp,
            output,
            encoder,
            scaler,
            stream,
            encoder_tb: TIME_BASE,
            stream_tb,
            size: (width, height),
            last_pts: None,
            finished: false,
        })
    }

    /// Append a frame shown at `t_s` seconds (times must increase by at least 1 ms).
    pub fn write(&mut self, image: &RgbImage, t_s: f64) -> Result<()> {
        if image.dimensions() != self.size {
            return Err(Error::Video {
                path: self.dest.clone(),
                message: format!(
                    "frame of {:?} in a video of {:?}",
                    image.dimensions(),
                    self.size
                ),
            });
        }
        let pts = (t_s * 1000.0).round() as i64;
        let pts = match self.last_pts {
            Some(last) if pts <= last => last + 1,
            _ => pts,
        };
        self.last_pts = Some(pts);
        let (w, h) = self.size;
        let mut rgb = ff::frame::Video::new(Pixel::RGB24, w, h);
        let stride = rgb.stride(0);
        let row = w as usize * 3;
        let data = rgb.data_mut(0);
        for (y, src) in image.as_raw().chunks_exact(row).enumerate() {
            data[y * stride..y * stride + row].copy_from_slice(src);
        }
        let mut yuv = ff::frame::Video::empty();
        self.scaler
            .run(&rgb, &mut yuv)
            .map_err(video_err(&self.dest, "pixel format conversion"))?;
        yuv.set_pts(Some(pts));
        self.encoder
            .send_frame(&yuv)
            .map_err(video_err(&self.dest, "encoding"))?;
        self.drain()
    }

    fn drain(&mut self) -> Result<()> {
        let mut packet = ff::Packet::empty();
        while self.encoder.receive_packet(&mut packet).is_ok() {
            packet.set_stream(self.stream);
            packet.rescale_ts(self.encoder_tb, self.stream_tb);
            packet
                .write_interleaved(&mut self.output)
                .map_err(video_err(&self.dest, "writing"))?;
        }
        Ok(())
    }

    /// Flush the encoder, write the MP4 index and move the file into place.
    pub fn finish(mut self) -> Result<()> {
        self.encoder
            .send_eof()
            .map_err(video_err(&self.dest, "flushing the encoder"))?;
        self.drain()?;
        self.output
            .write_trailer()
            .map_err(video_err(&self.dest, "writing the index"))?;
        crate::partial::commit(&self.tmp, &self.dest)?;
        self.finished = true;
        Ok(())
    }
}

impl Drop for VideoWriter {
    /// An unfinished video leaves nothing behind.
    fn drop(&mut self) {
        if !self.finished {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(i: u32, w: u32, h: u32) -> RgbImage {
        // A bright square moving right on a dark background: decodable colours at known places.
        RgbImage::from_fn(w, h, |x, y| {
            let inside = (8 + 2 * i..40 + 2 * i).contains(&x) && (20..60).contains(&y);
            if inside {
                image::Rgb([230, 40, 40])
            } else {
                image::Rgb([20, 30, 40])
            }
        })
    }

    #[test]
    fn encoded_frames_decode_with_their_times_and_content() {
        let dir = tempfile::tempdir().unwrap();
        for codec in [VideoCodec::Mpeg4, VideoCodec::H264] {
            let path = dir.path().join(format!("{codec:?}.mp4"));
            let mut w = VideoWriter::create(&path, 160, 120, 25.0, codec).unwrap();
            for i in 0..12 {
                w.write(&pattern(i, 160, 120), i as f64 * 0.04).unwrap();
            }
            w.finish().unwrap();
            let frames: Vec<DecodedFrame> = VideoReader::open(&path)
                .unwrap()
                .map(Result::unwrap)
                .collect();
            assert_eq!(frames.len(), 12, "{codec:?}");
            for (i, f) in frames.iter().enumerate() {
                assert!(
                    (f.t_s - i as f64 * 0.04).abs() < 1e-3,
                    "{codec:?} frame {i} at {}",
                    f.t_s
                );
                assert_eq!(f.image.dimensions(), (160, 120));
                let inside = f.image.get_pixel(24 + 2 * i as u32, 40);
                let outside = f.image.get_pixel(150, 110);
                assert!(
                    inside[0] > 150 && outside[0] < 80,
                    "{codec:?} frame {i}: {inside:?} {outside:?}"
                );
            }
        }
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 2, "no temporary files left: {names:?}");
    }

    #[test]
    fn an_unfinished_video_leaves_nothing_and_a_non_video_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mp4");
        {
            let mut w = VideoWriter::create(&path, 64, 48, 25.0, VideoCodec::Mpeg4).unwrap();
            w.write(&pattern(0, 64, 48), 0.0).unwrap();
        }
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        std::fs::write(&path, b"not a video at all").unwrap();
        let err = VideoReader::open(&path).err().unwrap().to_string();
        assert!(err.contains("a.mp4: cannot open as a scene video"), "{err}");
    }

    #[test]
    fn containers_outside_the_allow_list_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        // A 2x2 YUV4MPEG stream, which FFmpeg's y4m demuxer reads whatever the file is called,
        // and a concat list that names a file elsewhere.
        let y4m = dir.path().join("scene.mp4");
        let mut bytes = b"YUV4MPEG2 W2 H2 F25:1 Ip A1:1 C420jpeg\nFRAME\n".to_vec();
        bytes.extend_from_slice(&[128; 6]);
        std::fs::write(&y4m, &bytes).unwrap();
        init();
        assert_eq!(
            ff::format::input(&y4m).unwrap().format().name(),
            "yuv4mpegpipe",
            "FFmpeg alone opens it"
        );
        let concat = dir.path().join("world.mp4");
        std::fs::write(
            &concat,
            format!("ffconcat version 1.0\nfile '{}'\n", y4m.display()),
        )
        .unwrap();
        for path in [&y4m, &concat] {
            let err = VideoReader::open(path).err().expect("refused").to_string();
            assert!(
                err.starts_with(&format!("{}: cannot open as a scene video", path.display())),
                "{err}"
            );
        }
    }
}
