//! One error type for every HTTP answer that is not a success: a status code plus a JSON
//! [`ErrorBody`] naming the problem (axum's `error-handling` example). Overload and capacity
//! answers carry `Retry-After`.

use axum::extract::rejection::{BytesRejection, JsonRejection, QueryRejection};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use gazegate_api::json::ErrorBody;

use crate::error::Error;

/// An HTTP error answer.
#[derive(Debug, Clone, PartialEq)]
pub struct AppError {
    /// Status code.
    pub status: StatusCode,
    /// Machine-readable kind.
    pub kind: &'static str,
    /// What was wrong.
    pub message: String,
    /// Seconds for `Retry-After`.
    pub retry_after_s: Option<u64>,
}

impl AppError {
    /// A new error.
    pub fn new(status: StatusCode, kind: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            kind,
            message: message.into(),
            retry_after_s: None,
        }
    }

    fn retry(mut self, s: u64) -> Self {
        self.retry_after_s = Some(s);
        self
    }
}

impl From<Error> for AppError {
    fn from(e: Error) -> Self {
        let message = e.to_string();
        match e {
            Error::Config { .. } | Error::ConfigFile { .. } => Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid_parameter",
                message,
            ),
            Error::Image(_) => Self::new(StatusCode::BAD_REQUEST, "bad_image", message),
            Error::ImageTooLarge { .. } => {
                Self::new(StatusCode::PAYLOAD_TOO_LARGE, "image_too_large", message)
            }
            Error::TooManySamples { .. } => {
                Self::new(StatusCode::PAYLOAD_TOO_LARGE, "too_many_samples", message)
            }
            Error::TimestampOutOfWindow { .. } => Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "timestamp_out_of_window",
                message,
            ),
            Error::TimestampOutOfRange { .. } => Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "timestamp_out_of_range",
                message,
            ),
            Error::TooManySubscribers { .. } => Self::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "too_many_subscribers",
                message,
            )
            .retry(5),
            Error::UnknownSession(_) => {
                Self::new(StatusCode::NOT_FOUND, "unknown_session", message)
            }
            Error::TooManySessions { .. } => Self::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "too_many_sessions",
                message,
            )
            .retry(5),
            Error::Overloaded { .. } => {
                Self::new(StatusCode::SERVICE_UNAVAILABLE, "overloaded", message).retry(1)
            }
            Error::Timeout { .. } => Self::new(StatusCode::GATEWAY_TIMEOUT, "timeout", message),
            // Not the client's fault, and no use retrying: a newer frame is (or was) answered.
            Error::FrameDropped(_) => Self::new(StatusCode::CONFLICT, "frame_dropped", message),
            Error::ShuttingDown => {
                Self::new(StatusCode::SERVICE_UNAVAILABLE, "shutting_down", message).retry(1)
            }
            Error::DetectorUnavailable(_) => Self::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "detector_unavailable",
                message,
            )
            .retry(1),
            Error::DetectorTimeout(_) => {
                Self::new(StatusCode::GATEWAY_TIMEOUT, "detector_timeout", message)
            }
            Error::Detector(_) | Error::Panicked(_) | Error::Io { .. } => {
                Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
            }
        }
    }
}

impl From<JsonRejection> for AppError {
    fn from(r: JsonRejection) -> Self {
        let kind = match r.status() {
            StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
            StatusCode::PAYLOAD_TOO_LARGE => "body_too_large",
            _ => "bad_json",
        };
        Self::new(r.status(), kind, r.body_text())
    }
}

impl From<BytesRejection> for AppError {
    fn from(r: BytesRejection) -> Self {
        let kind = if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
            "body_too_large"
        } else {
            "bad_body"
        };
        Self::new(r.status(), kind, r.body_text())
    }
}

impl From<QueryRejection> for AppError {
    fn from(r: QueryRejection) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad_query", r.body_text())
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: self.kind.to_string(),
            message: self.message,
        };
        let mut res = (self.status, axum::Json(body)).into_response();
        if let Some(s) = self.retry_after_s {
            res.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        res
    }
}
