//! Fuzzing the HTTP side's parsing of untrusted requests (issue 19, item 7): query strings, the
//! headers the routes read (`x-timestamp-s`, `x-gaze-*`, `content-type`, `authorization`), paths
//! and JSON bodies, sent to the real router in process (`tower::ServiceExt::oneshot`, no sockets).
//! Every answer must be a success or a 4xx with a JSON error body (503 only for overload), never a
//! panic, a 500 or a hang. The detector finds nothing: the parsing is what is under test.

use std::sync::Arc;
use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, Response};
use gazegate_server::{Core, ServerConfig, Token};

mod support;
use http_body_util::BodyExt;
use proptest::prelude::*;
use support::FINDS_NOTHING;
use tower::ServiceExt;

const TOKEN: &str = "0123456789abcdef0123";

/// The frame route's query keys, a near miss and an empty one.
const QUERY_KEYS: &[&str] = &[
    "timestamp_s",
    "gaze_x",
    "gaze_y",
    "gaze_units",
    "gaze_timestamp_s",
    "x",
    "",
];

/// One runtime and one warmed core, with a token, and a session the cases post into.
struct Fixture {
    rt: tokio::runtime::Runtime,
    core: Arc<Core>,
    session: String,
    png: Vec<u8>,
}

fn fixture() -> &'static Fixture {
    static F: std::sync::OnceLock<Fixture> = std::sync::OnceLock::new();
    F.get_or_init(|| {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let mut config = ServerConfig {
            token: Some(Token::new(TOKEN).unwrap()),
            warmup_runs: 1,
            ..Default::default()
        };
        config.sessions.max_sessions = 100_000;
        let core = Core::new(config, vec![Box::new(FINDS_NOTHING)]).unwrap();
        rt.block_on(core.warm_up()).unwrap();
        let mut png = Vec::new();
        image::RgbImage::new(32, 24)
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let fx = Fixture {
            rt,
            core,
            session: String::new(),
            png,
        };
        let create = Request::post("/v1/sessions")
            .header("authorization", format!("Bearer {TOKEN}"))
            .header("content-type", "application/json");
        let (status, body) = fx.send(create.body(Body::from("{}")).unwrap());
        assert_eq!(status, 201, "{body}");
        let session = serde_json::from_str::<serde_json::Value>(&body).unwrap()["session_id"]
            .as_str()
            .unwrap()
            .to_string();
        Fixture { session, ..fx }
    })
}

impl Fixture {
    /// Send one request to a fresh router; the status and the body as text.
    fn send(&self, req: Request<Body>) -> (u16, String) {
        let router = gazegate_server::http::router(Arc::clone(&self.core));
        self.rt.block_on(async {
            let res: Response<Body> =
                tokio::time::timeout(Duration::from_secs(10), router.oneshot(req))
                    .await
                    .expect("answered within 10 s")
                    .unwrap();
            let status = res.status().as_u16();
            let bytes = res.into_body().collect().await.unwrap().to_bytes();
            (status, String::from_utf8_lossy(&bytes).into_owned())
        })
    }
}

/// A success, or a refusal that says why in the service's JSON error shape.
fn answered_well(status: u16, body: &str, what: &str) -> Result<(), TestCaseError> {
    prop_assert!(status < 500 || status == 503, "{what}: {status} {body}");
    if status >= 400 {
        let v: serde_json::Value = serde_json::from_str(body).map_err(|e| {
            TestCaseError::fail(format!("{what}: {status} body is not JSON ({e}): {body}"))
        })?;
        prop_assert!(
            v["error"].is_string() && v["message"].is_string(),
            "{what}: {status} {body}"
        );
    }
    Ok(())
}

/// Text for a query value or header: hostile fields, percent escapes and arbitrary characters.
fn field() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => gazegate_fuzz::hostile(),
        2 => "(%[0-9A-Fa-f]{0,2}|[&=+;#?/ a-z0-9.-]){0,40}",
        1 => "\\PC{0,40}",
    ]
}

