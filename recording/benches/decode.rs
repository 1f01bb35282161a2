//! Scene-video decoding speed: a 1080p, 25 fps, 10 s H.264 clip (x264's defaults, High profile
//! with B-frames, as the FFmpeg command line writes it; the bundled encoder's 720p baseline clip
//! where no `ffmpeg` is installed) decoded to RGB by the built-in reader, and by FFmpeg in a
//! build with `--features video`, alternating, medians of the repeats.
//!
//! `cargo bench -p gazegate-recording --bench decode [--features video] -- [REPEATS]`

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use gazegate_recording::video::{Decoder, H264Writer, VideoReader};

fn clip(dir: &Path) -> (std::path::PathBuf, &'static str) {
    let path = dir.join("clip.mp4");
    let made = Command::new("ffmpeg")
        .args(["-y", "-loglevel", "error", "-f", "lavfi", "-i"])
        .arg("testsrc2=size=1920x1080:rate=25:duration=10")
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p"])
        .arg(&path)
        .status()
        .is_ok_and(|s| s.success());
    if made {
        return (path, "1920x1080 x264 High (FFmpeg CLI), 250 frames");
    }
    let mut w = H264Writer::create(&path, 1280, 720, 25.0).unwrap();
    for i in 0..250u32 {
        let img = image::RgbImage::from_fn(1280, 720, |x, y| {
            image::Rgb([(x + 4 * i) as u8, (y + 2 * i) as u8, ((x ^ y) + i) as u8])
        });
        w.write(&img, f64::from(i) / 25.0).unwrap();
    }
    w.finish().unwrap();
    (path, "1280x720 bundled encoder baseline, 250 frames")
}

/// Frames per second decoding `path` with whichever reader `open` gives.
fn decode(open: impl Fn() -> VideoReader) -> (Decoder, f64) {
    let reader = open();
    let decoder = reader.decoder();
    let started = Instant::now();
    let n = reader
        .inspect(|f| assert!(f.is_ok(), "{:?}", f.as_ref().err()))
        .count();
    (decoder, n as f64 / started.elapsed().as_secs_f64())
}

/// Frames per second through FFmpeg, in a build that has it.
#[cfg(feature = "video")]
fn ffmpeg_fps(path: &Path) -> Option<f64> {
    Some(decode(|| gazegate_recording::video::ffmpeg_reader(path).unwrap()).1)
}

#[cfg(not(feature = "video"))]
fn ffmpeg_fps(_: &Path) -> Option<f64> {
    None
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let repeats: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(3);
    let dir = tempfile::tempdir().unwrap();
    let (path, what) = clip(dir.path());
    println!("{what}; {repeats} repeats, alternating");
    let mut builtin = Vec::new();
    let mut ffmpeg: Vec<f64> = Vec::new();
    for r in 0..repeats {
        let first_builtin = r % 2 == 0;
        for turn in 0..2 {
            if (turn == 0) == first_builtin {
                builtin.push(decode(|| VideoReader::open(&path).unwrap()).1);
            } else if let Some(fps) = ffmpeg_fps(&path) {
                ffmpeg.push(fps);
            }
        }
    }
    let b = median(builtin.clone());
    println!("built-in (OpenH264): median {b:.1} frames/s, each {builtin:.1?}");
    if !ffmpeg.is_empty() {
        let f = median(ffmpeg.clone());
        println!("FFmpeg:              median {f:.1} frames/s, each {ffmpeg:.1?}");
    }
}
