//! HTTP handlers: parse, call [`Core`], map the answer.

use std::sync::Arc;

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, JsonRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::IntoResponse;
use gazegate_api::json;
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

use super::AppError;
use crate::convert;
use crate::core::{Core, FrameAnswer, FrameInput};
use crate::gate::{GazePoint, GazeUnits};

/// A binary image body.
#[derive(ToSchema)]
#[schema(value_type = String, format = Binary)]
pub struct ImageBody(#[allow(dead_code)] Vec<u8>);

type Res<T> = Result<T, AppError>;

/// A JSON body as `T`, refused unless every struct in it is a JSON object: serde takes an
/// array for a struct's fields in order, so `[1, 2]` would create a session. In this API's
/// bodies an array holds only objects (gaze samples), so the rule is the top is an object and
/// every array holds objects alone.
pub(crate) fn json_object<T: serde::de::DeserializeOwned>(
    body: Result<Json<serde_json::Value>, JsonRejection>,
) -> Res<T> {
    let Json(value) = body?;
    if let Err(message) = objects_only(&value) {
        return Err(AppError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "not_an_object",
            message,
        ));
    }
    serde_path_to_error::deserialize(value).map_err(|e| {
        AppError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "bad_json",
            format!("Failed to deserialize the JSON body into the target type: {e}"),
        )
    })
}

/// Whether `value` is an object whose arrays (at any depth) hold only objects; else where not.
pub(crate) fn objects_only(value: &serde_json::Value) -> Result<(), String> {
    use serde_json::Value;
    fn kind(v: &Value) -> &'static str {
        match v {
            Value::Null => "null",
            Value::Bool(_) => "a boolean",
            Value::Number(_) => "a number",
            Value::String(_) => "a string",
            Value::Array(_) => "an array",
            Value::Object(_) => "an object",
        }
    }
    fn walk(v: &Value, path: &str) -> Result<(), String> {
        match v {
            Value::Object(m) => m
                .iter()
                .try_for_each(|(k, v)| walk(v, &format!("{path}.{k}"))),
            Value::Array(items) => items.iter().enumerate().try_for_each(|(i, v)| {
                let at = format!("{path}[{i}]");
                if v.is_object() {
                    walk(v, &at)
                } else {
                    Err(format!(
                        "{}: {} where an object is expected (fields go by name, not by position)",
                        at.trim_start_matches('.'),
                        kind(v)
                    ))
                }
            }),
            _ => Ok(()),
        }
    }
    if !value.is_object() {
        return Err(format!(
            "the body is {}, not a JSON object (fields go by name, not by position)",
            kind(value)
        ));
    }
    walk(value, "")
}

/// Refuse bodies that do not say they are images (a missing type is accepted).
fn require_image(headers: &HeaderMap) -> Res<()> {
    let Some(ct) = headers.get(header::CONTENT_TYPE) else {
        return Ok(());
    };
    let ct = ct
        .to_str()
        .unwrap_or("")
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    if matches!(
        ct.as_str(),
        "image/jpeg" | "image/png" | "application/octet-stream"
    ) {
        Ok(())
    } else {
        Err(AppError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            format!("content-type {ct:?}: send image/jpeg or image/png"),
        ))
    }
}

/// Detections in one image.
#[utoipa::path(post, path = "/v1/detect", tag = "detect",
    request_body(content = ImageBody, content_type = "image/jpeg", description = "A JPEG or PNG image"),
    responses(
        (status = 200, description = "Detections", body = json::DetectResponse),
        (status = 400, description = "Not a JPEG / PNG image", body = json::ErrorBody),
        (status = 413, description = "Body too large, or the image declares more than max_image_pixels", body = json::ErrorBody),
        (status = 415, description = "Wrong content type", body = json::ErrorBody),
        (status = 503, description = "Overloaded (Retry-After)", body = json::ErrorBody),
    ))]
