//! Scene video in every build: H.264 MP4 / MOV files written by the FFmpeg command line (the
//! committed fixtures, `tests/fixtures/make.sh`, and more made at test time where `ffmpeg` is
//! installed, as `scripts/test` does) and by the bundled encoder ([`H264Writer`]) decode with
//! the built-in reader, frame by frame, at their times and with their content.

use std::path::{Path, PathBuf};
use std::process::Command;

use gazegate_recording::video::{DecodedFrame, Decoder, H264Writer, VideoReader};
use image::{Rgb, RgbImage};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// Frame `i` of the fixtures: a red 32x40 square at x = 8 + 8 i on a dark background.
fn square(i: u32, w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        if (8 + 8 * i..40 + 8 * i).contains(&x) && (20..60).contains(&y) {
            Rgb([230, 40, 40])
        } else {
            Rgb([20, 30, 40])
        }
    })
}

fn red(p: &Rgb<u8>) -> bool {
    p[0] > 150 && p[1] < 100
}

/// Every frame at `i / fps` showing square `i`: its left and right edges (2 px in) are red and
/// the pixels just beyond them are not, which no other frame's square satisfies, so frames out
/// of order (B-frames handed out in decode order) fail here.
fn check_frames(frames: &[DecodedFrame], n: usize, fps: f64, what: &str) {
    assert_eq!(frames.len(), n, "{what}: frame count");
    for (i, f) in frames.iter().enumerate() {
        assert!(
            (f.t_s - i as f64 / fps).abs() < 1e-3,
            "{what}: frame {i} at {} s",
            f.t_s
        );
        assert_eq!(f.image.dimensions(), (160, 120), "{what}");
        let x0 = 8 + 8 * i as u32;
        let at = |x: u32| f.image.get_pixel(x, 40);
        assert!(
            red(at(x0 + 2)) && red(at(x0 + 29)),
            "{what}: frame {i} lacks its square: {:?} {:?}",
            at(x0 + 2),
            at(x0 + 29)
        );
        assert!(
            !red(at(x0.saturating_sub(3))) && !red(at(x0 + 35)),
            "{what}: frame {i} shows another frame's square"
        );
        assert!(!red(f.image.get_pixel(150, 110)), "{what}: background");
    }
}

fn decode(path: &Path) -> (Decoder, Vec<DecodedFrame>) {
    let reader = VideoReader::open(path).unwrap_or_else(|e| panic!("{e}"));
    let decoder = reader.decoder();
    let frames = reader
        .map(|f| f.unwrap_or_else(|e| panic!("{e}")))
        .collect();
    (decoder, frames)
}

#[test]
fn ffmpeg_written_h264_decodes_built_in_in_order_with_b_frames_and_audio() {
    for name in ["x264-high-bframes-aac.mp4", "x264-baseline.mov"] {
        let (decoder, frames) = decode(&fixture(name));
        assert_eq!(decoder, Decoder::Builtin, "{name}");
        check_frames(&frames, 12, 25.0, name);
    }
}

#[test]
fn the_bundled_encoder_writes_mp4s_the_reader_reads_back_at_uneven_times() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene.mp4");
    // Uneven times (a camera that drops a frame now and then), in milliseconds.
    let times: Vec<f64> = (0..20)
        .map(|i| i as f64 * 0.04 + if i > 9 { 0.04 } else { 0.0 })
        .collect();
    let mut w = H264Writer::create(&path, 160, 120, 25.0).unwrap();
    for (i, t) in times.iter().enumerate() {
        w.write(&square(i as u32 % 12, 160, 120), *t).unwrap();
    }
    w.finish().unwrap();
    let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(names.len(), 1, "no temporary file left: {names:?}");
    let (decoder, frames) = decode(&path);
    assert_eq!(decoder, Decoder::Builtin);
    assert_eq!(frames.len(), times.len());
    for (i, (f, t)) in frames.iter().zip(&times).enumerate() {
        assert!((f.t_s - t).abs() < 1e-3, "frame {i} at {} not {t}", f.t_s);
    }
    check_frames(&frames[..10], 10, 25.0, "bundled encoder");
}

#[test]
fn an_unfinished_video_leaves_nothing_and_bad_input_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.mp4");
    {
        let mut w = H264Writer::create(&path, 64, 48, 25.0).unwrap();
        w.write(&square(0, 64, 48), 0.0).unwrap();
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    assert!(H264Writer::create(&path, 8, 8, 25.0).is_err(), "too small");

    std::fs::write(&path, b"not a video at all").unwrap();
    let err = VideoReader::open(&path).err().expect("refused").to_string();
    assert!(err.starts_with(&path.display().to_string()), "{err}");
    #[cfg(not(feature = "video"))]
    assert!(
        err.contains("not an MP4 / MOV file") && err.contains("--features video"),
        "{err}"
    );
    let err = VideoReader::open(&dir.path().join("none.mp4"))
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("none.mp4"), "{err}");
}

