//! Conversions between the service's types and the wire types of `gazegate-api` (JSON and
//! protobuf). Enum values map one to one; class names come from the model. Messages whose JSON
//! and proto forms have the same fields (detections, gate parameters) are converted to JSON here
//! and to proto through `gazegate-api`'s `From` between the two, so each has one conversion.

use gazegate_api::{json, v1};

use crate::core::DroppedFrame;
use crate::error::{Error, Result};
use crate::gate::{Detection, Edge, GateConfig, GateLevel, GazePoint, GazeStatus, GazeUnits};
use crate::pacing::DropReason;
use crate::session::{FrameOutcome, SessionSnapshot};
use crate::sync::TimedGaze;

fn class_name(names: &[String], id: usize) -> String {
    names
        .get(id)
        .cloned()
        .unwrap_or_else(|| format!("class{id}"))
}

/// Session parameters: `base` with the fields `p` sets.
pub fn config_from_json(base: &GateConfig, p: &json::GateParams) -> Result<GateConfig> {
    let mut c = base.clone();
    if let Some(n) = p.n_on {
        c.n_on = n as usize;
    }
    if let Some(n) = p.n_off {
        c.n_off = n as usize;
    }
    if let Some(r) = p.rho_on {
        c.rho_on = r;
    }
    if let Some(r) = p.rho_off {
        c.rho_off = r;
    }
    if let Some(m) = p.margin_px {
        c.margin_px = m;
    }
    if let Some(t) = p.sync_tolerance_ms {
        c.sync_tolerance_s = t / 1e3;
    }
    if let Some(m) = p.min_confidence {
        c.min_confidence = m as f32;
    }
    c.validate()?;
    Ok(c)
}

/// The effective parameters (the gate's and the frame policy) as JSON.
pub fn config_to_json(c: &GateConfig, policy: json::FramePolicy) -> json::GateParams {
    json::GateParams {
        frame_policy: Some(policy),
        n_on: Some(c.n_on as u32),
        n_off: Some(c.n_off as u32),
        rho_on: Some(c.rho_on),
        rho_off: Some(c.rho_off),
        margin_px: Some(c.margin_px),
        sync_tolerance_ms: Some(c.sync_tolerance_s * 1e3),
        min_confidence: Some(f64::from(c.min_confidence)),
    }
}

/// A JSON gaze sample (null coordinates: missing, kept as NaN for the gate to report).
pub fn gaze_from_json(s: &json::GazeSample) -> TimedGaze {
    let units = match s.units {
        json::GazeUnits::Normalized => GazeUnits::Normalized,
        json::GazeUnits::Pixels => GazeUnits::Pixels,
    };
    TimedGaze {
        t_s: s.timestamp_s,
        point: GazePoint {
            x: s.x.unwrap_or(f64::NAN),
            y: s.y.unwrap_or(f64::NAN),
            units,
        },
    }
}

/// A proto gaze sample; unspecified units are an error naming the field.
pub fn gaze_from_proto(s: &v1::GazeSample) -> Result<TimedGaze> {
    let units = match s.units() {
        v1::GazeUnits::Normalized => GazeUnits::Normalized,
        v1::GazeUnits::Pixels => GazeUnits::Pixels,
        v1::GazeUnits::Unspecified => {
            return Err(Error::Config {
                name: "gaze.units",
                message: "unspecified: use NORMALIZED or PIXELS".into(),
            });
        }
    };
    Ok(TimedGaze {
        t_s: s.timestamp_s,
        point: GazePoint {
            x: s.x,
            y: s.y,
            units,
        },
    })
}

/// Detections in the one schema every tool writes (the service's wire type: corners in pixels
/// of the original image, `confidence`, `class_id`, `class_name`; `predict` and
/// `eval --save-predictions` too); a class without a name is `class{id}`.
pub fn detections_to_json(dets: &[Detection], names: &[String]) -> Vec<json::Detection> {
    dets.iter()
        .map(|d| json::Detection {
            x1: d.bbox.x1,
            y1: d.bbox.y1,
            x2: d.bbox.x2,
            y2: d.bbox.y2,
            confidence: d.score,
            class_id: d.class as u32,
            class_name: class_name(names, d.class),
        })
        .collect()
}

/// Detections as proto (through their JSON form: the same fields).
pub fn detections_to_proto(dets: &[Detection], names: &[String]) -> Vec<v1::Detection> {
    detections_to_json(dets, names)
        .into_iter()
        .map(v1::Detection::from)
        .collect()
}

fn level_json(l: GateLevel) -> json::GateLevel {
    match l {
        GateLevel::On => json::GateLevel::On,
        GateLevel::Off => json::GateLevel::Off,
    }
}

pub(crate) fn level_proto(l: GateLevel) -> v1::GateLevel {
    match l {
        GateLevel::On => v1::GateLevel::On,
        GateLevel::Off => v1::GateLevel::Off,
    }
}