pub async fn detect(
    State(core): State<Arc<Core>>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Res<Json<json::DetectResponse>> {
    require_image(&headers)?;
    let d = core.detect(body?).await?;
    Ok(Json(json::DetectResponse {
        detections: convert::detections_to_json(&d.detections, &core.model().names),
        image_width: d.width,
        image_height: d.height,
        latency_ms: d.latency_ms,
    }))
}

/// A new gate session.
#[utoipa::path(post, path = "/v1/sessions", tag = "sessions",
    request_body(content = json::GateParams, description = "Gate parameters; absent fields take the defaults"),
    responses(
        (status = 201, description = "Created", body = json::SessionInfo),
        (status = 400, description = "Malformed JSON", body = json::ErrorBody),
        (status = 422, description = "A parameter out of range, or the body not a JSON object (not_an_object)", body = json::ErrorBody),
        (status = 503, description = "Too many sessions (Retry-After)", body = json::ErrorBody),
    ))]
pub async fn create_session(
    State(core): State<Arc<Core>>,
    body: Result<Json<serde_json::Value>, JsonRejection>,
) -> Res<impl IntoResponse> {
    let params: json::GateParams = json_object(body)?;
    let config = convert::config_from_json(&core.config.gate, &params)?;
    let s = core.create_session(config, params.frame_policy)?;
    let snap = core.snapshot(&s.id).await?;
    Ok((StatusCode::CREATED, Json(convert::snapshot_to_json(&snap))))
}

/// A session's parameters and state.
#[utoipa::path(get, path = "/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 200, description = "The session", body = json::SessionInfo),
        (status = 404, description = "Unknown session", body = json::ErrorBody),
    ))]
pub async fn get_session(
    State(core): State<Arc<Core>>,
    Path(id): Path<String>,
) -> Res<Json<json::SessionInfo>> {
    Ok(Json(convert::snapshot_to_json(&core.snapshot(&id).await?)))
}

/// End a session.
#[utoipa::path(delete, path = "/v1/sessions/{id}", tag = "sessions",
    params(("id" = String, Path, description = "Session id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "Unknown session", body = json::ErrorBody),
    ))]
pub async fn delete_session(
    State(core): State<Arc<Core>>,
    Path(id): Path<String>,
) -> Res<StatusCode> {
    core.delete_session(&id)?;
    Ok(StatusCode::NO_CONTENT)
}

/// Frame time and gaze of `POST /v1/sessions/{id}/frames`.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct FrameQuery {
    /// The frame's capture time, seconds on the glasses' clock (or header `x-timestamp-s`).
    pub timestamp_s: Option<f64>,
    /// Gaze x carried by the frame (or header `x-gaze-x`); omit for the buffered gaze.
    pub gaze_x: Option<f64>,
    /// Gaze y (or header `x-gaze-y`).
    pub gaze_y: Option<f64>,
    /// `normalized` (default) or `pixels` (or header `x-gaze-units`).
    pub gaze_units: Option<json::GazeUnits>,
}

fn header_f64(headers: &HeaderMap, name: &'static str) -> Res<Option<f64>> {
    let Some(v) = headers.get(name) else {
        return Ok(None);
    };
    let text = v.to_str().unwrap_or("");
    text.trim().parse::<f64>().map(Some).map_err(|_| {
        AppError::new(
            StatusCode::BAD_REQUEST,
            "bad_header",
            format!("header {name}: {text:?} is not a number"),
        )
    })
}