/// Another codec than H.264: FFmpeg's in a build with the `video` feature, else a refusal that
/// names the codec and the build that reads it.
#[test]
fn other_codecs_go_to_ffmpeg_or_are_refused_by_name() {
    let path = fixture("mpeg4-part2.mp4");
    match VideoReader::open(&path) {
        #[cfg(feature = "video")]
        Ok(r) => {
            assert_eq!(r.decoder(), Decoder::Ffmpeg);
            let frames: Vec<DecodedFrame> = r.map(Result::unwrap).collect();
            check_frames(&frames, 12, 25.0, "mpeg4 through FFmpeg");
        }
        #[cfg(not(feature = "video"))]
        Ok(_) => panic!("MPEG-4 part 2 is not H.264"),
        Err(e) => {
            let e = e.to_string();
            assert!(
                !cfg!(feature = "video") && e.contains("mp4v") && e.contains("--features video"),
                "{e}"
            );
        }
    }
}

/// Truncated and corrupted copies of a fixture: an error naming the file, never a panic or a
/// hang, and never more frames than the file has.
#[test]
fn damaged_files_are_errors_not_panics() {
    let bytes = std::fs::read(fixture("x264-high-bframes-aac.mp4")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.mp4");
    let mut cuts: Vec<usize> = (1..16).map(|k| bytes.len() * k / 16).collect();
    cuts.extend([8, 12, 40]);
    for cut in cuts {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        if let Ok(reader) = VideoReader::open(&path) {
            let frames: Vec<_> = reader.collect();
            assert!(frames.len() <= 12, "cut at {cut}: {} frames", frames.len());
        }
    }
    // Every 97th byte flipped, one position at a time across the file.
    for start in (0..bytes.len()).step_by(bytes.len() / 24) {
        let mut copy = bytes.clone();
        for b in copy.iter_mut().skip(start).step_by(97).take(4) {
            *b ^= 0xa5;
        }
        std::fs::write(&path, &copy).unwrap();
        if let Ok(reader) = VideoReader::open(&path) {
            for f in reader.take(100) {
                if let Err(e) = f {
                    assert!(e.to_string().contains("damaged.mp4"), "{e}");
                }
            }
        }
    }
}

/// More H.264 MP4s from the FFmpeg command line, made here when it is installed (scripts/test
/// installs Debian's `ffmpeg`): 720p High profile, full-range JPEG colours, a fragmented MP4
/// (as streaming recorders write), and FFmpeg's own `-tune zerolatency` stream.
#[test]
fn h264_variants_from_the_ffmpeg_command_line_decode_built_in() {
    if Command::new("ffmpeg").arg("-version").output().is_err() {
        eprintln!("SKIPPED: no `ffmpeg` command here (scripts/test installs it)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let variants: [(&str, &[&str]); 4] = [
        (
            "high-720p.mp4",
            &["-s", "1280x720", "-c:v", "libx264", "-profile:v", "high"],
        ),
        (
            "full-range.mp4",
            &["-c:v", "libx264", "-pix_fmt", "yuvj420p"],
        ),
        (
            "fragmented.mp4",
            &[
                "-c:v",
                "libx264",
                "-movflags",
                "frag_keyframe+empty_moov+default_base_moof",
            ],
        ),
        (
            "zerolatency.mp4",
            &["-c:v", "libx264", "-tune", "zerolatency", "-g", "5"],
        ),
    ];
    for (name, args) in variants {
        let out = dir.path().join(name);
        let status = Command::new("ffmpeg")
            .args(["-y", "-loglevel", "error", "-f", "lavfi", "-i"])
            .arg("testsrc2=size=160x120:rate=25:duration=1")
            .args(args)
            .args(
                ["-pix_fmt", "yuv420p"]
                    .iter()
                    .filter(|_| !name.starts_with("full")),
            )
            .arg(&out)
            .status()
            .unwrap();
        assert!(status.success(), "ffmpeg made {name}");
        let (decoder, frames) = decode(&out);
        assert_eq!(decoder, Decoder::Builtin, "{name}");
        assert_eq!(frames.len(), 25, "{name}");
        for (i, f) in frames.iter().enumerate() {
            assert!(
                (f.t_s - i as f64 * 0.04).abs() < 1e-3,
                "{name}: frame {i} at {}",
                f.t_s
            );
        }
        // testsrc2 is colourful: a decoded frame is not one flat colour.
        let img = &frames[12].image;
        let first = img.get_pixel(0, 0);
        assert!(img.pixels().any(|p| p != first), "{name}: a flat frame");
    }
}