fn percent_encode(s: &str) -> String {
    s.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b"-._~%&=+".contains(&b) {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

proptest! {
    #![proptest_config(gazegate_fuzz::config())]

    /// `POST /v1/sessions/{id}/frames?...` with any query: names and values drawn from the
    /// route's own keys and hostile text, raw or percent-encoded.
    #[test]
    fn frame_queries(pairs in prop::collection::vec((prop::sample::select(QUERY_KEYS), field()), 0..6), raw in any::<bool>()) {
        let fx = fixture();
        let query: Vec<String> = pairs.iter().map(|(k, v)| format!("{k}={}", if raw { v.replace(' ', "+") } else { percent_encode(v) })).collect();
        let uri = format!("/v1/sessions/{}/frames?{}", fx.session, query.join("&"));
        let Ok(req) = Request::post(uri.as_str()).header("authorization", format!("Bearer {TOKEN}")).header("content-type", "image/png").body(Body::from(fx.png.clone())) else {
            return Ok(()); // not a URI a client could send
        };
        let (status, body) = fx.send(req);
        answered_well(status, &body, &uri)?;
    }

    /// The headers the routes read, with hostile values, on the frame and detect routes.
    #[test]
    fn headers(timestamp in field(), gaze in field(), units in field(), content_type in field(), auth in field(), route in 0usize..3) {
        let fx = fixture();
        let path = [format!("/v1/sessions/{}/frames", fx.session), "/v1/detect".into(), "/v1/sessions".into()][route].clone();
        let mut req = Request::post(path.as_str());
        let headers = [("x-timestamp-s", &timestamp), ("x-gaze-x", &gaze), ("x-gaze-y", &gaze), ("x-gaze-units", &units), ("content-type", &content_type), ("authorization", &auth)];
        for (name, value) in headers {
            if axum::http::HeaderValue::from_str(value).is_ok() {
                req = req.header(name, value.as_str());
            }
        }
        let (status, body) = fx.send(req.body(Body::from(fx.png.clone())).unwrap());
        answered_well(status, &body, &format!("{path} x-timestamp-s={timestamp:?} content-type={content_type:?} authorization={auth:?}"))?;
    }

    /// Any path under the API, including the session id segment.
    #[test]
    fn paths(segments in prop::collection::vec("(%[0-9A-Fa-f]{2}|[a-zA-Z0-9._~-]|\\.\\.){0,24}", 0..5), method in 0usize..3) {
        let fx = fixture();
        let uri = format!("/v1/{}", segments.join("/"));
        let m = [axum::http::Method::GET, axum::http::Method::POST, axum::http::Method::DELETE][method].clone();
        let Ok(req) = Request::builder().method(m).uri(uri.as_str()).header("authorization", format!("Bearer {TOKEN}")).body(Body::from("{}")) else {
            return Ok(());
        };
        let (status, body) = fx.send(req);
        answered_well(status, &body, &uri)?;
    }

    /// JSON bodies of the session and gaze routes: arbitrary bytes and mutated valid documents.
    #[test]
    fn json_bodies(body in prop_oneof![
        gazegate_fuzz::noise(512),
        gazegate_fuzz::mutated_json(serde_json::json!({"samples": [{"timestamp_s": 0.5, "x": 0.5, "y": 0.5, "units": "normalized"}]})).prop_map(String::into_bytes),
        gazegate_fuzz::mutated_json(serde_json::json!({"n_on": 4, "rho_on": 0.75, "n_off": 4, "rho_off": 0.75, "margin_px": 4.0, "sync_tolerance_ms": 20.0})).prop_map(String::into_bytes),
    ], route in 0usize..2) {
        let fx = fixture();
        let path = [format!("/v1/sessions/{}/gaze", fx.session), "/v1/sessions".into()][route].clone();
        let req = Request::post(path.as_str()).header("authorization", format!("Bearer {TOKEN}")).header("content-type", "application/json").body(Body::from(body)).unwrap();
        let (status, text) = fx.send(req);
        answered_well(status, &text, &path)?;
    }
}
