//! Annotated copies of a replayed recording: each frame with the detections the gate read
//! (boxes of at least `min_confidence`), the paired gaze point (green on a grasped box, orange
//! on a not-grasped one, white elsewhere) and a status line (time, r_on, r_off, gate). Written as
//! JPEG frames into a new folder, or as an H.264 MP4 at the recording's own times (the bundled
//! encoder, `gazegate_recording::video::H264Writer`, in every build).

use std::path::Path;

use gazegate_api::v1;
use gazegate_dataset::{XyxyPx, draw_box};
use gazegate_recording::Recording;
use image::{Rgb, RgbImage};
use imageproc::drawing::{
    draw_filled_rect_mut, draw_hollow_circle_mut, draw_line_segment_mut, draw_text_mut, text_size,
};
use imageproc::rect::Rect;

use crate::error::{Error, Result};
use crate::stream::Timeline;

/// Where the annotated frames go.
#[derive(Debug, Clone, Default)]
pub struct Outputs<'a> {
    /// A new (or empty) folder for `frame_NNNNNN.jpg` files.
    pub frames_dir: Option<&'a Path>,
    /// An MP4 file.
    pub video: Option<&'a Path>,
}

/// Decode the recording once more and write the annotated frames; returns how many.
pub fn annotate(recording: &Recording, timeline: &Timeline, out: &Outputs<'_>) -> Result<usize> {
    if let Some(dir) = out.frames_dir {
        gazegate_dataset::ensure_empty_dir(dir)?;
    }
    let mut writer: Option<gazegate_recording::video::H264Writer> = None;
    let min_confidence = timeline.params.min_confidence.unwrap_or(0.0) as f32;
    let mut written = 0;
    for (frame, row) in recording.frames()?.zip(&timeline.rows) {
        let frame = frame?;
        let mut img = frame.image;
        draw(&mut img, &row.decision, min_confidence);
        if let Some(dir) = out.frames_dir {
            let jpeg =
                gazegate_recording::encode_jpeg(&img, 90).map_err(|message| Error::Frame {
                    index: frame.index,
                    message,
                })?;
            gazegate_report::write_atomic(dir.join(format!("frame_{:06}.jpg", frame.index)), jpeg)?;
        }
        if let Some(path) = out.video {
            if writer.is_none() {
                let fps = nominal_fps(timeline);
                let (w, h) = img.dimensions();
                writer = Some(gazegate_recording::video::H264Writer::create(
                    path, w, h, fps,
                )?);
            }
            writer
                .as_mut()
                .expect("just created")
                .write(&img, frame.t_s - timeline.rows[0].decision.timestamp_s)?;
        }
        written += 1;
    }
    if let Some(w) = writer {
        w.finish()?;
    }
    Ok(written)
}

/// Frames per second from the median frame interval (25 when there is one frame).
fn nominal_fps(timeline: &Timeline) -> f64 {
    let mut dt: Vec<f64> = timeline
        .rows
        .windows(2)
        .map(|w| w[1].decision.timestamp_s - w[0].decision.timestamp_s)
        .filter(|d| *d > 0.0)
        .collect();
    dt.sort_by(f64::total_cmp);
    dt.get(dt.len() / 2).map_or(25.0, |d| 1.0 / d)
}

/// Draw one decision onto its frame.
fn draw(img: &mut RgbImage, d: &v1::FrameDecision, min_confidence: f32) {
    for det in d
        .detections
        .iter()
        .filter(|det| det.confidence >= min_confidence)
    {
        let b = XyxyPx {
            x1: det.x1,
            y1: det.y1,
            x2: det.x2,
            y2: det.y2,
        };
        draw_box(
            img,
            b,
            det.class_id as usize,
            &format!("{} {:.2}", det.class_name, det.confidence),
        );
    }
    let h = img.height() as f32;
    if let (Some(x), Some(y)) = (d.gaze_x_px, d.gaze_y_px) {
        let colour = if d.chi_plus {
            gazegate_dataset::class_colour(gazegate_dataset::CLASS_GRASPED)
        } else if d.chi_minus {
            gazegate_dataset::class_colour(gazegate_dataset::CLASS_NOT_GRASPED)
        } else {
            Rgb([255, 255, 255])
        };
        let r = (h / 30.0).max(4.0);
        let (cx, cy) = (x as f32, y as f32);
        for dr in [0, 1] {
            draw_hollow_circle_mut(img, (cx as i32, cy as i32), r as i32 + dr, colour);
        }
        draw_line_segment_mut(img, (cx - 2.0 * r, cy), (cx + 2.0 * r, cy), colour);
        draw_line_segment_mut(img, (cx, cy - 2.0 * r), (cx, cy + 2.0 * r), colour);
    }
    let gate = if d.gate() == v1::GateLevel::On {
        "ON"
    } else {
        "off"
    };
    let gaze = match d.gaze_status() {
        v1::GazeStatus::Valid => "",
        other => super::timeline::status_name(other),
    };
    let text = format!(
        "t {:.2} s  r_on {:.2}  r_off {:.2}  gate {gate}  {gaze}",
        d.timestamp_s, d.r_on, d.r_off
    );
    let font = gazegate_report::font();
    let scale = (h / 24.0).clamp(10.0, 28.0);
    let (tw, th) = text_size(scale, &font, &text);
    let background = if d.gate() == v1::GateLevel::On {
        Rgb([20, 120, 40])
    } else {
        Rgb([30, 30, 30])
    };
    draw_filled_rect_mut(
        img,
        Rect::at(0, 0).of_size((tw + 6).min(img.width()), th + 6),
        background,
    );
    draw_text_mut(img, Rgb([255, 255, 255]), 3, 2, scale, &font, &text);
}
