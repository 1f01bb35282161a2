//! Hardening, second round (issue 37): a real server (`Server::start`, HTTP and gRPC on
//! 127.0.0.1) attacked over loopback, every request bounded in count and time. The detector
//! finds nothing: what is under test is what the service does with its input.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use gazegate_api::v1::gaze_gate_client::GazeGateClient;
use gazegate_api::v1::{self, stream_frames_request::Item};
use gazegate_server::{Server, ServerConfig};

mod support;
use support::{Canned, FINDS_NOTHING};

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A warmed server on loopback ports the system picks, whose detector finds nothing.
async fn serve(config: ServerConfig) -> Server {
    serve_with(config, Box::new(FINDS_NOTHING)).await
}

async fn serve_with(
    mut config: ServerConfig,
    detector: Box<dyn gazegate_server::Detect>,
) -> Server {
    config.http = "127.0.0.1:0".parse().unwrap();
    config.grpc = "127.0.0.1:0".parse().unwrap();
    config.warmup_runs = 1;
    let mut server = Server::start(config, vec![detector]).await.unwrap();
    server.ready().await.unwrap();
    server
}

/// One HTTP/1.1 request on its own connection (closed after): the status and the body.
fn http(addr: SocketAddr, method: &str, path: &str, body: &[u8]) -> (u16, String) {
    raw(addr, &request(method, path, "", body))
}

fn request(method: &str, path: &str, extra_headers: &str, body: &[u8]) -> Vec<u8> {
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nhost: x\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n{extra_headers}\r\n",
        body.len()
    )
    .into_bytes();
    req.extend_from_slice(body);
    req
}

/// Send raw request bytes; the answer's status and body (the answer must come within 10 s).
fn raw(addr: SocketAddr, req: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    // A peer that stops reading mid-request (hyper after a refusal) may reset the rest.
    let _ = s.write_all(req);
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer);
    let text = String::from_utf8_lossy(&answer).into_owned();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("no status line in {text:?}"));
    let body = text
        .split_once("\r\n\r\n")
        .map_or(String::new(), |(_, b)| b.to_string());
    (status, body)
}

fn json(body: &str) -> serde_json::Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body:?}"))
}

/// A session created over HTTP: its id.
fn create_session(addr: SocketAddr) -> String {
    let (status, body) = http(addr, "POST", "/v1/sessions", b"{}");
    assert_eq!(status, 201, "{body}");
    json(&body)["session_id"].as_str().unwrap().to_string()
}

fn png() -> Vec<u8> {
    let mut png = Vec::new();
    image::RgbImage::new(32, 24)
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    png
}

fn frame(addr: SocketAddr, id: &str, t: f64) -> (u16, serde_json::Value) {
    let png = png();
    let path = format!("/v1/sessions/{id}/frames?timestamp_s={t}");
    let mut req = format!(
        "POST {path} HTTP/1.1\r\nhost: x\r\ncontent-type: image/png\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
        png.len()
    )
    .into_bytes();
    req.extend_from_slice(&png);
    let (status, body) = raw(addr, &req);
    (status, json(&body))
}

fn gaze(addr: SocketAddr, id: &str, samples: &str) -> (u16, serde_json::Value) {
    let body = format!("{{\"samples\": [{samples}]}}");
    let (status, body) = http(
        addr,
        "POST",
        &format!("/v1/sessions/{id}/gaze"),
        body.as_bytes(),
    );
    (status, json(&body))
}

/// A gaze sample at `t_s` in the middle of the frame.
fn sample(t_s: f64) -> v1::GazeSample {
    v1::GazeSample {
        timestamp_s: t_s,
        x: 0.5,
        y: 0.5,
        units: v1::GazeUnits::Normalized as i32,
    }
}

/// Open `StreamFrames` on session `id`, send one gaze batch: the stream's first answer (or its
/// end), within 10 s.
async fn stream_gaze(
    grpc: SocketAddr,
    id: &str,
    samples: Vec<v1::GazeSample>,
) -> Result<Option<v1::FrameDecision>, tonic::Status> {
    let mut client = GazeGateClient::connect(format!("http://{grpc}"))
        .await
        .unwrap();
    let messages = vec![
        v1::StreamFramesRequest {
            item: Some(Item::SessionId(id.to_string())),
        },
        v1::StreamFramesRequest {
            item: Some(Item::Gaze(v1::GazeBatch { samples })),
        },
    ];
    let mut answers = client
        .stream_frames(tokio_stream::iter(messages))
        .await
        .unwrap()
        .into_inner();
    tokio::time::timeout(Duration::from_secs(10), answers.message())
        .await
        .expect("the stream answers or ends within 10 s")
}

