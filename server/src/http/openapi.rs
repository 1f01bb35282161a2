//! The OpenAPI document, generated from the handlers' annotations (utoipa), served at
//! `/openapi.json` and checked in as `server/openapi.json` (a test keeps the two equal).

use std::sync::Arc;

use axum::Json;
use axum::extract::State;
use gazegate_api::json;
use utoipa::OpenApi;

use crate::core::Core;

/// The API description.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "gazegate",
        description = "The gaze-gate service: detections + gaze -> gate decisions (SPEC section 5)"
    ),
    paths(
        super::routes::detect,
        super::routes::create_session,
        super::routes::get_session,
        super::routes::delete_session,
        super::routes::post_frame,
        super::routes::post_gaze,
        super::routes::models,
        super::routes::healthz,
        super::routes::readyz,
        super::routes::metrics,
    ),
    components(schemas(json::StreamMessage, super::routes::ImageBody))
)]
pub struct ApiDoc;

impl ApiDoc {
    /// The document as pretty JSON (what `server/openapi.json` holds).
    pub fn json() -> String {
        let mut doc = ApiDoc::openapi();
        // The crate version would make the checked-in copy change at every release.
        doc.info.version = "v1".into();
        doc.info.license = None;
        doc.info.contact = None;
        doc.to_pretty_json()
            .expect("the OpenAPI document serializes")
            + "\n"
    }
}

/// `GET /openapi.json`.
pub async fn serve(State(_core): State<Arc<Core>>) -> axum::response::Response {
    use axum::response::IntoResponse;
    let value: serde_json::Value = serde_json::from_str(&ApiDoc::json()).expect("valid JSON");
    Json(value).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_checked_in_document_is_current() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.json");
        let doc = ApiDoc::json();
        if std::env::var_os("GAZEGATE_UPDATE_OPENAPI").is_some() {
            std::fs::write(path, &doc).unwrap();
        }
        let on_disk = std::fs::read_to_string(path).unwrap_or_default();
        assert!(
            on_disk == doc,
            "server/openapi.json is stale: run GAZEGATE_UPDATE_OPENAPI=1 cargo test -p gazegate-server"
        );
        for route in ["/v1/detect", "/v1/sessions/{id}/frames", "/readyz"] {
            assert!(doc.contains(route), "{route}");
        }
    }
}
