//! [`H264Reader`]: the frames of an MP4 / MOV file's H.264 video track, demuxed by `re_mp4`
//! (sample table only; the samples are read one at a time) and decoded by OpenH264, with their
//! presentation times.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use image::RgbImage;
use openh264::decoder::{Decoder, DecoderConfig, Flush};
use openh264::formats::YUVSource;

use super::avc;
use crate::decoded::DecodedFrame;
use crate::error::{Error, Result};

/// The largest sample read (a 4K intra frame is a few MB): a sample table naming more is not
/// a scene video.
const MAX_SAMPLE_BYTES: u64 = 64 << 20;

/// Why the built-in reader does not take a file, in words that name what it is instead.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unsupported(pub String);

/// The H.264 track of an MP4 file, decoded frame by frame.
pub struct H264Reader {
    path: PathBuf,
    file: BufReader<File>,
    file_len: u64,
    /// Samples in decode order: byte range and sync flag.
    samples: Vec<re_mp4::Sample>,
    /// Presentation times, seconds, ascending: the k-th frame out of the decoder is shown at
    /// `times[k]` (the decoder hands frames out in presentation order).
    times: Vec<f64>,
    length_size: usize,
    parameter_sets: Vec<u8>,
    decoder: Decoder,
    next_sample: usize,
    emitted: usize,
    ready: VecDeque<DecodedFrame>,
    flushed: bool,
    failed: bool,
    buffer: Vec<u8>,
    annex_b: Vec<u8>,
}

impl H264Reader {
    /// Open `path`: `Ok(Err(Unsupported))` when it is no MP4 / MOV file or has no H.264 video
    /// track (another reader may take it), `Err` when it is one but cannot be read.
    pub fn open(path: &Path) -> Result<std::result::Result<Self, Unsupported>> {
        let io = crate::error::io(path);
        let file = File::open(path).map_err(io)?;
        let file_len = file.metadata().map_err(crate::error::io(path))?.len();
        let mut file = BufReader::new(file);
        if !starts_like_mp4(&mut file).map_err(crate::error::io(path))? {
            return Ok(Err(Unsupported(
                "not an MP4 / MOV file (no `ftyp` box at its start)".into(),
            )));
        }
        let mp4 = parse(&mut file, file_len).map_err(|m| invalid(path, &m))?;
        let Some((track, avc1)) = h264_track(&mp4) else {
            return Ok(Err(Unsupported(describe_video(&mp4))));
        };
        let config = &avc1.avcc.contents;
        let mut parameter_sets = Vec::new();
        for nal in config
            .sequence_parameter_sets
            .iter()
            .chain(&config.picture_parameter_sets)
        {
            avc::push_annex_b(&mut parameter_sets, &nal.bytes);
        }
        // Times from the first shown frame (as players and FFmpeg's edit lists show them; a
        // fragmented file's B-frame offsets are not shifted by the demuxer).
        let first = track.samples.iter().map(|s| s.composition_timestamp).min();
        let timescale = track.timescale.max(1) as f64;
        let mut times: Vec<f64> = track
            .samples
            .iter()
            .map(|s| (s.composition_timestamp - first.unwrap_or(0)) as f64 / timescale)
            .collect();
        times.sort_by(f64::total_cmp);
        let decoder = Decoder::with_api_config(
            openh264::OpenH264API::from_source(),
            DecoderConfig::new().flush_after_decode(Flush::NoFlush),
        )
        .map_err(|e| invalid(path, &format!("starting the H.264 decoder: {e}")))?;
        Ok(Ok(Self {
            path: path.to_path_buf(),
            file,
            file_len,
            samples: track.samples.clone(),
            times,
            length_size: usize::from(config.length_size_minus_one) + 1,
            parameter_sets,
            decoder,
            next_sample: 0,
            emitted: 0,
            ready: VecDeque::new(),
            flushed: false,
            failed: false,
            buffer: Vec::new(),
            annex_b: Vec::new(),
        }))
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames in the track (its sample count).
    pub fn frame_count(&self) -> usize {
        self.samples.len()
    }

    /// Read sample `i` and hand it to the decoder (parameter sets in front of each sync
    /// sample, so decoding can start at any of them); queues what comes out.
    fn decode_sample(&mut self, i: usize) -> Result<()> {
        let sample = self.samples[i];
        let end = sample.offset.checked_add(sample.size);
        if sample.size > MAX_SAMPLE_BYTES || end.is_none_or(|e| e > self.file_len) {
            return Err(invalid(
                &self.path,
                &format!(
                    "frame {i}: its {} bytes at offset {} lie outside the file's {} bytes (a truncated recording?)",
                    sample.size, sample.offset, self.file_len
                ),
            ));
        }
        self.buffer.resize(sample.size as usize, 0);
        self.file
            .seek(SeekFrom::Start(sample.offset))
            .and_then(|_| self.file.read_exact(&mut self.buffer))
            .map_err(crate::error::io(&self.path))?;
        self.annex_b.clear();
        if i == 0 || sample.is_sync {
            self.annex_b.extend_from_slice(&self.parameter_sets);
        }
        avc::avcc_to_annex_b(&self.buffer, self.length_size, &mut self.annex_b)
            .map_err(|m| invalid(&self.path, &format!("frame {i}: {m}")))?;
        let decoded = self
            .decoder
            .decode(&self.annex_b)
            .map_err(|e| invalid(&self.path, &format!("decoding frame {i}: {e}")))?;
        if let Some(yuv) = decoded {
            let image = rgb_of(&yuv);
            self.queue(image)?;
        }
        Ok(())
    }

    /// The frames the decoder still holds back (reordering) once every sample is in.
    fn flush(&mut self) -> Result<()> {
        let images: Vec<RgbImage> = self
            .decoder
            .flush_remaining()
            .map_err(|e| invalid(&self.path, &format!("flushing the decoder: {e}")))?
            .iter()
            .map(rgb_of)
            .collect();
        for image in images {
            self.queue(image)?;
        }
        Ok(())
    }

    fn queue(&mut self, image: RgbImage) -> Result<()> {
        let Some(&t_s) = self.times.get(self.emitted) else {
            return Err(invalid(
                &self.path,
                &format!(
                    "the decoder gave more frames than the track's {}",
                    self.times.len()
                ),
            ));
        };
        self.emitted += 1;
        self.ready.push_back(DecodedFrame { t_s, image });
        Ok(())
    }

    fn step(&mut self) -> Result<()> {
        if self.next_sample < self.samples.len() {
            let i = self.next_sample;
            self.next_sample += 1;
            self.decode_sample(i)
        } else {
            self.flushed = true;
            self.flush()
        }
    }
}

impl Iterator for H264Reader {
    type Item = Result<DecodedFrame>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(frame) = self.ready.pop_front() {
                return Some(Ok(frame));
            }
            if self.flushed || self.failed {
                return None;
            }
            if let Err(e) = self.step() {
                // One error, then the end: a broken stream is not retried forever.
                self.failed = true;
                return Some(Err(e));
            }
        }
    }
}

