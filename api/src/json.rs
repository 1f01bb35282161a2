//! HTTP JSON types of the gaze-gate service (`/v1/...`). Field names and units match the gRPC
//! messages in [`crate::v1`]; enums are lower-case strings.

use serde::{Deserialize, Serialize};

#[cfg(feature = "openapi")]
use utoipa::ToSchema;

/// One detected box, in pixels of the original image (corners, origin top-left).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct Detection {
    /// Left edge.
    pub x1: f32,
    /// Top edge.
    pub y1: f32,
    /// Right edge.
    pub x2: f32,
    /// Bottom edge.
    pub y2: f32,
    /// Class score after sigmoid, in [0, 1].
    pub confidence: f32,
    /// Class index in the model's `names`.
    pub class_id: u32,
    /// Class name.
    pub class_name: String,
}

/// Answer of `POST /v1/detect`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct DetectResponse {
    /// Detections after NMS.
    pub detections: Vec<Detection>,
    /// Decoded image width.
    pub image_width: u32,
    /// Decoded image height.
    pub image_height: u32,
    /// Time from arrival to answer.
    pub latency_ms: f64,
}

/// How a gaze point is expressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum GazeUnits {
    /// Fractions of the frame, origin top-left (Tobii `gaze2d`).
    #[default]
    Normalized,
    /// Scene pixels, origin top-left (Pupil Labs).
    Pixels,
}

/// One gaze sample; `x` / `y` null means a missing sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct GazeSample {
    /// Sample time, seconds on the glasses' clock.
    pub timestamp_s: f64,
    /// Horizontal position (null: missing).
    pub x: Option<f64>,
    /// Vertical position (null: missing).
    pub y: Option<f64>,
    /// Units of `x` and `y`.
    #[serde(default)]
    pub units: GazeUnits,
}

/// Body of `POST /v1/sessions/{id}/gaze`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct GazeBatch {
    /// Samples, in any order.
    pub samples: Vec<GazeSample>,
}

/// Answer of `POST /v1/sessions/{id}/gaze`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct GazeAccepted {
    /// Samples taken from this batch.
    pub accepted: usize,
    /// Samples now held by the session's buffer.
    pub buffered: usize,
}

/// What a session does with a frame it cannot answer in time (proto `FramePolicy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum FramePolicy {
    /// Live glasses (the default): a frame overtaken by a newer one before its turn, or older
    /// than the server's `max_frame_age_ms` when inference would start, is dropped.
    #[default]
    Latest,
    /// Offline analysis (`replay --fast`): every frame is evaluated in order, however late.
    EveryFrame,
}

/// Gate parameters; absent fields take the server's defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(deny_unknown_fields)]
pub struct GateParams {
    /// Frames in the on-window (N_on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_on: Option<u32>,
    /// Frames in the off-window (N_off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_off: Option<u32>,
    /// On threshold on r_on (rho_on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho_on: Option<f64>,
    /// Off threshold on r_off (rho_off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho_off: Option<f64>,
    /// Box margin for tracker accuracy, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin_px: Option<f64>,
    /// Largest frame-to-gaze time difference for pairing, milliseconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sync_tolerance_ms: Option<f64>,
    /// Detections below this confidence are ignored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_confidence: Option<f64>,
    /// The session's frame policy (absent: the server's `sessions.frame_policy`, `latest`
    /// unless configured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_policy: Option<FramePolicy>,
}

/// The gate's output level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum GateLevel {
    /// No box held.
    Off,
    /// A box held.
    On,
    /// Read from a session whose last decision's evidence (its frame's capture) is older than
    /// the server's `sessions.stale_after_s`: no level is claimed, so never on.
    Stale,
}

/// A change of the gate level at a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Edge {
    /// No change.
    None,
    /// Off -> on.
    Rising,
    /// On -> off.
    Falling,
}

/// What became of the gaze for one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum GazeStatus {
    /// A valid point inside the frame was used.
    Valid,
    /// No sample within the sync tolerance.
    Missing,
    /// NaN / infinite coordinates.
    Invalid,
    /// Outside the frame.
    OutOfFrame,
}

/// A session's parameters and state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct SessionInfo {
    /// Session id.
    pub session_id: String,
    /// Effective parameters (defaults filled in).
    pub params: GateParams,
    /// Current gate level.
    pub gate: GateLevel,
    /// Frames the gate evaluated (what the dwell windows count).
    pub frames: u64,
    /// Rising edges so far.
    pub rising_edges: u64,
    /// Falling edges so far.
    pub falling_edges: u64,
    /// Current r_on.
    pub r_on: f64,
    /// Current r_off.
    pub r_off: f64,
    /// Frames dropped unanswered (overtaken, or too old when inference would start).
    #[serde(default)]
    pub frames_dropped: u64,
    /// Seconds since the frame of the gate's last decision was captured, as the server
    /// estimates it when answering (none before the first decision); past
    /// `sessions.stale_after_s`, `gate` reads `stale`.
    #[serde(default)]
    pub evidence_age_s: Option<f64>,
    /// The capture time of that frame on the glasses' clock (its `timestamp_s`).
    #[serde(default)]
    pub last_capture_time_s: Option<f64>,
}