fn frame_input(q: FrameQuery, headers: &HeaderMap, image: Bytes) -> Res<FrameInput> {
    let timestamp_s = match q.timestamp_s {
        Some(t) => t,
        None => header_f64(headers, "x-timestamp-s")?.ok_or_else(|| {
            AppError::new(
                StatusCode::BAD_REQUEST,
                "missing_timestamp",
                "timestamp_s: give the frame time in the query or header x-timestamp-s",
            )
        })?,
    };
    if !timestamp_s.is_finite() {
        return Err(AppError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_parameter",
            format!("timestamp_s: {timestamp_s} is not a time"),
        ));
    }
    let gx = match q.gaze_x {
        Some(x) => Some(x),
        None => header_f64(headers, "x-gaze-x")?,
    };
    let gy = match q.gaze_y {
        Some(y) => Some(y),
        None => header_f64(headers, "x-gaze-y")?,
    };
    let units = match q.gaze_units {
        Some(u) => u,
        None => match headers
            .get("x-gaze-units")
            .map(|v| v.to_str().unwrap_or(""))
        {
            None => json::GazeUnits::Normalized,
            Some("normalized") => json::GazeUnits::Normalized,
            Some("pixels") => json::GazeUnits::Pixels,
            Some(other) => {
                return Err(AppError::new(
                    StatusCode::BAD_REQUEST,
                    "bad_header",
                    format!("header x-gaze-units: {other:?} is not normalized or pixels"),
                ));
            }
        },
    };
    let gaze = match (gx, gy) {
        (None, None) => None,
        (Some(x), Some(y)) => {
            // A client with no gaze for this frame omits it; a NaN on the wire is a bug.
            for (name, v) in [("gaze_x", x), ("gaze_y", y)] {
                if !v.is_finite() {
                    return Err(AppError::new(
                        StatusCode::UNPROCESSABLE_ENTITY,
                        "invalid_gaze",
                        format!(
                            "{name}: {v} is not a gaze coordinate (omit gaze_x and gaze_y for a missing sample)"
                        ),
                    ));
                }
            }
            let units = match units {
                json::GazeUnits::Normalized => GazeUnits::Normalized,
                json::GazeUnits::Pixels => GazeUnits::Pixels,
            };
            Some(GazePoint { x, y, units })
        }
        _ => {
            return Err(AppError::new(
                StatusCode::BAD_REQUEST,
                "invalid_gaze",
                "gaze_x and gaze_y: give both or neither",
            ));
        }
    };
    Ok(FrameInput {
        timestamp_s,
        image,
        gaze,
    })
}

/// One frame through the session's gate.
#[utoipa::path(post, path = "/v1/sessions/{id}/frames", tag = "sessions",
    params(("id" = String, Path, description = "Session id"), FrameQuery),
    request_body(content = ImageBody, content_type = "image/jpeg", description = "The scene frame, JPEG or PNG"),
    responses(
        (status = 200, description = "The gate's decision", body = json::FrameDecision),
        (status = 400, description = "Bad image, timestamp or gaze", body = json::ErrorBody),
        (status = 404, description = "Unknown session", body = json::ErrorBody),
        (status = 409, description = "Dropped unanswered: a newer frame of the session came before its turn, or it was older than max_frame_age_ms when inference would start (frame_dropped)", body = json::ErrorBody),
        (status = 413, description = "Body too large, or the image declares more than max_image_pixels", body = json::ErrorBody),
        (status = 415, description = "Wrong content type", body = json::ErrorBody),
        (status = 422, description = "NaN gaze or timestamp, or a timestamp outside the session's clock window (timestamp_out_of_window) or beyond 1e10 s (timestamp_out_of_range)", body = json::ErrorBody),
        (status = 503, description = "Overloaded (Retry-After)", body = json::ErrorBody),
        (status = 504, description = "Timed out", body = json::ErrorBody),
    ))]
pub async fn post_frame(
    State(core): State<Arc<Core>>,
    Path(id): Path<String>,
    query: Result<Query<FrameQuery>, QueryRejection>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Res<Json<json::FrameDecision>> {
    let Query(q) = query?;
    require_image(&headers)?;
    let input = frame_input(q, &headers, body?)?;
    match core.frame(&id, input).await? {
        FrameAnswer::Decided(outcome) => Ok(Json(convert::outcome_to_json(
            &outcome,
            &core.model().names,
        ))),
        // Not the client's fault, and no use retrying: a newer frame is (or was) answered.
        FrameAnswer::Dropped(d) => Err(AppError::new(
            StatusCode::CONFLICT,
            "frame_dropped",
            d.to_string(),
        )),
    }
}

/// Gaze samples for the session's buffer.
#[utoipa::path(post, path = "/v1/sessions/{id}/gaze", tag = "sessions",
    params(("id" = String, Path, description = "Session id")),
    request_body(content = json::GazeBatch),
    responses(
        (status = 200, description = "Accepted", body = json::GazeAccepted),
        (status = 400, description = "Malformed JSON", body = json::ErrorBody),
        (status = 404, description = "Unknown session", body = json::ErrorBody),
        (status = 413, description = "More samples than max_gaze_per_request", body = json::ErrorBody),
        (status = 422, description = "Not a JSON object of objects (not_an_object), or a sample's time outside the session's clock window (timestamp_out_of_window) or beyond 1e10 s (timestamp_out_of_range)", body = json::ErrorBody),
    ))]
