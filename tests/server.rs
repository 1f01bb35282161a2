//! The gaze-gate service end to end: a real server on 127.0.0.1 (port 0) with the real ONNX
//! Runtime detector on a freshly exported model, driven over HTTP, WebSocket and gRPC and by the
//! controller's gRPC client. The shared set-up is in `support/service.rs`.

use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient};
use tokio_tungstenite::tungstenite::{self, Message};

#[path = "support/service.rs"]
pub(crate) mod support;

use crate::util::{gazegate_in as gazegate, stderr, stdout};
use support::*;

#[test]
fn http_frames_drive_the_gate_exactly_like_the_library_gate() {
    let rt = runtime();
    let server = start(&rt, test_config());
    let addr = server.http_addr();
    assert_eq!(http(addr, "GET", "/healthz", None, b"").status, 200);
    assert_eq!(http(addr, "GET", "/readyz", None, b"").status, 200);
    let models = http(addr, "GET", "/v1/models", None, b"").json();
    assert_eq!(
        models["models"][0]["names"],
        serde_json::json!(["box-grasped", "box-not-grasped"])
    );
    assert_eq!(models["models"][0]["imgsz"], 64);
    assert_eq!(
        (
            &models["models"][0]["input_width"],
            &models["models"][0]["input_height"]
        ),
        (&serde_json::json!(64), &serde_json::json!(64))
    );

    let (png, dets, on, off) = scene(addr);
    let id = http_session(
        addr,
        r#"{"n_on": 3, "n_off": 2, "rho_on": 1.0, "rho_off": 1.0}"#,
    );
    let mut library = LibraryGate::new(3, 2, 1.0, 1.0, &dets);

    // 4 frames looking at the grasped box, 3 at the not-grasped one, one without gaze.
    let mut edges = vec![];
    for (i, gaze) in gaze_plan(on, off).into_iter().enumerate() {
        let t = i as f64 * 0.04;
        let path = match gaze {
            Some((x, y)) => format!(
                "/v1/sessions/{id}/frames?timestamp_s={t}&gaze_x={x}&gaze_y={y}&gaze_units=pixels"
            ),
            None => format!("/v1/sessions/{id}/frames?timestamp_s={t}"),
        };
        let r = http(addr, "POST", &path, Some("image/png"), &png);
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        edges.push(library.check(i, gaze, &r.json()));
    }
    assert_eq!(edges, planned_edges(off.is_some()));
    let falls = u64::from(off.is_some());
    let info = http(addr, "GET", &format!("/v1/sessions/{id}"), None, b"").json();
    assert_eq!(
        (
            info["frames"].as_u64(),
            info["rising_edges"].as_u64(),
            info["falling_edges"].as_u64()
        ),
        (Some(8), Some(1), Some(falls))
    );
    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, b"").body).unwrap();
    for name in [
        "gazegate_gate_edges_total{direction=\"rising\"} 1",
        "gazegate_inference_batch_size_count",
        "route=\"/v1/sessions/{id}/frames\"",
    ] {
        assert!(metrics.contains(name), "{name} not in\n{metrics}");
    }
    assert_eq!(
        http(addr, "DELETE", &format!("/v1/sessions/{id}"), None, b"").status,
        204
    );
    let gone = http(addr, "GET", &format!("/v1/sessions/{id}"), None, b"");
    assert_eq!(
        (gone.status, gone.json()["error"].as_str()),
        (404, Some("unknown_session"))
    );

    // Gaze posted separately pairs with the frame nearest in time (20 ms tolerance).
    let s2 = http_session(addr, "{}");
    let batch = serde_json::json!({"samples": [
        {"timestamp_s": 1.000, "x": on.0 / 96.0, "y": on.1 / 72.0},
        {"timestamp_s": 1.010, "x": null, "y": null},
    ]});
    let g = http(
        addr,
        "POST",
        &format!("/v1/sessions/{s2}/gaze"),
        Some("application/json"),
        batch.to_string().as_bytes(),
    );
    assert_eq!(g.json()["accepted"], 2);
    let near = http(
        addr,
        "POST",
        &format!("/v1/sessions/{s2}/frames?timestamp_s=1.004"),
        Some("image/png"),
        &png,
    )
    .json();
    assert_eq!(
        (near["gaze_status"].as_str(), near["chi_plus"].as_bool()),
        (Some("valid"), Some(true))
    );
    let blink = http(
        addr,
        "POST",
        &format!("/v1/sessions/{s2}/frames?timestamp_s=1.009"),
        Some("image/png"),
        &png,
    )
    .json();
    assert_eq!(
        blink["gaze_status"], "invalid",
        "the missing sample at 1.010 is nearest"
    );
    let far = http(
        addr,
        "POST",
        &format!("/v1/sessions/{s2}/frames?timestamp_s=1.2"),
        Some("image/png"),
        &png,
    )
    .json();
    assert_eq!(far["gaze_status"], "missing");

    // The OpenAPI document served is the checked-in one.
    let served: serde_json::Value = http(addr, "GET", "/openapi.json", None, b"").json();
    let checked_in: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string("server/openapi.json").unwrap()).unwrap();
    assert_eq!(
        served, checked_in,
        "server/openapi.json is stale: GAZEGATE_UPDATE_OPENAPI=1 cargo test -p gazegate-server"
    );
    rt.block_on(server.shutdown());
}

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The next message of the socket, a JSON text.
async fn next_json(ws: &mut Socket) -> serde_json::Value {
    let msg = tokio::time::timeout(Duration::from_secs(20), ws.next())
        .await
        .expect("an answer in time")
        .unwrap()
        .unwrap();
    let Message::Text(text) = msg else {
        panic!("not a text message: {msg:?}")
    };
    serde_json::from_str(text.as_str()).unwrap_or_else(|e| panic!("not JSON ({e}): {text}"))
}