fn status_json(s: GazeStatus) -> json::GazeStatus {
    match s {
        GazeStatus::Valid => json::GazeStatus::Valid,
        GazeStatus::Missing => json::GazeStatus::Missing,
        GazeStatus::Invalid => json::GazeStatus::Invalid,
        GazeStatus::OutOfFrame => json::GazeStatus::OutOfFrame,
    }
}

fn status_proto(s: GazeStatus) -> v1::GazeStatus {
    match s {
        GazeStatus::Valid => v1::GazeStatus::Valid,
        GazeStatus::Missing => v1::GazeStatus::Missing,
        GazeStatus::Invalid => v1::GazeStatus::Invalid,
        GazeStatus::OutOfFrame => v1::GazeStatus::OutOfFrame,
    }
}

/// A frame decision as JSON.
pub fn outcome_to_json(o: &FrameOutcome, names: &[String]) -> json::FrameDecision {
    json::FrameDecision {
        session_id: o.session_id.clone(),
        frame_index: o.frame_index,
        timestamp_s: o.timestamp_s,
        detections: detections_to_json(&o.detections, names),
        chi_plus: o.step.hits.chi_plus,
        chi_minus: o.step.hits.chi_minus,
        r_on: o.step.r_on,
        r_off: o.step.r_off,
        gate: level_json(o.step.level),
        edge: match o.step.edge {
            None => json::Edge::None,
            Some(Edge::Rising) => json::Edge::Rising,
            Some(Edge::Falling) => json::Edge::Falling,
        },
        gaze_status: status_json(o.gaze_status),
        gaze_px: o.gaze_px.map(|(x, y)| [x, y]),
        latency_ms: o.latency_ms,
        frames_dropped: o.frames_dropped,
        evidence_age_s: o.evidence_age_s,
    }
}

/// A frame decision as proto.
pub fn outcome_to_proto(o: &FrameOutcome, names: &[String]) -> v1::FrameDecision {
    v1::FrameDecision {
        session_id: o.session_id.clone(),
        frame_index: o.frame_index,
        timestamp_s: o.timestamp_s,
        detections: detections_to_proto(&o.detections, names),
        chi_plus: o.step.hits.chi_plus,
        chi_minus: o.step.hits.chi_minus,
        r_on: o.step.r_on,
        r_off: o.step.r_off,
        gate: level_proto(o.step.level) as i32,
        edge: match o.step.edge {
            None => v1::Edge::None,
            Some(Edge::Rising) => v1::Edge::Rising,
            Some(Edge::Falling) => v1::Edge::Falling,
        } as i32,
        gaze_status: status_proto(o.gaze_status) as i32,
        gaze_x_px: o.gaze_px.map(|p| p.0),
        gaze_y_px: o.gaze_px.map(|p| p.1),
        latency_ms: o.latency_ms,
        frames_dropped: o.frames_dropped,
        dropped: v1::DropReason::None as i32,
        evidence_age_s: o.evidence_age_s,
    }
}

/// `StreamFrames`' answer to a frame the session dropped: no decision, gate UNSPECIFIED.
pub fn dropped_to_proto(d: &DroppedFrame) -> v1::FrameDecision {
    v1::FrameDecision {
        session_id: d.session_id.clone(),
        frame_index: d.frame_index,
        timestamp_s: d.timestamp_s,
        latency_ms: d.latency_ms,
        frames_dropped: d.frames_dropped,
        dropped: match d.reason {
            DropReason::Overtaken => v1::DropReason::Overtaken,
            DropReason::TooOld { .. } => v1::DropReason::TooOld,
        } as i32,
        ..Default::default()
    }
}

/// A session snapshot as JSON.
pub fn snapshot_to_json(s: &SessionSnapshot) -> json::SessionInfo {
    json::SessionInfo {
        session_id: s.id.clone(),
        params: config_to_json(&s.config, s.policy),
        gate: if s.stale {
            json::GateLevel::Stale
        } else {
            level_json(s.level)
        },
        frames: s.frames,
        rising_edges: s.edges.0,
        falling_edges: s.edges.1,
        r_on: s.ratios.0,
        r_off: s.ratios.1,
        frames_dropped: s.frames_dropped,
        evidence_age_s: s.evidence.map(|e| e.age.as_secs_f64()),
        last_capture_time_s: s.evidence.map(|e| e.capture_s),
    }
}

/// A session snapshot as proto.
pub fn snapshot_to_proto(s: &SessionSnapshot) -> v1::SessionInfo {
    v1::SessionInfo {
        session_id: s.id.clone(),
        params: Some(config_to_json(&s.config, s.policy).into()),
        gate: if s.stale {
            v1::GateLevel::Stale
        } else {
            level_proto(s.level)
        } as i32,
        frames: s.frames,
        rising_edges: s.edges.0,
        falling_edges: s.edges.1,
        r_on: s.ratios.0,
        r_off: s.ratios.1,
        frames_dropped: s.frames_dropped,
        evidence_age_s: s.evidence.map(|e| e.age.as_secs_f64()),
        last_capture_time_s: s.evidence.map(|e| e.capture_s),
    }
}
