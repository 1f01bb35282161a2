//! `GET /v1/sessions/{id}/stream`: a WebSocket for frames in and decisions out.
//!
//! Client -> server: a text message `{"type":"frame","timestamp_s":T,"gaze":{...}?}` followed
//! by one binary message holding the JPEG/PNG image, or `{"type":"gaze","samples":[...]}`.
//! Server -> client: one text message per frame, a `FrameDecision` JSON, or an `ErrorBody`
//! JSON for a message that could not be processed (the stream stays open).

use std::sync::Arc;

use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, State};
use axum::response::Response;
use gazegate_api::json::{self, StreamMessage};

use super::AppError;
use crate::convert;
use crate::core::{Core, FrameInput};
use crate::gate::GazePoint;

/// Upgrade, after checking the session exists (an unknown one is a JSON 404, a plain GET a
/// JSON 400).
pub async fn stream(
    State(core): State<Arc<Core>>,
    Path(id): Path<String>,
    ws: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Result<Response, AppError> {
    core.sessions.get(&id)?;
    let ws = ws.map_err(|r| {
        AppError::new(
            r.status(),
            "not_a_websocket",
            format!("/v1/sessions/{id}/stream: {}", r.body_text()),
        )
    })?;
    let limit = core.config.max_body_bytes;
    Ok(ws
        .max_message_size(limit)
        .on_upgrade(move |socket| run(socket, core, id)))
}

/// A text message, a bad one's error naming the field's path (`gaze.timestamp_s`) as the HTTP
/// routes' errors do. The tag is read first: inside an internally tagged enum serde would lose
/// the path.
fn parse_text(text: &str) -> Result<StreamMessage, String> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("text message: {e}"))?;
    let at = |e: serde_path_to_error::Error<serde_json::Error>| {
        format!("text message: {}: {}", e.path(), e.inner())
    };
    match value.get("type").and_then(serde_json::Value::as_str) {
        Some("frame") => serde_path_to_error::deserialize(&value)
            .map(StreamMessage::Frame)
            .map_err(at),
        Some("gaze") => serde_path_to_error::deserialize(&value)
            .map(StreamMessage::Gaze)
            .map_err(at),
        Some(other) => Err(format!(
            "text message: type: `{other}` is neither `frame` nor `gaze`"
        )),
        None => Err("text message: type: missing or not a string (`frame` or `gaze`)".into()),
    }
}

fn error_text(kind: &str, message: String) -> Message {
    let body = json::ErrorBody {
        error: kind.to_string(),
        message,
    };
    Message::Text(serde_json::to_string(&body).unwrap_or_default().into())
}

async fn run(mut socket: WebSocket, core: Arc<Core>, id: String) {
    let _open = core.metrics.stream_open("websocket");
    let mut pending: Option<(f64, Option<GazePoint>)> = None;
    while let Some(Ok(msg)) = socket.recv().await {
        let reply = match msg {
            Message::Text(text) => match parse_text(&text) {
                Ok(StreamMessage::Frame(f)) => {
                    pending = Some((
                        f.timestamp_s,
                        f.gaze
                            .as_ref()
                            .map(|g| convert::gaze_from_json(&g.at(f.timestamp_s)).point),
                    ));
                    None
                }
                Ok(StreamMessage::Gaze(json::GazeBatch { samples })) => {
                    let samples: Vec<_> = samples.iter().map(convert::gaze_from_json).collect();
                    match core.push_gaze(&id, &samples).await {
                        Ok(_) => None,
                        Err(e) => Some(error_from(e)),
                    }
                }
                Err(message) => Some(error_text("bad_json", message)),
            },
            Message::Binary(image) => match pending.take() {
                None => Some(error_text(
                    "no_frame_header",
                    "a binary image must follow a {\"type\":\"frame\"} text message".into(),
                )),
                Some((timestamp_s, gaze)) => match core
                    .frame(
                        &id,
                        FrameInput {
                            timestamp_s,
                            image,
                            gaze,
                        },
                    )
                    .await
                {
                    Ok(o) => {
                        let d = convert::outcome_to_json(&o, &core.model().names);
                        Some(Message::Text(
                            serde_json::to_string(&d).unwrap_or_default().into(),
                        ))
                    }
                    Err(e) => Some(error_from(e)),
                },
            },
            Message::Close(_) => break,
            Message::Ping(_) | Message::Pong(_) => None,
        };
        if let Some(m) = reply
            && socket.send(m).await.is_err()
        {
            break;
        }
    }
}

fn error_from(e: crate::error::Error) -> Message {
    let a = AppError::from(e);
    error_text(a.kind, a.message)
}
