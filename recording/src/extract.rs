//! `gazegate dataset extract`: frames of a recording sampled into a YOLO layout for labelling:
//! `images/<recording>__t<seconds>.jpg` (so every frame traces back to its recording and time),
//! an empty `labels/`, and `gaze.csv` with the gaze point each frame was paired with by the
//! service's rule ([`crate::pairing`]). The recording is only read.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::{Frame, GazeUnits, Recording, encode_jpeg, pairing};

/// The gaze file `extract` writes beside `images/`.
pub const EXTRACT_GAZE_CSV: &str = "gaze.csv";
/// Its header: image, frame time, gaze point in pixels (empty when none), gaze status.
pub const EXTRACT_GAZE_HEADER: &str = "image,t_s,gaze_x_px,gaze_y_px,gaze_status";

/// Between the recording's name and the frame's time in an image's name; `dataset split --by
/// recording` reads it back (`gazegate_dataset::FRAME_TIME_SEPARATOR`, the same string).
pub const FRAME_TIME_SEPARATOR: &str = "__t";

/// Which frames to keep.
#[derive(Debug, Clone, PartialEq)]
pub struct ExtractOptions {
    /// At most one frame per this many seconds (0: every frame).
    pub every_s: f64,
    /// Keep only frames whose gaze is valid (a sample within the tolerance, inside the frame).
    pub valid_gaze_only: bool,
    /// Skip a frame whose mean absolute difference from the last kept one, on a 32 x 24 grey
    /// thumbnail in [0, 1], is below this (none: keep near-duplicates).
    pub min_difference: Option<f64>,
    /// Frame / gaze pairing tolerance, seconds (the service's default: 20 ms).
    pub tolerance_s: f64,
    /// JPEG quality of the written frames.
    pub jpeg_quality: u8,
}

impl Default for ExtractOptions {
    fn default() -> Self {
        Self {
            every_s: 0.5,
            valid_gaze_only: false,
            min_difference: None,
            tolerance_s: 0.020,
            jpeg_quality: 95,
        }
    }
}

/// What was extracted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExtractSummary {
    /// Frames decoded.
    pub frames_read: usize,
    /// Frames written.
    pub extracted: usize,
    /// Frames skipped as near-duplicates of the last kept one.
    pub duplicates: usize,
    /// Frames skipped for want of a valid gaze.
    pub without_gaze: usize,
    /// The images written, in order.
    pub images: Vec<PathBuf>,
}

/// How a frame's gaze was found, in the service's words.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Gaze {
    Valid(f64, f64),
    OutOfFrame(f64, f64),
    /// The nearest sample had no point (a blink, an unworn headset).
    Invalid,
    /// No sample within the tolerance.
    Missing,
}

impl Gaze {
    fn status(self) -> &'static str {
        match self {
            Self::Valid(..) => "valid",
            Self::OutOfFrame(..) => "out_of_frame",
            Self::Invalid => "invalid",
            Self::Missing => "missing",
        }
    }
}

/// The name (without extension) of the frame of recording `name` shown at `t_s`:
/// `<name>__t<seconds, millisecond precision>`. `extract` names its images so, and `predict`
/// its outputs for a recording's frames, so that pre-labels match the extracted images.
pub fn frame_stem(name: &str, t_s: f64) -> String {
    format!("{name}{FRAME_TIME_SEPARATOR}{t_s:08.3}")
}

/// The name frames of `recording` are written under: its folder's name, made file-safe.
pub fn recording_name(recording: &Recording) -> String {
    let name = recording
        .dir
        .canonicalize()
        .unwrap_or_else(|_| recording.dir.clone())
        .file_name()
        .map_or_else(|| "recording".into(), |n| n.to_string_lossy().into_owned());
    file_safe(&name)
}