#[test]
fn a_stream_frames_message_over_the_size_limit_ends_the_stream_with_its_status() {
    let rt = runtime();
    rt.block_on(async {
        // The gRPC message limit is max_body_bytes + 64 KiB: 66,560 bytes here.
        let server = serve(ServerConfig {
            max_body_bytes: 1024,
            ..Default::default()
        })
        .await;
        let id = create_session(server.http_addr());
        // 5,000 samples of about 30 bytes each: some 150 KB, over the limit (and under the
        // 10,000 samples of max_gaze_per_request, so the size is what is refused).
        let samples = (0..5000)
            .map(|i| sample(1.0 + f64::from(i) * 1e-3))
            .collect();
        let end = stream_gaze(server.grpc_addr(), &id, samples).await;
        let status =
            end.expect_err("an over-size message must end the stream with an error, not OK");
        assert_eq!(status.code(), tonic::Code::OutOfRange, "{status:?}");
        assert!(
            status.message().contains("StreamFrames message") && status.message().contains("66560"),
            "{status:?}"
        );
        server.shutdown().await;
    });
}

#[test]
fn a_json_array_is_refused_as_not_an_object_on_every_json_route() {
    let rt = runtime();
    rt.block_on(async {
        let server = serve(ServerConfig::default()).await;
        let addr = server.http_addr();
        tokio::task::spawn_blocking(move || {
            // `[1, 2]` used to create a session (serde takes an array as the fields in order).
            for body in [&b"[1, 2]"[..], b"[]", b"3", b"null", b"\"x\""] {
                let (status, text) = http(addr, "POST", "/v1/sessions", body);
                assert_eq!(status, 422, "{text}");
                assert_eq!(json(&text)["error"], "not_an_object", "{text}");
            }
            let id = create_session(addr);
            let (status, answer) = gaze(addr, &id, "[1.0, 0.5, 0.5]");
            assert_eq!(
                (status, answer["error"].as_str()),
                (422, Some("not_an_object"))
            );
            assert!(
                answer["message"].as_str().unwrap().contains("samples[0]"),
                "{answer}"
            );
            let (status, answer) = gaze(addr, &id, r#"{"timestamp_s": 1.0, "x": 0.5, "y": 0.5}"#);
            assert_eq!(
                (status, answer["accepted"].as_u64()),
                (200, Some(1)),
                "{answer}"
            );
        })
        .await
        .unwrap();
        assert_eq!(
            server.core().sessions.len(),
            1,
            "only the one made from an object"
        );
        server.shutdown().await;
    });
}

#[test]
fn far_timestamps_are_refused_naming_the_window_or_the_range_and_real_gaze_still_pairs() {
    let rt = runtime();
    rt.block_on(async {
        let server = serve(ServerConfig::default()).await;
        let addr = server.http_addr();
        let id = create_session(addr);
        let id2 = id.clone();
        tokio::task::spawn_blocking(move || {
            let sample = |t: f64| format!(r#"{{"timestamp_s": {t}, "x": 0.5, "y": 0.5}}"#);
            // A new session's first time sets its clock: 1e300 would have set it there.
            let (status, answer) = gaze(addr, &id, &sample(1e300));
            assert_eq!(
                (status, answer["error"].as_str()),
                (422, Some("timestamp_out_of_range")),
                "{answer}"
            );
            assert!(
                answer["message"]
                    .as_str()
                    .unwrap()
                    .contains("1e300 s is further than 1e10 s"),
                "{answer}"
            );
            assert_eq!(gaze(addr, &id, &sample(10.0)).0, 200);
            // One sample at 1e300 used to push every real one out of the buffer.
            for (t, error) in [
                ("1e300", "timestamp_out_of_range"),
                ("-1e300", "timestamp_out_of_range"),
                ("100.0", "timestamp_out_of_window"),
            ] {
                let (status, answer) = gaze(
                    addr,
                    &id,
                    &format!("{}, {}", sample(10.1), sample(t.parse().unwrap())),
                );
                assert_eq!(
                    (status, answer["error"].as_str()),
                    (422, Some(error)),
                    "{answer}"
                );
            }
            let (status, answer) = gaze(addr, &id, &format!("{}, {}", sample(10.1), sample(100.0)));
            assert_eq!(status, 422, "{answer}");
            let message = answer["message"].as_str().unwrap();
            assert!(
                message.contains("max_clock_jump_s = 60")
                    && message.contains("[-50.000, 70.")
                    && message.contains("sample t_s 100"),
                "{message}"
            );
            for t in [1e300, 90.0] {
                let (status, answer) = frame(addr, &id, t);
                assert_eq!(status, 422, "{answer}");
                assert!(
                    answer["message"].as_str().unwrap().contains("timestamp_s"),
                    "{answer}"
                );
            }
            // The refused batches left the buffer alone: a real sample still pairs with its frame.
            assert_eq!(gaze(addr, &id, &sample(10.5)).0, 200);
            let (status, decision) = frame(addr, &id, 10.5);
            assert_eq!(status, 200, "{decision}");
            assert_eq!(decision["gaze_status"], "valid", "{decision}");
        })
        .await
        .unwrap();
        // gRPC: the same refusal ends the stream with OUT_OF_RANGE.
        let end = stream_gaze(server.grpc_addr(), &id2, vec![sample(1e300)]).await;
        let status = end.expect_err("refused");
        assert_eq!(status.code(), tonic::Code::OutOfRange, "{status:?}");
        assert!(
            status.message().contains("timestamp_out_of_range"),
            "{status:?}"
        );
        server.shutdown().await;
    });
}

#[test]
fn empty_gaze_batches_do_not_keep_a_session_alive() {
    let rt = runtime();
    rt.block_on(async {
        let mut config = ServerConfig::default();
        config.sessions.max_sessions = 1;
        config.sessions.idle_s = 0.5;
        let server = serve(config).await;
        let addr = server.http_addr();
        tokio::task::spawn_blocking(move || {
            let id = create_session(addr);
            let (status, _) = http(addr, "POST", "/v1/sessions", b"{}");
            assert_eq!(status, 503, "the table is full");
            // 64 such sessions used to refuse every new one for as long as the batches came.
            // Here: a batch every 100 ms for 2 s (20 requests), four times the idle time.
            let mut answers = vec![];
            for _ in 0..20 {
                answers.push(gaze(addr, &id, "").0);
                std::thread::sleep(Duration::from_millis(100));
            }
            assert_eq!(answers[0], 200, "a live session takes an empty batch");
            assert_eq!(
                answers.last(),
                Some(&404),
                "{answers:?}: the session expired"
            );
            create_session(addr);
        })
        .await
        .unwrap();
        server.shutdown().await;
    });
}

#[test]
fn requests_hyper_cannot_parse_get_a_json_error_body() {
    let rt = runtime();
    rt.block_on(async {
        let server = serve(ServerConfig::default()).await;
        let addr = server.http_addr();
        tokio::task::spawn_blocking(move || {
            let many: String = (0..150).map(|i| format!("x-h{i}: v\r\n")).collect();
            let long = format!("x-long: {}\r\n", "a".repeat(500 << 10));
            let cases = [
                (
                    request("GET", "/healthz", &many, b""),
                    431,
                    "headers_too_large",
                ),
                (
                    request("GET", "/healthz", &long, b""),
                    431,
                    "headers_too_large",
                ),
                (b"GARBAGE\r\n\r\n".to_vec(), 400, "bad_request"),
            ];
            for (req, status, kind) in cases {
                let (got, body) = raw(addr, &req);
                assert_eq!(got, status, "{body:?}");
                assert_eq!(json(&body)["error"], kind, "{body}");
            }
            // The service answers on, and its own answers are untouched.
            assert_eq!(http(addr, "GET", "/healthz", b"").0, 200);
            let (status, body) = http(addr, "POST", "/v1/sessions", b"{not json");
            assert_eq!(
                (status, json(&body)["error"].as_str()),
                (400, Some("bad_json"))
            );
        })
        .await
        .unwrap();
        server.shutdown().await;
    });
}

#[test]
fn every_read_of_the_gate_carries_the_evidence_age_and_old_evidence_reads_stale_never_on() {
    let rt = runtime();
    rt.block_on(async {
        // Every frame is a grasp (a box over the whole frame, gaze at its centre), so the gate
        // rises at the first frame and stays on.
        let mut config = ServerConfig::default();
        config.sessions.stale_after_s = 0.5;
        config.gate.n_on = 1;
        config.gate.rho_on = 1.0;
        let server = serve_with(config, Box::new(Canned::AGraspedBox)).await;
        let addr = server.http_addr();
        let id = create_session(addr);
        let mut client = GazeGateClient::connect(format!("http://{}", server.grpc_addr()))
            .await
            .unwrap();
        let get = |id: String| {
            tokio::task::spawn_blocking(move || {
                let (status, body) = http(addr, "GET", &format!("/v1/sessions/{id}"), b"");
                assert_eq!(status, 200, "{body}");
                json(&body)
            })
        };
        let before = get(id.clone()).await.unwrap();
        assert_eq!((before["gate"].as_str(), &before["evidence_age_s"]), (Some("off"), &serde_json::Value::Null));
        let id2 = id.clone();
        let decision = tokio::task::spawn_blocking(move || {
            let path = format!("/v1/sessions/{id2}/frames?timestamp_s=5.0&gaze_x=0.5&gaze_y=0.5");
            let png = png();
            let mut req = format!(
                "POST {path} HTTP/1.1\r\nhost: x\r\ncontent-type: image/png\r\ncontent-length: {}\r\nconnection: close\r\n\r\n",
                png.len()
            )
            .into_bytes();
            req.extend_from_slice(&png);
            let (status, body) = raw(addr, &req);
            assert_eq!(status, 200, "{body}");
            json(&body)
        })
        .await
        .unwrap();
        // The answer (the WebSocket's is the same JSON) says how old its evidence was.
        assert_eq!(decision["gate"], "on", "{decision}");
        assert!(decision["evidence_age_s"].as_f64().is_some_and(|a| a >= 0.0), "{decision}");
        // A read states "on" only while its evidence is at most 0.5 s old, whatever the machine's pace.
        let fresh = get(id.clone()).await.unwrap();
        let age = fresh["evidence_age_s"].as_f64().unwrap();
        assert_eq!(fresh["last_capture_time_s"], 5.0);
        assert_eq!(fresh["gate"], if age <= 0.5 { "on" } else { "stale" }, "{fresh}");
        // Frames stopped: past the bound every read says stale, with the age.
        tokio::time::sleep(Duration::from_millis(800)).await;
        let old = get(id.clone()).await.unwrap();
        assert_eq!(old["gate"], "stale", "{old}");
        assert!(old["evidence_age_s"].as_f64().unwrap() > 0.5, "{old}");
        let info = client
            .get_session(v1::GetSessionRequest { session_id: id.clone() })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(info.gate(), v1::GateLevel::Stale, "{info:?}");
        assert!(info.evidence_age_s.unwrap() > 0.5 && info.last_capture_time_s == Some(5.0), "{info:?}");
        let mut events = client
            .subscribe_decisions(v1::SubscribeDecisionsRequest { session_id: id.clone() })
            .await
            .unwrap()
            .into_inner();
        let first = tokio::time::timeout(Duration::from_secs(10), events.message())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        let Some(v1::decision_event::Event::KeepAlive(k)) = first.event else {
            panic!("a subscription starts with a keep-alive: {first:?}")
        };
        assert_eq!(k.last_gate(), v1::GateLevel::Stale, "{k:?}");
        assert!(k.last_decision_age_s.unwrap() > 0.5, "{k:?}");
        drop(events); // an open subscription would hold the shutdown for its drain time
        server.shutdown().await;
    });
}

/// A WebSocket on a session: its stream, or the JSON error kind of a refused upgrade.
async fn websocket(
    addr: SocketAddr,
    id: &str,
) -> Result<
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    (u16, String),
> {
    match tokio_tungstenite::connect_async(format!("ws://{addr}/v1/sessions/{id}/stream")).await {
        Ok((ws, _)) => Ok(ws),
        Err(tokio_tungstenite::tungstenite::Error::Http(res)) => {
            let body = String::from_utf8_lossy(res.body().as_deref().unwrap_or_default());
            let kind = json(&body)["error"]
                .as_str()
                .unwrap_or_default()
                .to_string();
            Err((res.status().as_u16(), kind))
        }
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn websockets_count_against_the_connection_cap_and_the_session_and_end_with_it() {
    use futures_util::StreamExt;
    let rt = runtime();
    rt.block_on(async {
        let mut config = ServerConfig::default();
        config.http_limits.max_connections = 4;
        config.sessions.max_subscribers = 2;
        let server = serve(config).await;
        let addr = server.http_addr();
        let (a, b) = (create_session(addr), create_session(addr));
        let mut on_a = vec![
            websocket(addr, &a).await.unwrap(),
            websocket(addr, &a).await.unwrap(),
        ];
        let on_b = [
            websocket(addr, &b).await.unwrap(),
            websocket(addr, &b).await.unwrap(),
        ];
        // Four upgraded sockets hold the cap of 4: the probes still answer (on a place past the
        // cap, one request each), anything else is told the connections are full.
        let (probe, models) = tokio::task::spawn_blocking(move || {
            let probe = http(addr, "GET", "/healthz", b"");
            (probe, http(addr, "GET", "/v1/models", b""))
        })
        .await
        .unwrap();
        assert_eq!(probe.0, 200, "{probe:?}");
        assert_eq!(
            (models.0, json(&models.1)["error"].as_str()),
            (503, Some("connections_full")),
            "{models:?}"
        );
        // A session's end closes its sockets and frees their places.
        server.core().delete_session(&a).unwrap();
        for ws in &mut on_a {
            let end = tokio::time::timeout(Duration::from_secs(10), ws.next())
                .await
                .expect("the socket ends within 10 s of its session");
            match end {
                Some(Ok(tokio_tungstenite::tungstenite::Message::Close(Some(f)))) => {
                    assert!(f.reason.contains("ended"), "{f:?}")
                }
                other => panic!("a close frame naming the end, not {other:?}"),
            }
        }
        drop(on_a);
        // Their places come back (at once, or within moments of the close frames).
        let models = tokio::task::spawn_blocking(move || {
            (0..100)
                .map(|_| {
                    std::thread::sleep(Duration::from_millis(50));
                    http(addr, "GET", "/v1/models", b"").0
                })
                .find(|&s| s == 200)
        })
        .await
        .unwrap();
        assert_eq!(models, Some(200), "answered once places are free");
        // 600 WebSockets on one session were all accepted: now 2 (max_subscribers), then 503.
        let third = websocket(addr, &b).await.err();
        assert_eq!(
            third,
            Some((503, "too_many_subscribers".into())),
            "a third on one session"
        );
        drop(on_b);
        server.shutdown().await;
    });
}

#[test]
fn silent_grpc_sockets_are_closed_after_the_handshake_timeout_and_clients_get_in() {
    let rt = runtime();
    rt.block_on(async {
        let mut config = ServerConfig::default();
        config.grpc_limits.max_connections = 4;
        config.grpc_limits.handshake_timeout_ms = 300;
        let server = serve(config).await;
        let grpc = server.grpc_addr();
        // 260 sockets that never sent the preface held every place for good: here 4 hold the cap.
        let closed = tokio::task::spawn_blocking(move || {
            let silent: Vec<_> = (0..4).map(|_| TcpStream::connect(grpc).unwrap()).collect();
            silent
                .into_iter()
                .map(|mut s| closed_by_server(&mut s))
                .collect::<Vec<_>>()
        })
        .await
        .unwrap();
        assert_eq!(
            closed, [true; 4],
            "every silent socket is closed by the server"
        );
        // A client that speaks gets in.
        answered_within_10_s(grpc).await;
        server.shutdown().await;
    });
}

#[test]
fn a_client_arriving_at_a_cap_full_of_silent_grpc_sockets_evicts_the_oldest() {
    let rt = runtime();
    rt.block_on(async {
        let mut config = ServerConfig::default();
        config.grpc_limits.max_connections = 2;
        // Long: only the eviction can free a place within the test's 10 s.
        config.grpc_limits.handshake_timeout_ms = 60_000;
        let server = serve(config).await;
        let grpc = server.grpc_addr();
        let silent: Vec<_> = (0..2).map(|_| TcpStream::connect(grpc).unwrap()).collect();
        // Both hold their places (they were accepted before the client came).
        tokio::time::sleep(Duration::from_millis(300)).await;
        let client = answered_within_10_s(grpc).await;
        // One silent socket was closed by the server (the oldest to reach its wait; the two are
        // accepted within moments of each other), the other keeps its place.
        let closed: Vec<bool> = tokio::task::spawn_blocking(move || {
            let checks: Vec<_> = silent
                .into_iter()
                .map(|mut s| std::thread::spawn(move || closed_by_server(&mut s)))
                .collect();
            checks.into_iter().map(|c| c.join().unwrap()).collect()
        })
        .await
        .unwrap();
        assert_eq!(closed.iter().filter(|&&c| c).count(), 1, "{closed:?}");
        drop(client);
        server.shutdown().await;
    });
}

#[test]
fn a_client_arriving_at_a_cap_full_of_idle_grpc_connections_evicts_the_one_idle_longest_never_a_busy_one()
 {
    let rt = runtime();
    rt.block_on(async {
        let mut config = ServerConfig::default();
        config.grpc_limits.max_connections = 3;
        config.grpc_limits.handshake_timeout_ms = 60_000;
        config.grpc_limits.evict_idle_after_ms = 200;
        let server = serve(config).await;
        let (http_addr, grpc) = (server.http_addr(), server.grpc_addr());
        // The oldest connection holds a subscription open: busy, never evicted.
        let id = tokio::task::spawn_blocking(move || create_session(http_addr))
            .await
            .unwrap();
        let mut watcher = GazeGateClient::connect(format!("http://{grpc}"))
            .await
            .unwrap();
        let mut events = watcher
            .subscribe_decisions(v1::SubscribeDecisionsRequest {
                session_id: id.clone(),
            })
            .await
            .unwrap()
            .into_inner();
        // Two that finish the HTTP/2 handshake (preface and SETTINGS), then only idle.
        let handshaken = || {
            let mut s = TcpStream::connect(grpc).unwrap();
            s.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\x04\0\0\0\0\0")
                .unwrap();
            s
        };
        let mut older = handshaken();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let mut newer = handshaken();
        tokio::time::sleep(Duration::from_millis(400)).await;
        let client = answered_within_10_s(grpc).await;
        let closed = tokio::task::spawn_blocking(move || {
            (
                closed_within(&mut older, Duration::from_secs(10)),
                closed_within(&mut newer, Duration::from_secs(1)),
            )
        })
        .await
        .unwrap();
        assert_eq!(
            closed,
            (true, false),
            "(the one idle longest, the newer idle one)"
        );
        // The subscription lives on: a frame's decision reaches it.
        let (status, body) = tokio::task::spawn_blocking(move || frame(http_addr, &id, 1.0))
            .await
            .unwrap();
        assert_eq!(status, 200, "{body}");
        let decided = tokio::time::timeout(Duration::from_secs(10), async {
            while let Some(e) = events.message().await.unwrap() {
                if matches!(e.event, Some(v1::decision_event::Event::Decision(_))) {
                    return true;
                }
            }
            false
        })
        .await
        .unwrap();
        assert!(decided, "the busy connection's stream ended");
        drop((client, watcher, events));
        server.shutdown().await;
    });
}

/// Whether the server closes `s` within 10 s: it reads to the end (the server's own HTTP/2
/// SETTINGS may come first) or is reset, rather than timing out.
fn closed_by_server(s: &mut TcpStream) -> bool {
    closed_within(s, Duration::from_secs(10))
}

/// Whether the server closes `s` within `wait` (see [`closed_by_server`]).
fn closed_within(s: &mut TcpStream, wait: Duration) -> bool {
    s.set_read_timeout(Some(wait)).unwrap();
    let mut sink = Vec::new();
    match s.read_to_end(&mut sink) {
        Ok(_) => true,
        Err(e) => !matches!(
            e.kind(),
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
        ),
    }
}

/// A gRPC client of `grpc` that connected and had a call answered (`GetSession` of an unknown
/// session: NOT_FOUND) within 10 s.
async fn answered_within_10_s(grpc: SocketAddr) -> GazeGateClient<tonic::transport::Channel> {
    let mut client = tokio::time::timeout(
        Duration::from_secs(10),
        GazeGateClient::connect(format!("http://{grpc}")),
    )
    .await
    .expect("connected within 10 s")
    .unwrap();
    let status = client
        .get_session(v1::GetSessionRequest {
            session_id: "none".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), tonic::Code::NotFound, "{status:?}");
    client
}