/// The gate's answer for one frame (`POST /v1/sessions/{id}/frames`, WebSocket messages).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct FrameDecision {
    /// Session id.
    pub session_id: String,
    /// 0-based place of the frame among the session's frames evaluated or dropped.
    pub frame_index: u64,
    /// The frame's capture time on the glasses' clock, seconds, as sent.
    pub timestamp_s: f64,
    /// Detections after NMS.
    pub detections: Vec<Detection>,
    /// Gaze inside a Grasped box.
    pub chi_plus: bool,
    /// Gaze inside a Not-Grasped box.
    pub chi_minus: bool,
    /// Mean of chi+ over the on-window.
    pub r_on: f64,
    /// Mean of chi- over the off-window.
    pub r_off: f64,
    /// Gate level after this frame.
    pub gate: GateLevel,
    /// Edge at this frame.
    pub edge: Edge,
    /// What became of the gaze.
    pub gaze_status: GazeStatus,
    /// Gaze used, frame pixels (null unless valid).
    pub gaze_px: Option<[f64; 2]>,
    /// Time from arrival to answer.
    pub latency_ms: f64,
    /// Frames of this session dropped so far, unanswered.
    #[serde(default)]
    pub frames_dropped: u64,
    /// Seconds from the frame's capture to this decision, as the server estimates it.
    #[serde(default)]
    pub evidence_age_s: f64,
}

/// One model served.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ModelInfo {
    /// Model name (file stem).
    pub name: String,
    /// Input size: the long side (the side of a square input).
    pub imgsz: u32,
    /// Input width in pixels (frames are letterboxed to `input_width` x `input_height`).
    pub input_width: u32,
    /// Input height in pixels.
    pub input_height: u32,
    /// Class names by id.
    pub names: Vec<String>,
    /// Largest stride.
    pub stride: u32,
    /// All ONNX `metadata_props`.
    pub metadata: std::collections::BTreeMap<String, String>,
}

/// Answer of `GET /v1/models`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ModelList {
    /// The models.
    pub models: Vec<ModelInfo>,
}

/// A text message from a WebSocket client: a frame header (the image follows as one binary
/// message) or a gaze batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum StreamMessage {
    /// The next binary message is this frame's JPEG/PNG image.
    Frame(FrameHeader),
    /// Samples for the session's gaze buffer.
    Gaze(GazeBatch),
}

/// The text half of a frame on the WebSocket (`"type": "frame"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct FrameHeader {
    /// Frame time, seconds.
    pub timestamp_s: f64,
    /// Gaze carried by the frame.
    #[serde(default)]
    pub gaze: Option<FrameGaze>,
}

/// A gaze point carried by a frame: at the frame's time unless it gives its own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct FrameGaze {
    /// Sample time, seconds (default: the frame's `timestamp_s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timestamp_s: Option<f64>,
    /// Horizontal position (null: missing).
    pub x: Option<f64>,
    /// Vertical position (null: missing).
    pub y: Option<f64>,
    /// Units of `x` and `y`.
    #[serde(default)]
    pub units: GazeUnits,
}

impl FrameGaze {
    /// The sample, timed at `frame_s` unless it has its own time.
    pub fn at(&self, frame_s: f64) -> GazeSample {
        GazeSample {
            timestamp_s: self.timestamp_s.unwrap_or(frame_s),
            x: self.x,
            y: self.y,
            units: self.units,
        }
    }
}

/// Every error answer: a status code plus this body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(ToSchema))]
pub struct ErrorBody {
    /// Machine-readable kind, e.g. `bad_image`, `unknown_session`, `overloaded`.
    pub error: String,
    /// What was wrong, naming the input.
    pub message: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_messages_are_tagged_by_type() {
        let m: StreamMessage =
            serde_json::from_str(r#"{"type":"frame","timestamp_s":1.5}"#).unwrap();
        assert_eq!(
            m,
            StreamMessage::Frame(FrameHeader {
                timestamp_s: 1.5,
                gaze: None
            })
        );
        let g: StreamMessage = serde_json::from_str(
            r#"{"type":"gaze","samples":[{"timestamp_s":1.0,"x":null,"y":0.5}]}"#,
        )
        .unwrap();
        let StreamMessage::Gaze(GazeBatch { samples }) = g else {
            panic!("not gaze")
        };
        assert_eq!(samples[0].x, None);
        assert_eq!(
            samples[0].units,
            GazeUnits::Normalized,
            "units default to normalized"
        );
    }

    #[test]
    fn a_frames_gaze_takes_the_frames_time_unless_it_has_its_own() {
        let m: StreamMessage =
            serde_json::from_str(r#"{"type":"frame","timestamp_s":2.0,"gaze":{"x":0.4,"y":0.6}}"#)
                .unwrap();
        let StreamMessage::Frame(f) = m else {
            panic!("not a frame")
        };
        assert_eq!(f.gaze.as_ref().unwrap().at(f.timestamp_s).timestamp_s, 2.0);
        let own = FrameGaze {
            timestamp_s: Some(1.98),
            x: Some(0.4),
            y: Some(0.6),
            units: GazeUnits::Pixels,
        };
        assert_eq!(own.at(2.0).timestamp_s, 1.98);
        assert_eq!(own.at(2.0).units, GazeUnits::Pixels);
    }

    #[test]
    fn gate_params_reject_unknown_fields() {
        let e = serde_json::from_str::<GateParams>(r#"{"n_onn": 3}"#).unwrap_err();
        assert!(e.to_string().contains("n_onn"), "{e}");
    }
}