/// `name` with every character but ASCII letters, digits, `-`, `_` and `.` replaced by `_`.
pub fn file_safe(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Sample `recording`'s frames into the new (or empty) folder `out`; `progress` hears the
/// frames read so far. The frames are written into a hidden folder beside `out`, renamed to
/// `out` only when every frame is in: a failed or killed run leaves `out` as it was, so the
/// same command can simply be run again.
pub fn extract(
    recording: &Recording,
    out: &Path,
    options: &ExtractOptions,
    progress: &dyn Fn(usize),
) -> Result<ExtractSummary> {
    check_options(options)?;
    check_new(out)?;
    let staging = staging_for(out)?;
    let result = extract_into(recording, &staging, out, options, progress).and_then(|summary| {
        if out.exists() {
            std::fs::remove_dir(out).map_err(crate::error::io(out))?;
        }
        std::fs::rename(&staging, out).map_err(crate::error::io(out))?;
        Ok(summary)
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    result
}

/// The hidden sibling `out` is built in (a leftover of a killed run of this process id is
/// cleared first).
fn staging_for(out: &Path) -> Result<PathBuf> {
    let absolute = std::path::absolute(out).map_err(crate::error::io(out))?;
    let name = absolute
        .file_name()
        .map_or_else(|| "extract".into(), |n| n.to_string_lossy().into_owned());
    let parent = absolute.parent().unwrap_or(Path::new("/"));
    let staging = parent.join(format!(".{name}.extract-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(crate::error::io(&staging))?;
    }
    for sub in ["images", "labels"] {
        let dir = staging.join(sub);
        std::fs::create_dir_all(&dir).map_err(crate::error::io(&dir))?;
    }
    Ok(staging)
}

/// Write the frames into `staging`; the images are renamed with it to `out` (the summary's
/// paths are those under `out`).
fn extract_into(
    recording: &Recording,
    staging: &Path,
    out: &Path,
    options: &ExtractOptions,
    progress: &dyn Fn(usize),
) -> Result<ExtractSummary> {
    let name = recording_name(recording);
    let mut gaze_csv = format!("{EXTRACT_GAZE_HEADER}\n");
    let mut summary = ExtractSummary::default();
    // One frame per slot of `every_s` on a grid from the first frame's time: the first frame
    // of each slot that passes the filters.
    let (mut origin, mut next_due, mut last_kept) = (None, f64::NEG_INFINITY, None::<Vec<f32>>);
    for frame in recording.frames()? {
        let frame = frame?;
        summary.frames_read += 1;
        progress(summary.frames_read);
        let origin = *origin.get_or_insert(frame.t_s);
        if frame.t_s < next_due - 1e-9 {
            continue;
        }
        let gaze = pair(recording, &frame, options.tolerance_s);
        if options.valid_gaze_only && !matches!(gaze, Gaze::Valid(..)) {
            summary.without_gaze += 1;
            continue;
        }
        // The thumbnail only when near-duplicates are skipped.
        let thumb = options.min_difference.map(|_| thumbnail(&frame.image));
        if let (Some(min), Some(last), Some(thumb)) = (options.min_difference, &last_kept, &thumb)
            && mean_difference(thumb, last) < min
        {
            summary.duplicates += 1;
            continue;
        }
        let file = format!("{}.jpg", frame_stem(&name, frame.t_s));
        let dest = staging.join("images").join(&file);
        let jpeg =
            encode_jpeg(&frame.image, options.jpeg_quality).map_err(|message| Error::Image {
                path: dest.clone(),
                message,
            })?;
        gazegate_report::write_atomic(&dest, jpeg)?;
        gaze_csv.push_str(&gaze_row(&file, frame.t_s, gaze));
        summary.images.push(out.join("images").join(&file));
        summary.extracted += 1;
        last_kept = thumb;
        if options.every_s > 0.0 {
            let slot = ((frame.t_s - origin) / options.every_s + 1e-9).floor();
            next_due = origin + (slot + 1.0) * options.every_s;
        }
    }
    gazegate_report::write_atomic(staging.join(EXTRACT_GAZE_CSV), gaze_csv)?;
    Ok(summary)
}

fn check_options(options: &ExtractOptions) -> Result<()> {
    let bad = |what: &str, message: String| Error::Invalid {
        path: PathBuf::from(what),
        message,
    };
    if !(options.every_s.is_finite() && options.every_s >= 0.0) {
        return Err(bad(
            "--every-s",
            format!("{}: give seconds >= 0", options.every_s),
        ));
    }
    if !(options.tolerance_s.is_finite() && options.tolerance_s >= 0.0) {
        let t = options.tolerance_s;
        return Err(bad(
            "--sync-tolerance-ms",
            format!("{t} s: give a time >= 0"),
        ));
    }
    if let Some(d) = options.min_difference
        && !(0.0..=1.0).contains(&d)
    {
        return Err(bad("--dedup", format!("{d}: give a difference in [0, 1]")));
    }
    Ok(())
}

/// `out` new or an empty folder.
fn check_new(out: &Path) -> Result<()> {
    if out.exists()
        && (!out.is_dir()
            || std::fs::read_dir(out)
                .map_err(crate::error::io(out))?
                .next()
                .is_some())
    {
        return Err(Error::Invalid {
            path: out.to_path_buf(),
            message: "exists and is not an empty folder; choose a new folder".into(),
        });
    }
    Ok(())
}

/// The frame's gaze by the service's pairing rule, in the frame's pixels.
fn pair(recording: &Recording, frame: &Frame, tolerance_s: f64) -> Gaze {
    let samples = &recording.gaze;
    let Some(i) = pairing::nearest_index(samples.len(), |i| samples[i].t_s, frame.t_s, tolerance_s)
    else {
        return Gaze::Missing;
    };
    let Some((x, y)) = samples[i].point else {
        return Gaze::Invalid;
    };
    let (w, h) = (
        f64::from(frame.image.width()),
        f64::from(frame.image.height()),
    );
    let (x, y) = match recording.units {
        GazeUnits::Normalized => (x * w, y * h),
        GazeUnits::Pixels => (x, y),
    };
    if (0.0..w).contains(&x) && (0.0..h).contains(&y) {
        Gaze::Valid(x, y)
    } else {
        Gaze::OutOfFrame(x, y)
    }
}

fn gaze_row(file: &str, t_s: f64, gaze: Gaze) -> String {
    let (x, y) = match gaze {
        Gaze::Valid(x, y) | Gaze::OutOfFrame(x, y) => (format!("{x:.2}"), format!("{y:.2}")),
        Gaze::Invalid | Gaze::Missing => (String::new(), String::new()),
    };
    format!("{file},{t_s:.4},{x},{y},{}\n", gaze.status())
}

/// A 32 x 24 grey thumbnail in [0, 1]: enough to tell a still camera from a moving one.
fn thumbnail(image: &image::RgbImage) -> Vec<f32> {
    let small = image::imageops::thumbnail(image, 32, 24);
    small
        .pixels()
        .map(|p| {
            (0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0
        })
        .collect()
}

fn mean_difference(a: &[f32], b: &[f32]) -> f64 {
    if a.len() != b.len() || a.is_empty() {
        return 1.0;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from((x - y).abs()))
        .sum::<f64>()
        / a.len() as f64
}