fn invalid(path: &Path, message: &str) -> Error {
    Error::Video {
        path: path.to_path_buf(),
        message: message.to_string(),
    }
}

/// The first H.264 video track and its sample entry.
fn h264_track(mp4: &re_mp4::Mp4) -> Option<(&re_mp4::Track, &re_mp4::Avc1Box)> {
    mp4.tracks()
        .values()
        .find_map(|t| match &t.trak(mp4).mdia.minf.stbl.stsd.contents {
            re_mp4::StsdBoxContent::Avc1(avc1) => Some((t, avc1)),
            _ => None,
        })
}

/// What a file without an H.264 track holds instead: its video tracks' sample entries.
fn describe_video(mp4: &re_mp4::Mp4) -> String {
    let entries: Vec<String> = mp4
        .moov
        .traks
        .iter()
        .filter(|t| t.mdia.hdlr.handler_type.to_string() == "vide")
        .map(|t| match &t.mdia.minf.stbl.stsd.contents {
            re_mp4::StsdBoxContent::Unknown(fourcc) => fourcc.to_string(),
            other => other.codec_string().unwrap_or_else(|| "unknown".into()),
        })
        .collect();
    if entries.is_empty() {
        "has no video track".into()
    } else {
        format!("its video is `{}`, not H.264", entries.join("`, `"))
    }
}

/// Whether the file's first box is `ftyp` (MP4, MOV and 3GP all open with it).
fn starts_like_mp4(file: &mut BufReader<File>) -> std::io::Result<bool> {
    let mut head = [0u8; 8];
    let n = file.read(&mut head)?;
    file.seek(SeekFrom::Start(0))?;
    Ok(n == 8 && &head[4..8] == b"ftyp")
}

/// The box structure and sample tables. `re_mp4` validates table lengths against their boxes
/// but indexes some tables unchecked, so a malformed file can panic inside it: caught here and
/// reported as the malformed file it is.
fn parse(file: &mut BufReader<File>, len: u64) -> std::result::Result<re_mp4::Mp4, String> {
    let parsed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        re_mp4::Mp4::read(&mut *file, len)
    }));
    match parsed {
        Ok(Ok(mp4)) => Ok(mp4),
        Ok(Err(e)) => Err(format!("malformed MP4: {e}")),
        Err(_) => Err("malformed MP4: inconsistent sample tables".into()),
    }
}

fn rgb_of(yuv: &openh264::decoder::DecodedYUV<'_>) -> RgbImage {
    let (w, h) = yuv.dimensions();
    let mut rgb = vec![0u8; w * h * 3];
    yuv.write_rgb8(&mut rgb);
    RgbImage::from_raw(w as u32, h as u32, rgb).expect("sized for the frame")
}
