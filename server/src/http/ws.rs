//! `GET /v1/sessions/{id}/stream`: a WebSocket for frames in and decisions out.
//!
//! Client -> server: a text message `{"type":"frame","timestamp_s":T,"gaze":{...}?}` followed
//! by one binary message holding the JPEG/PNG image, or `{"type":"gaze","samples":[...]}`.
//! Server -> client: one text message per frame, a `FrameDecision` JSON, or an `ErrorBody`
//! JSON for a message that could not be processed (the stream stays open), `frame_dropped` for
//! a frame the session dropped to answer a newer one in time (latest frame wins).

use std::sync::Arc;

use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::extract::{Path, State};
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};
use gazegate_api::json::{self, StreamMessage};
use tokio::sync::broadcast;

use super::AppError;
use crate::convert;
use crate::core::{Core, FrameAnswer, FrameInput};
use crate::gate::GazePoint;
use crate::pacing::STREAM_IN_FLIGHT;

/// Upgrade, after checking the session exists (an unknown one is a JSON 404, a plain GET a
/// JSON 400) and has room: a WebSocket takes one of its `sessions.max_subscribers` places, as a
/// `SubscribeDecisions` does (else 503 `too_many_subscribers`), and ends when the session does.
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
    // Its place among the session's subscribers, held while the socket is open; the session's
    // end closes the receiver, which ends the socket.
    let place = core.subscribe(&id)?;
    let limit = core.config.max_body_bytes;
    Ok(ws
        .max_message_size(limit)
        .on_upgrade(move |socket| run(socket, core, id, place)))
}

/// A text message, a bad one's error naming the field's path (`gaze.timestamp_s`) as the HTTP
/// routes' errors do. The tag is read first: inside an internally tagged enum serde would lose
/// the path.
fn parse_text(text: &str) -> Result<StreamMessage, String> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("text message: {e}"))?;
    super::routes::objects_only(&value).map_err(|e| format!("text message: {e}"))?;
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

/// A reply as it will be sent, in the order of the messages it answers: a frame's run, or at
/// once the error about a message.
type Reply = futures_util::future::BoxFuture<'static, Message>;

/// A frame's run: its decision, the `frame_dropped` error of a dropped frame, or its error.
fn running(core: Arc<Core>, accepted: crate::core::Accepted) -> Reply {
    let run = tokio::spawn({
        let core = Arc::clone(&core);
        async move { core.run(accepted).await }
    });
    Box::pin(async move {
        match run.await {
            Ok(Ok(FrameAnswer::Decided(o))) => {
                let d = convert::outcome_to_json(&o, &core.model().names);
                Message::Text(serde_json::to_string(&d).unwrap_or_default().into())
            }
            Ok(Ok(FrameAnswer::Dropped(d))) => error_text("frame_dropped", d.to_string()),
            Ok(Err(e)) => error_from(e),
            Err(e) => error_text("internal", format!("a frame's run failed: {e}")),
        }
    })
}

/// Messages are read while earlier frames run, so a frame that arrives while the session is
/// busy can overtake the one waiting (latest frame wins, as on gRPC); replies go out in the
/// order of the messages they answer, a dropped frame's as a `frame_dropped` error (HTTP's 409
/// body).
async fn run(socket: WebSocket, core: Arc<Core>, id: String, mut place: Place) {
    let _open = core.metrics.stream_open("websocket");
    let mut session_ended = false;
    let (mut out, mut inbound) = socket.split();
    let mut pending: Option<(f64, Option<GazePoint>)> = None;
    let mut replies = futures_util::stream::FuturesOrdered::<Reply>::new();
    let mut reading = true;
    while reading || !replies.is_empty() {
        let reply = tokio::select! {
            Some(m) = replies.next(), if !replies.is_empty() => Some(m),
            // Decisions are answered to their frames; only the session's end matters here.
            gone = place.recv(), if !session_ended => {
                if matches!(gone, Err(broadcast::error::RecvError::Closed)) {
                    (session_ended, reading) = (true, false);
                }
                None
            }
            msg = inbound.next(), if reading && replies.len() < STREAM_IN_FLIGHT => {
                match msg {
                    Some(Ok(Message::Close(_))) | Some(Err(_)) | None => reading = false,
                    Some(Ok(msg)) => {
                        if let Some(r) = read(&core, &id, msg, &mut pending).await {
                            replies.push_back(r);
                        }
                    }
                }
                None
            }
        };
        if let Some(m) = reply
            && out.send(m).await.is_err()
        {
            return;
        }
    }
    if session_ended {
        let reason = format!("session {id} ended");
        let _ = out
            .send(Message::Close(Some(CloseFrame {
                code: close_code::NORMAL,
                reason: reason.into(),
            })))
            .await;
    }
}

/// A WebSocket's place among its session's subscribers.
type Place = broadcast::Receiver<Arc<crate::session::FrameOutcome>>;

/// One message from the client: a frame header waits for its image, an image starts its run
/// (its place in the session is taken at once), a gaze batch goes into the buffer. Its reply,
/// if it has one.
async fn read(
    core: &Arc<Core>,
    id: &str,
    msg: Message,
    pending: &mut Option<(f64, Option<GazePoint>)>,
) -> Option<Reply> {
    let at_once = |m: Message| -> Option<Reply> { Some(Box::pin(async move { m })) };
    match msg {
        Message::Text(text) => match parse_text(&text) {
            Ok(StreamMessage::Frame(f)) => {
                *pending = Some((
                    f.timestamp_s,
                    f.gaze
                        .as_ref()
                        .map(|g| convert::gaze_from_json(&g.at(f.timestamp_s)).point),
                ));
                None
            }
            Ok(StreamMessage::Gaze(json::GazeBatch { samples })) => {
                let samples: Vec<_> = samples.iter().map(convert::gaze_from_json).collect();
                let refused = core.push_gaze(id, &samples).await.err();
                refused.and_then(|e| at_once(error_from(e)))
            }
            Err(message) => at_once(error_text("bad_json", message)),
        },
        Message::Binary(image) => match pending.take() {
            None => at_once(error_text(
                "no_frame_header",
                "a binary image must follow a {\"type\":\"frame\"} text message".into(),
            )),
            Some((timestamp_s, gaze)) => {
                let input = FrameInput {
                    timestamp_s,
                    image,
                    gaze,
                };
                match core.accept(id, input) {
                    Ok(accepted) => Some(running(Arc::clone(core), accepted)),
                    Err(e) => at_once(error_from(e)),
                }
            }
        },
        Message::Close(_) | Message::Ping(_) | Message::Pong(_) => None,
    }
}

fn error_from(e: crate::error::Error) -> Message {
    let a = AppError::from(e);
    error_text(a.kind, a.message)
}
