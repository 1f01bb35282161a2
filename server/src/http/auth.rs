//! The HTTP side of the bearer token (`crate::auth`): a middleware in front of every route but
//! the probes.

use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::AppError;
use crate::auth::Token;
use crate::core::Core;

/// The routes open without a token: liveness and readiness probes.
const OPEN_ROUTES: [&str; 2] = ["/healthz", "/readyz"];

/// The HTTP middleware: 401 `unauthorized` (with `WWW-Authenticate: Bearer`) unless the request
/// carries the token, when the server has one.
pub(crate) async fn require_token(
    State(core): State<Arc<Core>>,
    req: Request,
    next: Next,
) -> Response {
    match &core.config.token {
        Some(token)
            if !OPEN_ROUTES.contains(&req.uri().path()) && !bearer_ok(token, req.headers()) =>
        {
            let mut res = AppError::new(
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "this server needs `Authorization: Bearer TOKEN`",
            )
            .into_response();
            res.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            res
        }
        _ => next.run(req).await,
    }
}

fn bearer_ok(token: &Token, headers: &HeaderMap) -> bool {
    token.authorizes(
        headers
            .get(header::AUTHORIZATION)
            .map(HeaderValue::as_bytes),
    )
}