pub async fn post_gaze(
    State(core): State<Arc<Core>>,
    Path(id): Path<String>,
    body: Result<Json<serde_json::Value>, JsonRejection>,
) -> Res<Json<json::GazeAccepted>> {
    let batch: json::GazeBatch = json_object(body)?;
    let samples: Vec<_> = batch.samples.iter().map(convert::gaze_from_json).collect();
    let (accepted, buffered) = core.push_gaze(&id, &samples).await?;
    Ok(Json(json::GazeAccepted { accepted, buffered }))
}

/// The models served.
#[utoipa::path(get, path = "/v1/models", tag = "models", responses((status = 200, description = "Models", body = json::ModelList)))]
pub async fn models(State(core): State<Arc<Core>>) -> Json<json::ModelList> {
    let m = core.model();
    Json(json::ModelList {
        models: vec![json::ModelInfo {
            name: m.name.clone(),
            imgsz: m.imgsz,
            input_width: m.input_size.0,
            input_height: m.input_size.1,
            names: m.names.clone(),
            stride: m.stride,
            metadata: m.metadata.clone(),
        }],
    })
}

/// Liveness.
#[utoipa::path(get, path = "/healthz", tag = "ops", responses((status = 200, description = "Alive")))]
pub async fn healthz() -> &'static str {
    "ok\n"
}

/// Readiness: the model is loaded and warmed, some instance of it is serving and, for a remote
/// detector, its inference server is ready; the body says how many instances
/// (`ready: 2 of 2 model instances live`).
#[utoipa::path(get, path = "/readyz", tag = "ops", responses(
    (status = 200, description = "Ready, with the live instance count"),
    (status = 503, description = "Warming up, no model instance live, or the remote inference server not ready", body = json::ErrorBody),
))]
pub async fn readyz(State(core): State<Arc<Core>>) -> Res<String> {
    let (live, started) = (
        core.scheduler.instances(),
        core.scheduler.instances_started(),
    );
    if !core.is_ready() {
        return Err(AppError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "not_ready",
            "the model is warming up",
        ));
    }
    if live == 0 {
        return Err(AppError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "no_instances",
            format!("0 of {started} model instances live"),
        ));
    }
    if let Err(why) = core.scheduler.remote_ready() {
        return Err(AppError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "detector_unavailable",
            why,
        ));
    }
    Ok(format!("ready: {live} of {started} model instances live\n"))
}

/// Prometheus text exposition.
#[utoipa::path(get, path = "/metrics", tag = "ops", responses((status = 200, description = "Prometheus text", content_type = "text/plain")))]
pub async fn metrics(State(core): State<Arc<Core>>) -> impl IntoResponse {
    core.metrics.queue_depth.set(core.scheduler.queued() as i64);
    core.metrics
        .instances_live
        .set(core.scheduler.instances() as i64);
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        core.metrics.render(),
    )
}

/// Unknown routes get a JSON 404 too, naming what was asked for.
pub async fn not_found(method: axum::http::Method, uri: axum::http::Uri) -> AppError {
    AppError::new(
        StatusCode::NOT_FOUND,
        "not_found",
        format!("no route {method} {}", uri.path()),
    )
}

/// A known route asked with the wrong method: a JSON 405.
pub async fn method_not_allowed(method: axum::http::Method, uri: axum::http::Uri) -> AppError {
    AppError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{} does not take {method}", uri.path()),
    )
}
