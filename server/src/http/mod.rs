//! The HTTP JSON API and WebSocket stream (axum).
//!
//! | route | what |
//! |---|---|
//! | `POST /v1/detect` | JPEG/PNG body -> detections |
//! | `POST /v1/sessions` | gate parameters (JSON, all optional) -> session (201) |
//! | `GET /v1/sessions/{id}` | parameters and state |
//! | `DELETE /v1/sessions/{id}` | end it (204) |
//! | `POST /v1/sessions/{id}/frames?timestamp_s=T[&gaze_x=X&gaze_y=Y&gaze_units=normalized\|pixels]` | JPEG/PNG body -> decision (409 `frame_dropped` for a frame the session dropped) |
//! | `POST /v1/sessions/{id}/gaze` | `{"samples": [...]}` -> accepted count |
//! | `GET /v1/models` | model names, imgsz, metadata |
//! | `GET /v1/sessions/{id}/stream` | WebSocket: text frame header + binary image -> decision |
//! | `GET /healthz`, `/readyz`, `/metrics`, `/openapi.json` | liveness, readiness (model warmed), Prometheus, OpenAPI |
//!
//! The frame's timestamp and gaze may also come as headers `x-timestamp-s`, `x-gaze-x`,
//! `x-gaze-y`, `x-gaze-units` (the query wins).

mod auth;
mod error;
mod openapi;
mod routes;
mod ws;

use std::sync::Arc;
use std::time::Instant;

use axum::Router;
use axum::body::Body;
use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::StatusCode;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};

pub use error::AppError;
pub use openapi::ApiDoc;

use crate::core::Core;

/// The router of the HTTP API over `core`.
pub fn router(core: Arc<Core>) -> Router {
    let limit = core.config.max_body_bytes;
    Router::new()
        .route("/v1/detect", post(routes::detect))
        .route("/v1/sessions", post(routes::create_session))
        .route(
            "/v1/sessions/{id}",
            get(routes::get_session).delete(routes::delete_session),
        )
        .route("/v1/sessions/{id}/frames", post(routes::post_frame))
        .route("/v1/sessions/{id}/gaze", post(routes::post_gaze))
        .route("/v1/sessions/{id}/stream", get(ws::stream))
        .route("/v1/models", get(routes::models))
        .route("/healthz", get(routes::healthz))
        .route("/readyz", get(routes::readyz))
        .route("/metrics", get(routes::metrics))
        .route("/openapi.json", get(openapi::serve))
        .fallback(routes::not_found)
        .method_not_allowed_fallback(routes::method_not_allowed)
        .layer(axum::middleware::from_fn_with_state(
            Arc::clone(&core),
            read_body,
        ))
        // Outside `read_body`: a caller without the token has no body read.
        .layer(axum::middleware::from_fn_with_state(
            Arc::clone(&core),
            auth::require_token,
        ))
        .layer(axum::middleware::from_fn_with_state(
            Arc::clone(&core),
            track,
        ))
        .layer(DefaultBodyLimit::max(limit))
        .with_state(core)
}

/// The router of a connection taken past a full `http_limits.max_connections`: the probes
/// answer, anything else is 503 `connections_full` (Retry-After 1).
pub fn probe_router(core: Arc<Core>) -> Router {
    let max = core.config.http_limits.max_connections;
    let full = move |uri: axum::http::Uri| async move {
        let mut e = AppError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "connections_full",
            format!(
                "all http_limits.max_connections = {max} connections are open; this one answers only /healthz and /readyz ({} asked)",
                uri.path()
            ),
        );
        e.retry_after_s = Some(1);
        e
    };
    Router::new()
        .route("/healthz", get(routes::healthz))
        .route("/readyz", get(routes::readyz))
        .fallback(full)
        .method_not_allowed_fallback(full)
        .with_state(core)
}

/// Request latency by route template and status.
async fn track(State(core): State<Arc<Core>>, req: Request, next: Next) -> Response {
    let t0 = Instant::now();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched", |m| m.as_str())
        .to_string();
    let res = next.run(req).await;
    core.metrics.request(
        "http",
        &route,
        res.status().as_str(),
        t0.elapsed().as_secs_f64(),
    );
    res
}

/// Read the whole body within `http_limits.body_timeout_ms` and `max_body_bytes` before the
/// handler runs: a client that sends its body a byte at a time gets 408 instead of holding a
/// connection and a handler for ever.
async fn read_body(State(core): State<Arc<Core>>, req: Request, next: Next) -> Response {
    let (parts, body) = req.into_parts();
    let limits = &core.config.http_limits;
    let bytes = match tokio::time::timeout(
        limits.body_timeout(),
        axum::body::to_bytes(body, core.config.max_body_bytes),
    )
    .await
    {
        Ok(Ok(bytes)) => bytes,
        Ok(Err(e)) => return body_error(e, core.config.max_body_bytes).into_response(),
        Err(_) => {
            let message = format!(
                "the request body did not arrive within http_limits.body_timeout_ms = {} ms",
                limits.body_timeout_ms
            );
            return AppError::new(StatusCode::REQUEST_TIMEOUT, "body_timeout", message)
                .into_response();
        }
    };
    next.run(Request::from_parts(parts, Body::from(bytes)))
        .await
}

/// A body that could not be read: too large (413), or cut off (400).
fn body_error(e: axum::Error, limit: usize) -> AppError {
    let source = e.into_inner();
    if source
        .downcast_ref::<http_body_util::LengthLimitError>()
        .is_some()
    {
        return AppError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "body_too_large",
            format!("the request body exceeds the length limit max_body_bytes = {limit} bytes"),
        );
    }
    AppError::new(
        StatusCode::BAD_REQUEST,
        "bad_body",
        format!("the request body could not be read: {source}"),
    )
}