#[test]
fn websocket_frames_drive_the_gate_exactly_like_the_library_gate_and_bad_messages_get_json_errors()
{
    let rt = runtime();
    let server = start(&rt, test_config());
    let addr = server.http_addr();
    let (png, dets, on, off) = scene(addr);
    let id = http_session(
        addr,
        r#"{"n_on": 3, "n_off": 2, "rho_on": 1.0, "rho_off": 1.0}"#,
    );
    let mut library = LibraryGate::new(3, 2, 1.0, 1.0, &dets);
    let plan = gaze_plan(on, off);

    rt.block_on(async {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/v1/sessions/{id}/stream")).await.unwrap();

        // Frames in (a header, then the image), decisions out, the same as the library gate's.
        // The first half of the plan carries pixel gaze in each header; the frames of the
        // second half take theirs from gaze batches sent on the socket.
        let mut edges = vec![];
        for (i, gaze) in plan.iter().enumerate() {
            let t = i as f64 * 0.04;
            let header = match (i < 4, gaze) {
                // A carried gaze gives its own time, or takes the frame's.
                (true, Some((x, y))) if i % 2 == 0 => serde_json::json!({"type": "frame", "timestamp_s": t, "gaze": {"timestamp_s": t, "x": x, "y": y, "units": "pixels"}}),
                (true, Some((x, y))) => serde_json::json!({"type": "frame", "timestamp_s": t, "gaze": {"x": x, "y": y, "units": "pixels"}}),
                (false, Some((x, y))) => {
                    let batch = serde_json::json!({"type": "gaze", "samples": [{"timestamp_s": t - 0.005, "x": x / f64::from(SCENE_W), "y": y / f64::from(SCENE_H)}]});
                    ws.send(Message::Text(batch.to_string().into())).await.unwrap();
                    serde_json::json!({"type": "frame", "timestamp_s": t})
                }
                (_, None) => serde_json::json!({"type": "frame", "timestamp_s": t}),
            };
            ws.send(Message::Text(header.to_string().into())).await.unwrap();
            ws.send(Message::Binary(png.clone().into())).await.unwrap();
            let d = next_json(&mut ws).await;
            assert_eq!(d["session_id"], id.as_str());
            edges.push(library.check(i, *gaze, &d));
        }
        assert_eq!(edges, planned_edges(off.is_some()));

        // Bad messages: a JSON error naming the problem each, and the stream stays open.
        let bad: Vec<(Message, &str, &str)> = vec![
            (Message::Text("{not json".into()), "bad_json", "text message"),
            (Message::Text(r#"{"type":"fly","timestamp_s":1}"#.into()), "bad_json", "fly"),
            (Message::Text(r#"{"type":"frame"}"#.into()), "bad_json", "timestamp_s"),
            // Errors name the field's path.
            (Message::Text(r#"{"type":"frame","timestamp_s":1,"gaze":{"timestamp_s":"soon","x":1,"y":2}}"#.into()), "bad_json", "gaze.timestamp_s: invalid type"),
            (Message::Text(r#"{"type":"gaze","samples":[{"timestamp_s":1,"x":0.5,"y":0.5},{"timestamp_s":1,"x":"left","y":0.5}]}"#.into()), "bad_json", "samples[1].x"),
            (Message::Binary(png.clone().into()), "no_frame_header", "type"),
        ];
        for (msg, kind, names) in bad {
            let shown = format!("{msg:?}");
            ws.send(msg).await.unwrap();
            let e = next_json(&mut ws).await;
            assert_eq!(e["error"], kind, "{shown}: {e}");
            assert!(e["message"].as_str().unwrap().contains(names), "{shown}: {e}");
        }
        ws.send(Message::Text(r#"{"type":"frame","timestamp_s":9.0}"#.into())).await.unwrap();
        ws.send(Message::Binary(b"GIF89a not an image".to_vec().into())).await.unwrap();
        let e = next_json(&mut ws).await;
        assert_eq!(e["error"], "bad_image", "{e}");
        assert!(e["message"].as_str().unwrap().contains("JPEG or PNG"), "{e}");
        // Still serving, and the refused frames did not reach the gate.
        ws.send(Message::Text(r#"{"type":"frame","timestamp_s":10.0}"#.into())).await.unwrap();
        ws.send(Message::Binary(png.clone().into())).await.unwrap();
        let d = next_json(&mut ws).await;
        assert_eq!((d["frame_index"].as_u64(), d["gaze_status"].as_str()), (Some(plan.len() as u64), Some("missing")), "{d}");
        ws.close(None).await.unwrap();

        // An unknown session is refused before the upgrade, with a JSON 404.
        match tokio_tungstenite::connect_async(format!("ws://{addr}/v1/sessions/nope/stream")).await {
            Err(tungstenite::Error::Http(res)) => {
                assert_eq!(res.status(), 404);
                let body: serde_json::Value = serde_json::from_slice(res.body().as_deref().unwrap()).unwrap();
                assert_eq!(body["error"], "unknown_session", "{body}");
                assert!(body["message"].as_str().unwrap().contains("nope"), "{body}");
            }
            Err(e) => panic!("expected a 404 for an unknown session, got {e}"),
            Ok(_) => panic!("connected to an unknown session"),
        }
    });
    // A plain GET of the stream route (no upgrade) is a JSON 4xx too.
    let plain = http(addr, "GET", &format!("/v1/sessions/{id}/stream"), None, b"");
    assert!((400..500).contains(&plain.status), "{}", plain.status);
    assert_eq!(plain.json()["error"], "not_a_websocket");
    // The HTTP routes name the field's path the same way.
    let bad = http(
        addr,
        "POST",
        &format!("/v1/sessions/{id}/gaze"),
        Some("application/json"),
        br#"{"samples":[{"timestamp_s":1,"x":"left","y":0.5}]}"#,
    );
    assert!(
        (400..500).contains(&bad.status) && bad.json()["error"] == "bad_json",
        "{} {}",
        bad.status,
        bad.json()
    );
    assert!(
        bad.json()["message"]
            .as_str()
            .unwrap()
            .contains("samples[0].x"),
        "{}",
        bad.json()
    );
    let info = http(addr, "GET", &format!("/v1/sessions/{id}"), None, b"").json();
    assert_eq!(
        info["frames"].as_u64(),
        Some(plan.len() as u64 + 1),
        "{info}"
    );
    rt.block_on(server.shutdown());
}

#[test]
fn bad_requests_get_a_json_4xx_naming_the_problem() {
    let rt = runtime();
    let mut config = test_config();
    config.max_body_bytes = 4096;
    let server = start(&rt, config);
    let addr = server.http_addr();
    let id = http_session(addr, "{}");
    let frames = format!("/v1/sessions/{id}/frames?timestamp_s=0");
    let gaze = format!("/v1/sessions/{id}/gaze");
    let png = frame_png(1, 32, 24);
    let json = Some("application/json");
    let image = Some("image/png");
    let big_json = format!(r#"{{"n_on": 3, "pad": "{}"}}"#, "x".repeat(10_000)).into_bytes();
    // (method, path, content type, extra headers, body, status, error kind, a word the message must
    // hold)
    type Case<'a> = (
        &'a str,
        String,
        Option<&'a str>,
        Vec<(&'a str, &'a str)>,
        Vec<u8>,
        u16,
        &'a str,
        &'a str,
    );
    let cases: Vec<Case> = vec![
        // malformed JSON, wrong fields, out-of-range parameters
        (
            "POST",
            "/v1/sessions".into(),
            json,
            vec![],
            b"{not json".to_vec(),
            400,
            "bad_json",
            "JSON",
        ),
        (
            "POST",
            "/v1/sessions".into(),
            json,
            vec![],
            br#"{"n_onn": 3}"#.to_vec(),
            422,
            "bad_json",
            "n_onn",
        ),
        (
            "POST",
            "/v1/sessions".into(),
            json,
            vec![],
            br#"{"rho_on": 1.5}"#.to_vec(),
            422,
            "invalid_parameter",
            "rho_on",
        ),
        (
            "POST",
            "/v1/sessions".into(),
            json,
            vec![],
            br#"{"n_on": -2}"#.to_vec(),
            422,
            "bad_json",
            "n_on",
        ),
        (
            "POST",
            gaze.clone(),
            json,
            vec![],
            br#"{"samples": [{"timestamp_s": 1, "x": NaN, "y": 0.5}]}"#.to_vec(),
            400,
            "bad_json",
            "JSON",
        ),
        (
            "POST",
            gaze.clone(),
            json,
            vec![],
            br#"{"samples": [{"timestamp_s": "now", "x": 0.5, "y": 0.5}]}"#.to_vec(),
            422,
            "bad_json",
            "timestamp_s",
        ),
        // wrong content type
        (
            "POST",
            "/v1/sessions".into(),
            Some("text/plain"),
            vec![],
            b"{}".to_vec(),
            415,
            "unsupported_media_type",
            "application/json",
        ),
        (
            "POST",
            gaze.clone(),
            None,
            vec![],
            b"{}".to_vec(),
            415,
            "unsupported_media_type",
            "application/json",
        ),
        (
            "POST",
            frames.clone(),
            Some("text/plain"),
            vec![],
            png.clone(),
            415,
            "unsupported_media_type",
            "image/jpeg",
        ),
        (
            "POST",
            "/v1/detect".into(),
            Some("application/json"),
            vec![],
            png.clone(),
            415,
            "unsupported_media_type",
            "application/json",
        ),
        // a body that is not a JPEG / PNG image
        (
            "POST",
            frames.clone(),
            image,
            vec![],
            b"GIF89a not an image".to_vec(),
            400,
            "bad_image",
            "JPEG or PNG",
        ),
        (
            "POST",
            "/v1/detect".into(),
            image,
            vec![],
            b"hello".to_vec(),
            400,
            "bad_image",
            "JPEG or PNG",
        ),
        (
            "POST",
            "/v1/detect".into(),
            image,
            vec![],
            png[..png.len() / 2].to_vec(),
            400,
            "bad_image",
            "Png",
        ),
        // oversized bodies (limit 4096 bytes)
        (
            "POST",
            frames.clone(),
            image,
            vec![],
            vec![0x89; 10_000],
            413,
            "body_too_large",
            "limit",
        ),
        (
            "POST",
            "/v1/detect".into(),
            image,
            vec![],
            vec![0x89; 10_000],
            413,
            "body_too_large",
            "limit",
        ),
        (
            "POST",
            "/v1/sessions".into(),
            json,
            vec![],
            big_json,
            413,
            "body_too_large",
            "limit",
        ),
        // unknown session
        (
            "POST",
            "/v1/sessions/nope/frames?timestamp_s=0".into(),
            image,
            vec![],
            png.clone(),
            404,
            "unknown_session",
            "nope",
        ),
        (
            "POST",
            "/v1/sessions/nope/gaze".into(),
            json,
            vec![],
            br#"{"samples": []}"#.to_vec(),
            404,
            "unknown_session",
            "nope",
        ),
        (
            "GET",
            "/v1/sessions/nope".into(),
            None,
            vec![],
            vec![],
            404,
            "unknown_session",
            "nope",
        ),
        (
            "DELETE",
            "/v1/sessions/nope".into(),
            None,
            vec![],
            vec![],
            404,
            "unknown_session",
            "nope",
        ),
        // NaN and other bad gaze or time
        (
            "POST",
            format!("{frames}&gaze_x=NaN&gaze_y=0.5"),
            image,
            vec![],
            png.clone(),
            422,
            "invalid_gaze",
            "gaze_x",
        ),
        (
            "POST",
            format!("{frames}&gaze_x=0.5&gaze_y=inf"),
            image,
            vec![],
            png.clone(),
            422,
            "invalid_gaze",
            "gaze_y",
        ),
        (
            "POST",
            frames.clone(),
            image,
            vec![("x-gaze-x", "NaN"), ("x-gaze-y", "0.5")],
            png.clone(),
            422,
            "invalid_gaze",
            "gaze_x",
        ),
        (
            "POST",
            frames.clone(),
            image,
            vec![("x-gaze-x", "left"), ("x-gaze-y", "0.5")],
            png.clone(),
            400,
            "bad_header",
            "x-gaze-x",
        ),
        (
            "POST",
            frames.clone(),
            image,
            vec![
                ("x-gaze-x", "0.5"),
                ("x-gaze-y", "0.5"),
                ("x-gaze-units", "degrees"),
            ],
            png.clone(),
            400,
            "bad_header",
            "x-gaze-units",
        ),
        (
            "POST",
            format!("{frames}&gaze_x=0.5"),
            image,
            vec![],
            png.clone(),
            400,
            "invalid_gaze",
            "both",
        ),
        (
            "POST",
            format!("{frames}&gaze_x=0.5&gaze_y=0.5&gaze_units=degrees"),
            image,
            vec![],
            png.clone(),
            400,
            "bad_query",
            "gaze_units",
        ),
        (
            "POST",
            format!("/v1/sessions/{id}/frames"),
            image,
            vec![],
            png.clone(),
            400,
            "missing_timestamp",
            "timestamp_s",
        ),
        (
            "POST",
            format!("/v1/sessions/{id}/frames?timestamp_s=x"),
            image,
            vec![],
            png.clone(),
            400,
            "bad_query",
            "timestamp_s",
        ),
        (
            "POST",
            format!("/v1/sessions/{id}/frames?timestamp_s=inf"),
            image,
            vec![],
            png.clone(),
            422,
            "invalid_parameter",
            "timestamp_s",
        ),
        // routes and methods
        (
            "GET",
            "/v1/nowhere".into(),
            None,
            vec![],
            vec![],
            404,
            "not_found",
            "/v1/nowhere",
        ),
        (
            "GET",
            "/v1/detect".into(),
            None,
            vec![],
            vec![],
            405,
            "method_not_allowed",
            "GET",
        ),
    ];
    for (method, path, ct, headers, body, status, kind, names) in cases {
        let r = http_with(addr, method, &path, ct, &headers, &body);
        let v = r.json();
        assert_eq!(
            (r.status, v["error"].as_str().unwrap()),
            (status, kind),
            "{method} {path} {headers:?}: {v}"
        );
        assert!(
            v["message"].as_str().unwrap().contains(names),
            "{method} {path} {headers:?}: the message should name {names:?}: {v}"
        );
    }
    // None of it reached the gate.
    assert_eq!(
        http(addr, "GET", &format!("/v1/sessions/{id}"), None, b"").json()["frames"],
        0
    );

    // gRPC: the same problems as INVALID_ARGUMENT / NOT_FOUND naming them.
    let url = format!("http://{}", server.grpc_addr());
    let (mut client, gid) = grpc_session(&rt, &url);
    let detect = rt
        .block_on(client.detect(v1::DetectRequest {
            image: b"hello".to_vec(),
        }))
        .unwrap_err();
    assert_eq!(detect.code(), tonic::Code::InvalidArgument);
    assert!(detect.message().contains("JPEG or PNG"), "{detect:?}");
    let params = v1::GateParams {
        rho_on: Some(2.0),
        ..Default::default()
    };
    let bad = rt
        .block_on(client.create_session(v1::CreateSessionRequest {
            params: Some(params),
        }))
        .unwrap_err();
    assert!(
        bad.code() == tonic::Code::InvalidArgument && bad.message().contains("rho_on"),
        "{bad:?}"
    );
    let unknown = rt
        .block_on(client.stream_frames(tokio_stream::iter([open_stream("nope")])))
        .unwrap_err();
    assert!(
        unknown.code() == tonic::Code::NotFound && unknown.message().contains("nope"),
        "{unknown:?}"
    );
    let no_session = rt
        .block_on(client.stream_frames(tokio_stream::iter([frame_request(0.0, &png, None)])))
        .unwrap_err();
    assert!(
        no_session.code() == tonic::Code::InvalidArgument
            && no_session.message().contains("session_id"),
        "{no_session:?}"
    );
    let mut unitless = frame_request(0.0, &png, Some((0.5, 0.5)));
    if let Some(v1::stream_frames_request::Item::Frame(f)) = &mut unitless.item {
        f.gaze.as_mut().unwrap().units = v1::GazeUnits::Unspecified as i32;
    }
    let e = rt.block_on(async {
        let mut out = client
            .stream_frames(tokio_stream::iter([open_stream(&gid), unitless]))
            .await
            .unwrap()
            .into_inner();
        out.message().await.unwrap_err()
    });
    assert!(
        e.code() == tonic::Code::InvalidArgument && e.message().contains("gaze.units"),
        "{e:?}"
    );
    rt.block_on(server.shutdown());
}

#[test]
fn overload_answers_503_and_resource_exhausted_and_every_accepted_frame_is_answered() {
    let rt = runtime();
    let mut config = test_config();
    // One instance, whose first frame of a batch waits 150 ms for a second one; meanwhile the
    // queue (1) is full and everything else is refused at once.
    config.detector.instances = 1;
    config.scheduler.queue_capacity = 1;
    config.scheduler.max_batch = 4;
    config.scheduler.max_wait_ms = 150.0;
    let server = start(&rt, config);
    let addr = server.http_addr();
    let png = frame_png(2, 64, 48);
    let replies: Vec<Reply> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..12)
            .map(|_| s.spawn(|| http(addr, "POST", "/v1/detect", Some("image/png"), &png)))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let ok = replies.iter().filter(|r| r.status == 200).count();
    let busy: Vec<_> = replies.iter().filter(|r| r.status == 503).collect();
    assert_eq!(
        ok + busy.len(),
        12,
        "only 200 or 503: {:?}",
        replies.iter().map(|r| r.status).collect::<Vec<_>>()
    );
    assert!(ok >= 1 && !busy.is_empty(), "ok {ok}, busy {}", busy.len());
    for r in &busy {
        assert_eq!(r.headers.get("retry-after").map(String::as_str), Some("1"));
        assert_eq!(r.json()["error"], "overloaded");
    }

    // More frame streams than the queue holds, in rounds: each of 8 sessions posts 5 frames one
    // after another. Every frame is answered (a decision or a 503), every accepted one reached
    // its session's gate in order, and memory stays flat from round to round.
    // Frames of 320x240 (225 KiB decoded): holding on to refused or answered ones would show.
    let storm = frame_png(4, 320, 240);
    let streams = 8;
    let ids: Vec<String> = (0..streams).map(|_| http_session(addr, "{}")).collect();
    let mut accepted = vec![0u64; streams];
    let (mut refused, mut rss) = (0, vec![]);
    for round in 0..6 {
        let answers: Vec<Vec<Reply>> = std::thread::scope(|s| {
            let handles: Vec<_> = ids
                .iter()
                .map(|id| {
                    let png = &storm;
                    s.spawn(move || {
                        (0..5)
                            .map(|k| {
                                let path = format!(
                                    "/v1/sessions/{id}/frames?timestamp_s={}&gaze_x=0.5&gaze_y=0.5",
                                    round * 5 + k
                                );
                                http(addr, "POST", &path, Some("image/png"), png)
                            })
                            .collect()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (stream, replies) in answers.iter().enumerate() {
            for r in replies {
                match r.status {
                    200 => {
                        assert_eq!(
                            r.json()["frame_index"],
                            accepted[stream],
                            "stream {stream}: accepted frames reach the gate in order"
                        );
                        accepted[stream] += 1;
                    }
                    503 => {
                        assert_eq!(
                            (
                                r.json()["error"].as_str(),
                                r.headers.get("retry-after").map(String::as_str)
                            ),
                            (Some("overloaded"), Some("1"))
                        );
                        refused += 1;
                    }
                    other => panic!(
                        "stream {stream}: status {other}: {}",
                        String::from_utf8_lossy(&r.body)
                    ),
                }
            }
        }
        rss.push(rss_bytes());
    }
    let total: u64 = accepted.iter().sum();
    assert_eq!(total + refused, (6 * 5 * streams) as u64);
    assert!(
        total > 0 && refused > 0,
        "accepted {total}, refused {refused}"
    );
    for (id, n) in ids.iter().zip(&accepted) {
        assert_eq!(
            http(addr, "GET", &format!("/v1/sessions/{id}"), None, b"").json()["frames"],
            *n,
            "{id}: no accepted frame lost"
        );
    }
    // From the second round on: the first one also grows ONNX Runtime's arena for the batch
    // shapes it meets for the first time.
    let growth = rss.last().unwrap().saturating_sub(rss[1]);
    assert!(
        growth < 32 << 20,
        "resident memory grew {} MiB over {} overloaded rounds: {rss:?}",
        growth >> 20,
        rss.len() - 2
    );

    let grpc = format!("http://{}", server.grpc_addr());
    let codes: Vec<Result<usize, tonic::Code>> = rt.block_on(async {
        let client = GazeGateClient::connect(grpc).await.unwrap();
        let calls = (0..12).map(|_| {
            let mut c = client.clone();
            let image = png.clone();
            async move {
                c.detect(v1::DetectRequest { image })
                    .await
                    .map(|r| r.into_inner().detections.len())
                    .map_err(|s| s.code())
            }
        });
        futures_util::future::join_all(calls).await
    });
    assert!(
        codes
            .iter()
            .all(|c| matches!(c, Ok(1..) | Err(tonic::Code::ResourceExhausted))),
        "{codes:?}"
    );
    assert!(
        codes.iter().any(|c| c.is_err()) && codes.iter().any(|c| c.is_ok()),
        "{codes:?}"
    );
    // Still healthy afterwards.
    assert_eq!(http(addr, "GET", "/readyz", None, b"").status, 200);
    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, b"").body).unwrap();
    assert!(
        metrics.contains("gazegate_rejections_total{reason=\"queue_full\"}"),
        "{metrics}"
    );
    assert!(
        metrics.contains("gazegate_inference_queue_depth 0"),
        "the queue drained: {metrics}"
    );
    rt.block_on(server.shutdown());
}

#[test]
fn grpc_streams_frames_and_the_controller_client_receives_the_edge_then_falls_back() {
    use gazegate_controller::{GateLevel, GateSource, LinkState, SharedGate};
    let rt = runtime();
    let server = start(&rt, test_config());
    let (png, _, on, _) = scene(server.http_addr());
    let grpc = format!("http://{}", server.grpc_addr());
    let (mut client, id) = grpc_session(&rt, &grpc);

    // The controller follows the session.
    let (follower, mut gate, _) = follow(&grpc, &id);
    let wait_for = |gate: &mut SharedGate,
                    what: &str,
                    f: &dyn Fn(&gazegate_controller::GateSample) -> bool| {
        let start = Instant::now();
        loop {
            let s = gate.sample(0.0);
            if f(&s) {
                return s;
            }
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "timed out waiting for {what}: {s:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    wait_for(&mut gate, "the subscription", &|s| s.link == LinkState::Up);

    // Gaze as a separate batch (normalized, 50 Hz), frames at 25 fps without their own gaze.
    let mut requests = vec![open_stream(&id)];
    let samples = (0..10)
        .map(|k| v1::GazeSample {
            timestamp_s: k as f64 * 0.02,
            x: on.0 / 96.0,
            y: on.1 / 72.0,
            units: v1::GazeUnits::Normalized as i32,
        })
        .collect();
    requests.push(v1::StreamFramesRequest {
        item: Some(v1::stream_frames_request::Item::Gaze(v1::GazeBatch {
            samples,
        })),
    });
    requests.extend((0..5).map(|i| frame_request(i as f64 * 0.04, &png, None)));
    let decisions = stream_decisions(&rt, &mut client, requests);
    assert_eq!(decisions.len(), 5);
    let edges: Vec<i32> = decisions.iter().map(|d| d.edge).collect();
    assert_eq!(
        edges,
        [0, 0, v1::Edge::Rising as i32, 0, 0],
        "{decisions:?}"
    );
    assert!(
        decisions
            .iter()
            .all(|d| d.chi_plus && d.gaze_status() == v1::GazeStatus::Valid)
    );
    let s = wait_for(&mut gate, "the gate to go on", &|s| {
        s.latest.is_some_and(|d| d.level == GateLevel::On)
    });
    assert_eq!(s.link, LinkState::Up);
    assert!(
        follower
            .stats()
            .decisions
            .load(std::sync::atomic::Ordering::Relaxed)
            >= 3
    );

    // Health and reflection.
    rt.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(grpc.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
        let h = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: gazegate_api::SERVICE_NAME.into(),
            })
            .await
            .unwrap();
        assert_eq!(
            h.into_inner().status(),
            tonic_health::pb::health_check_response::ServingStatus::Serving
        );
        // Reflection answers clients of both versions (v1: grpcurl, tonic; v1alpha: grpcio,
        // Postman, Evans), listing the same services.
        let v1_names = {
            use tonic_reflection::pb::v1::{
                ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
                server_reflection_request::MessageRequest,
                server_reflection_response::MessageResponse,
            };
            let mut refl = ServerReflectionClient::new(channel.clone());
            let req = ServerReflectionRequest {
                host: String::new(),
                message_request: Some(MessageRequest::ListServices(String::new())),
            };
            let mut resp = refl
                .server_reflection_info(tokio_stream::iter([req]))
                .await
                .unwrap()
                .into_inner();
            let Some(MessageResponse::ListServicesResponse(list)) =
                resp.message().await.unwrap().unwrap().message_response
            else {
                panic!("no list")
            };
            list.service
                .into_iter()
                .map(|s| s.name)
                .collect::<Vec<String>>()
        };
        let v1alpha_names = {
            use tonic_reflection::pb::v1alpha::{
                ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
                server_reflection_request::MessageRequest,
                server_reflection_response::MessageResponse,
            };
            let mut refl = ServerReflectionClient::new(channel);
            let req = ServerReflectionRequest {
                host: String::new(),
                message_request: Some(MessageRequest::ListServices(String::new())),
            };
            let mut resp = refl
                .server_reflection_info(tokio_stream::iter([req]))
                .await
                .unwrap()
                .into_inner();
            let Some(MessageResponse::ListServicesResponse(list)) =
                resp.message().await.unwrap().unwrap().message_response
            else {
                panic!("no list")
            };
            list.service
                .into_iter()
                .map(|s| s.name)
                .collect::<Vec<String>>()
        };
        for names in [&v1_names, &v1alpha_names] {
            assert!(
                names.contains(&gazegate_api::SERVICE_NAME.to_string())
                    && names.iter().any(|n| n == "grpc.health.v1.Health"),
                "{names:?}"
            );
            assert!(
                names
                    .iter()
                    .any(|n| n == "grpc.reflection.v1.ServerReflection")
                    && names
                        .iter()
                        .any(|n| n == "grpc.reflection.v1alpha.ServerReflection"),
                "{names:?}"
            );
        }
    });

    // The server goes away: the controller's link drops (posture-only), no fault.
    rt.block_on(server.shutdown());
    wait_for(&mut gate, "the link to drop", &|s| {
        s.link == LinkState::Down
    });
    follower.stop();
}

#[test]
fn the_control_loop_follows_the_served_gate_and_falls_back_when_the_server_dies() {
    use gazegate_controller::{GateView, MonotonicClock, SafetyState, SimSetup, Tick, run_loop};
    use std::sync::atomic::Ordering;
    let rt = runtime();
    let server = start(&rt, test_config());
    let (png, _, on, _) = scene(server.http_addr());
    let grpc = format!("http://{}", server.grpc_addr());
    let (mut client, id) = grpc_session(&rt, &grpc);

    // The controller client and the 1 kHz loop on the simulated exoskeleton share one clock origin.
    let (follower, mut gate, t0) = follow(&grpc, &id);
    let control = std::thread::spawn(move || {
        let (mut controller, mut plant) = SimSetup::default().rig().unwrap();
        let mut clock = MonotonicClock::default();
        let mut seen: Vec<(f64, GateView, SafetyState)> = Vec::new();
        let mut sink = |t: &Tick, _applied: f64, s: SafetyState| {
            seen.push((t.t_s, t.gate, s));
            std::ops::ControlFlow::Continue(())
        };
        let summary = run_loop(
            &mut controller,
            &mut plant,
            &mut gate,
            &mut clock,
            3.0,
            &mut sink,
        )
        .unwrap();
        (summary, seen)
    });
    let started = Instant::now();
    while follower.stats().connects.load(Ordering::Relaxed) == 0 {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "the controller client never subscribed"
        );
        std::thread::sleep(Duration::from_millis(10));
    }

    // The wearer fixates a grasped box for 5 frames: the served gate goes on.
    let mut requests = vec![open_stream(&id)];
    let gaze = (on.0 / f64::from(SCENE_W), on.1 / f64::from(SCENE_H));
    requests.extend((0..5).map(|i| frame_request(i as f64 * 0.04, &png, Some(gaze))));
    let edges: Vec<i32> = stream_decisions(&rt, &mut client, requests)
        .iter()
        .map(|d| d.edge)
        .collect();
    assert!(edges.contains(&(v1::Edge::Rising as i32)), "{edges:?}");
    std::thread::sleep(Duration::from_millis(400));
    // The server dies mid-run.
    let killed_at = t0.elapsed().as_secs_f64();
    rt.block_on(server.shutdown());

    let (summary, seen) = control.join().unwrap();
    follower.stop();
    assert!(summary.ticks > 1500, "{} ticks in 3 s", summary.ticks);
    assert!(
        seen.iter().any(|(_, g, _)| *g == GateView::On),
        "the loop saw the served gate on"
    );
    let last = seen.last().unwrap();
    assert!(
        last.0 > killed_at + 0.5,
        "the loop kept running after the server died"
    );
    assert_eq!(
        last.1,
        GateView::Unavailable,
        "posture-only after the link dropped"
    );
    assert!(
        seen.iter()
            .all(|(_, _, s)| matches!(s, SafetyState::Normal)),
        "losing the server is a fallback, not a fault: {:?}",
        seen.iter()
            .find(|(_, _, s)| !matches!(s, SafetyState::Normal))
    );
    assert!(matches!(summary.final_safety, SafetyState::Normal));
}

#[test]
fn the_controller_drops_the_box_term_when_frames_stop_though_keep_alives_go_on() {
    use gazegate_controller::{GateLevel, GateSource, GateView, LinkState, SafetyState, SimSetup};
    use std::sync::atomic::Ordering;
    let rt = runtime();
    let server = start(&rt, test_config()); // keep-alives every 100 ms
    let (png, _, on, _) = scene(server.http_addr());
    let grpc = format!("http://{}", server.grpc_addr());
    let (mut client, id) = grpc_session(&rt, &grpc);
    let setup = SimSetup::default();
    let max_age = setup.params.safety.gate_max_age_s;

    // The 1 kHz loop on the simulated wearer, on the client's clock, from when the wearer
    // bends to pick, which is when the glasses' frames show the grasp.
    let (follower, gate, t0) = follow(&grpc, &id);
    let control = wearer_bending(setup, gate, t0, 5.0);

    // 15 frames at 25 fps on the grasped box, then the glasses send nothing more, but their
    // stream stays open, and so does the controller's subscription.
    let gaze = (on.0 / f64::from(SCENE_W), on.1 / f64::from(SCENE_H));
    let session_id = id.clone();
    let (last_frame_s, open_stream_rx, tx) = rt.block_on(async move {
        let (tx, mut out) = frame_call(&mut client, open_stream(&id)).await;
        let mut last = 0.0;
        for i in 0..15 {
            // Stamped at capture on the glasses' clock, here the controller's (t0).
            let captured = t0.elapsed().as_secs_f64();
            tx.send(frame_request(captured, &png, Some(gaze)))
                .await
                .unwrap();
            let d = out.message().await.unwrap().unwrap();
            assert!(d.chi_plus, "frame {i}: {d:?}");
            last = t0.elapsed().as_secs_f64();
            tokio::time::sleep(Duration::from_millis(40)).await;
        }
        (last, out, tx)
    });
    let keep_alives_then = follower.stats().keep_alives.load(Ordering::Relaxed);

    let (ticks, mut gate) = control.join().unwrap();
    let seen: Vec<(f64, GateView, f64, SafetyState)> = ticks
        .iter()
        .map(|(t, s)| (t.t_s, t.gate, t.alpha_b, *s))
        .collect();
    let end = seen.last().unwrap().0;
    assert!(
        end > last_frame_s + max_age + 1.0,
        "the loop ran on after the frames stopped"
    );
    assert!(
        seen.iter()
            .any(|&(t, g, alpha_b, _)| t < last_frame_s && g == GateView::On && alpha_b == 1.0),
        "the box term was on while frames came"
    );
    // Fallback within 100 ms of the last frame plus gate_max_age_s, and for good.
    let bound = last_frame_s + max_age + 0.1;
    let late = seen
        .iter()
        .find(|&&(t, g, alpha_b, _)| t > bound && (g != GateView::Unavailable || alpha_b != 0.0));
    assert!(
        late.is_none(),
        "box term still on {:.3} s after the last frame: {late:?}",
        late.map_or(0.0, |l| l.0 - last_frame_s)
    );
    assert!(
        seen.iter()
            .all(|(_, _, _, s)| matches!(s, SafetyState::Normal)),
        "stale vision is a fallback, not a fault"
    );
    // All the while the link stayed up and kept alive, restating the On it can no longer vouch for.
    let heard = follower.stats().keep_alives.load(Ordering::Relaxed) - keep_alives_then;
    assert!(
        heard >= 5,
        "only {heard} keep-alives after the frames stopped"
    );
    assert_eq!(follower.stats().drops.load(Ordering::Relaxed), 0);
    let s = gate.sample(end);
    assert_eq!(s.link, LinkState::Up);
    assert_eq!(s.latest.map(|d| d.level), Some(GateLevel::On), "{s:?}");
    assert!(
        end - s.latest.unwrap().at_s > max_age + 0.5,
        "the restated On is dated by its frame: {s:?}"
    );
    // A new subscriber hears at once how old the session's last decision is.
    let (first, now_s) = rt.block_on(async {
        let mut c = GazeGateClient::connect(grpc.clone()).await.unwrap();
        let mut sub = c
            .subscribe_decisions(v1::SubscribeDecisionsRequest { session_id })
            .await
            .unwrap()
            .into_inner();
        (
            sub.message().await.unwrap().unwrap(),
            t0.elapsed().as_secs_f64(),
        )
    });
    let Some(v1::decision_event::Event::KeepAlive(k)) = first.event else {
        panic!("not a keep-alive: {first:?}")
    };
    // Its evidence is older than sessions.stale_after_s (1 s): it restates no level (issue 37).
    assert_eq!(k.last_gate(), v1::GateLevel::Stale, "{k:?}");
    let age = k.last_decision_age_s.expect("an age after frames");
    assert!(
        (age - (now_s - last_frame_s)).abs() < 0.1,
        "age {age} s, {} s since the last frame",
        now_s - last_frame_s
    );
    drop((open_stream_rx, tx));
    follower.stop();
    rt.block_on(server.shutdown());
}

#[test]
fn idle_sessions_expire_the_table_is_bounded_and_shutdown_drains() {
    let rt = runtime();
    let mut config = test_config();
    config.sessions.idle_s = 0.2;
    config.sessions.max_sessions = 2;
    config.detector.instances = 1;
    config.scheduler.max_batch = 2;
    config.scheduler.max_wait_ms = 300.0;
    let server = start(&rt, config);
    let addr = server.http_addr();
    let a = http_session(addr, "{}");
    assert_eq!(
        http(
            addr,
            "POST",
            "/v1/sessions",
            Some("application/json"),
            b"{}"
        )
        .status,
        201
    );
    let full = http(
        addr,
        "POST",
        "/v1/sessions",
        Some("application/json"),
        b"{}",
    );
    assert_eq!(
        (full.status, full.json()["error"].as_str()),
        (503, Some("too_many_sessions"))
    );
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(
        http(addr, "GET", &format!("/v1/sessions/{a}"), None, b"").status,
        404,
        "expired after 0.2 s idle"
    );
    assert_eq!(
        http(
            addr,
            "POST",
            "/v1/sessions",
            Some("application/json"),
            b"{}"
        )
        .status,
        201,
        "room again"
    );

    // A detect request waits 300 ms in the batcher; shutdown starts meanwhile and lets it finish.
    let png = frame_png(3, 64, 48);
    let in_flight =
        std::thread::spawn(move || http(addr, "POST", "/v1/detect", Some("image/png"), &png));
    std::thread::sleep(Duration::from_millis(100));
    rt.block_on(server.shutdown());
    let r = in_flight.join().unwrap();
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert!(TcpStream::connect(addr).is_err(), "no longer listening");
}

#[test]
fn serve_runs_from_the_cli_and_control_falls_back_without_a_server() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::write(
        root.join("serve.toml"),
        "warmup_runs = 1\n[detector]\nintra_threads = 1\n",
    )
    .unwrap();
    let exe = env!("CARGO_BIN_EXE_gazegate");
    let mut child = std::process::Command::new(exe)
        .args([
            "serve",
            "--model",
            model().to_str().unwrap(),
            "--config",
            "serve.toml",
            "--http",
            "127.0.0.1:0",
            "--grpc",
            "127.0.0.1:0",
        ])
        .current_dir(root)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    assert!(
        line.contains("model gate (input 64x64, 2 classes)"),
        "{line}"
    );
    let http_addr: SocketAddr = line
        .split("http://")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let mut ready = String::new();
    std::io::BufRead::read_line(&mut out, &mut ready).unwrap();
    assert_eq!(ready.trim(), "ready");
    assert_eq!(http(http_addr, "GET", "/readyz", None, b"").status, 200);
    let term = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    let status = child.wait().unwrap();
    assert!(status.success(), "graceful exit on SIGTERM: {status:?}");

    // The controller against a server that is not there: posture-only, no fault.
    let ctl = gazegate(
        &[
            "control",
            "--server",
            "http://127.0.0.1:9",
            "--session",
            "s",
            "--device",
            "sim",
            "--duration-s",
            "0.3",
        ],
        root,
    );
    assert!(ctl.status.success(), "{}", stderr(&ctl));
    assert!(
        stdout(&ctl).contains("gate service: 0 connections"),
        "{}",
        stdout(&ctl)
    );
}

#[test]
fn replay_streams_a_synth_recording_through_grpc_and_writes_the_timeline() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let synth = gazegate(
        &[
            "dataset", "synth", "--out", "rec", "--images", "6", "--seed", "3", "--imgsz", "96,72",
        ],
        root,
    );
    assert!(synth.status.success(), "{}", stderr(&synth));
    let rt = runtime();
    let server = start(&rt, offline_config());
    let url = format!("http://{}", server.grpc_addr());
    let out = gazegate(
        &[
            "replay",
            "rec",
            "--server",
            &url,
            "--fps",
            "50",
            "--n-on",
            "2",
            "--out",
            "timeline.csv",
        ],
        root,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stdout(&out).contains("replayed 6 frames"),
        "{}",
        stdout(&out)
    );
    let text = std::fs::read_to_string(root.join("timeline.csv")).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(
        rows[0],
        "frame,timestamp_s,image,gaze_x_px,gaze_y_px,gaze_status,chi_plus,chi_minus,r_on,r_off,gate,edge,latency_ms"
    );
    assert_eq!(rows.len(), 7, "{text}");
    // Frame 1 at 1/50 s; synth gaze is always inside the frame.
    let second: Vec<&str> = rows[2].split(',').collect();
    assert_eq!(
        (second[0], second[1], second[5]),
        ("1", "0.0200", "valid"),
        "{text}"
    );
    let bad = gazegate(&["replay", "nowhere", "--server", &url], root);
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        stderr(&bad).contains("nowhere/gaze.csv"),
        "{}",
        stderr(&bad)
    );
    rt.block_on(server.shutdown());
}
