//! The gaze-gate service end to end: a real server on 127.0.0.1 (port 0) with the real ONNX
//! Runtime detector on a freshly exported model (a randomly initialised 2-class yolov9-t at
//! 64 px: the tests check the service, not accuracy), driven over HTTP, gRPC and by the
//! controller's gRPC client.
//!
//! With `conf = 0` every anchor is a candidate, so each frame has `max_det` boxes of both
//! classes; the tests pick gaze points inside a box of one class and outside every box of the
//! other, from the detections the service itself returns for the same image.

use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use burn::prelude::*;
use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient};
use gazegate_models::YoloV9Config;
use gazegate_models::export::{Batch, ExportConfig};
use gazegate_server::{Detection, Gate, GateConfig, GazePoint, OrtDetector, ResolvedGaze, Server, ServerConfig};

use crate::util::{gazegate_in as gazegate, stderr, stdout};

/// The exported model, once per test binary (kept for the binary's life).
pub(crate) fn model() -> &'static Path {
    static MODEL: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &MODEL
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("gate.onnx");
            let model = YoloV9Config::ultralytics_t(2).init(&Device::flex());
            let config = ExportConfig::new(64)
                .with_batch(Batch::Dynamic)
                .with_names(vec!["box-grasped".into(), "box-not-grasped".into()]);
            model.to_onnx(&config).unwrap().save(&path).unwrap();
            (dir, path)
        })
        .1
}

pub(crate) fn test_config() -> ServerConfig {
    let mut c = ServerConfig::default();
    c.http = "127.0.0.1:0".parse().unwrap();
    c.grpc = "127.0.0.1:0".parse().unwrap();
    c.detector.conf = 0.0;
    c.detector.max_det = 300;
    c.detector.intra_threads = 1;
    // Fresh weights give tiny class scores: let the gate read every box.
    c.gate.min_confidence = 0.0;
    c.warmup_runs = 1;
    c.drain_timeout_s = 2.0;
    c.keepalive_ms = 100;
    c
}

pub(crate) fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

pub(crate) fn start(rt: &tokio::runtime::Runtime, config: ServerConfig) -> Server {
    let c = config.detector.clone();
    let detector = OrtDetector::open(model(), c.session(), c.postprocess()).unwrap();
    rt.block_on(async {
        let mut s = Server::start(config, Box::new(detector)).await.unwrap();
        s.ready().await.unwrap();
        s
    })
}

/// A deterministic textured PNG frame.
fn frame_png(seed: u32, w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let v = (x * 7 + y * 13 + seed * 31) ^ (x * y + seed);
        image::Rgb([(v % 251) as u8, (v * 3 % 241) as u8, (v * 5 % 239) as u8])
    });
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
    out
}

struct Reply {
    status: u16,
    headers: HashMap<String, String>,
    body: Vec<u8>,
}

impl Reply {
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
}

/// A minimal HTTP/1.1 client (one request per connection).
fn http(addr: SocketAddr, method: &str, path: &str, content_type: Option<&str>, body: &[u8]) -> Reply {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut head = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n", body.len());
    if let Some(ct) = content_type {
        head.push_str(&format!("Content-Type: {ct}\r\n"));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).unwrap();
    // The server may answer (413) before reading a large body.
    let _ = s.write_all(body);
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("HTTP head");
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let mut lines = head.lines();
    let status = lines.next().unwrap().split(' ').nth(1).unwrap().parse().unwrap();
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    Reply { status, headers, body: raw[split + 4..].to_vec() }
}

fn detections_of(v: &serde_json::Value) -> Vec<Detection> {
    v["detections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| Detection {
            x1: d["x1"].as_f64().unwrap() as f32,
            y1: d["y1"].as_f64().unwrap() as f32,
            x2: d["x2"].as_f64().unwrap() as f32,
            y2: d["y2"].as_f64().unwrap() as f32,
            confidence: d["confidence"].as_f64().unwrap() as f32,
            class_id: d["class_id"].as_u64().unwrap() as u32,
        })
        .collect()
}

/// A pixel inside a box of class `inside` and outside every box of the other class.
fn point_on(dets: &[Detection], inside: u32, w: u32, h: u32) -> Option<(f64, f64)> {
    (0..h).step_by(2).flat_map(|y| (0..w).step_by(2).map(move |x| (x as f64 + 0.5, y as f64 + 0.5))).find(|&(x, y)| {
        dets.iter().any(|d| d.class_id == inside && d.contains(x, y, 0.0)) && !dets.iter().any(|d| d.class_id != inside && d.contains(x, y, 0.0))
    })
}

/// A frame and two gaze points on it: one on a grasped box only, and, when the fresh weights
/// give a not-grasped box apart from the grasped ones, one on that (else `None`).
fn scene(addr: SocketAddr) -> (Vec<u8>, Vec<Detection>, (f64, f64), Option<(f64, f64)>) {
    let mut first_on = None;
    for seed in 0..40 {
        let png = frame_png(seed, 96, 72);
        let r = http(addr, "POST", "/v1/detect", Some("image/png"), &png);
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let v = r.json();
        assert_eq!((v["image_width"].as_u64(), v["image_height"].as_u64()), (Some(96), Some(72)));
        let dets = detections_of(&v);
        match (point_on(&dets, 0, 96, 72), point_on(&dets, 1, 96, 72)) {
            (Some(on), Some(off)) => return (png, dets, on, Some(off)),
            (Some(on), None) if first_on.is_none() => first_on = Some((png, dets, on, None)),
            _ => {}
        }
    }
    first_on.expect("no frame gave a grasped box")
}

#[test]
fn http_frames_drive_the_gate_exactly_like_the_library_gate() {
    let rt = runtime();
    let server = start(&rt, test_config());
    let addr = server.http_addr();
    assert_eq!(http(addr, "GET", "/healthz", None, b"").status, 200);
    assert_eq!(http(addr, "GET", "/readyz", None, b"").status, 200);
    let models = http(addr, "GET", "/v1/models", None, b"").json();
    assert_eq!(models["models"][0]["names"], serde_json::json!(["box-grasped", "box-not-grasped"]));
    assert_eq!(models["models"][0]["imgsz"], 64);

    let (png, dets, on, off) = scene(addr);
    let created = http(addr, "POST", "/v1/sessions", Some("application/json"), br#"{"n_on": 3, "n_off": 2, "rho_on": 1.0, "rho_off": 1.0}"#);
    assert_eq!(created.status, 201);
    let id = created.json()["session_id"].as_str().unwrap().to_string();
    let mut library = Gate::new(GateConfig { n_on: 3, n_off: 2, rho_on: 1.0, rho_off: 1.0, min_confidence: 0.0, ..GateConfig::default() }).unwrap();

    // 4 frames looking at the grasped box, 3 at the not-grasped one, one without gaze.
    let mut plan: Vec<Option<(f64, f64)>> = vec![Some(on); 4];
    plan.extend([off; 3]);
    plan.push(None);
    let mut edges = vec![];
    for (i, gaze) in plan.iter().enumerate() {
        let t = i as f64 * 0.04;
        let path = match gaze {
            Some((x, y)) => format!("/v1/sessions/{id}/frames?timestamp_s={t}&gaze_x={x}&gaze_y={y}&gaze_units=pixels"),
            None => format!("/v1/sessions/{id}/frames?timestamp_s={t}"),
        };
        let r = http(addr, "POST", &path, Some("image/png"), &png);
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let d = r.json();
        let want = library.frame(&dets, &ResolvedGaze::resolve(gaze.map(|(x, y)| GazePoint::pixels(x, y)), 96, 72));
        assert_eq!(d["chi_plus"], want.hits.chi_plus, "frame {i}: {d}");
        assert_eq!(d["chi_minus"], want.hits.chi_minus, "frame {i}");
        assert_eq!(d["r_on"].as_f64().unwrap(), want.r_on, "frame {i}");
        assert_eq!(d["r_off"].as_f64().unwrap(), want.r_off, "frame {i}");
        assert_eq!(d["gate"], if want.level == gazegate_server::GateLevel::On { "on" } else { "off" });
        assert_eq!(d["frame_index"], i);
        edges.push(d["edge"].as_str().unwrap().to_string());
        if gaze.is_none() {
            assert_eq!(d["gaze_status"], "missing");
        }
    }
    // Rising at the third grasped frame (index 2); falling at the second not-grasped (index 5)
    // when the frame has a not-grasped box to look at.
    let falls = u64::from(off.is_some());
    let mut want = vec!["none", "none", "rising", "none", "none", "none", "none", "none"];
    if off.is_some() {
        want[5] = "falling";
    }
    assert_eq!(edges, want);
    let info = http(addr, "GET", &format!("/v1/sessions/{id}"), None, b"").json();
    assert_eq!((info["frames"].as_u64(), info["rising_edges"].as_u64(), info["falling_edges"].as_u64()), (Some(8), Some(1), Some(falls)));
    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, b"").body).unwrap();
    for name in ["gazegate_gate_edges_total{direction=\"rising\"} 1", "gazegate_inference_batch_size_count", "route=\"/v1/sessions/{id}/frames\""] {
        assert!(metrics.contains(name), "{name} not in\n{metrics}");
    }
    assert_eq!(http(addr, "DELETE", &format!("/v1/sessions/{id}"), None, b"").status, 204);
    let gone = http(addr, "GET", &format!("/v1/sessions/{id}"), None, b"");
    assert_eq!((gone.status, gone.json()["error"].as_str()), (404, Some("unknown_session")));

    // Gaze posted separately pairs with the frame nearest in time (20 ms tolerance).
    let s2 = http(addr, "POST", "/v1/sessions", Some("application/json"), b"{}").json()["session_id"].as_str().unwrap().to_string();
    let batch = serde_json::json!({"samples": [
        {"timestamp_s": 1.000, "x": on.0 / 96.0, "y": on.1 / 72.0},
        {"timestamp_s": 1.010, "x": null, "y": null},
    ]});
    let g = http(addr, "POST", &format!("/v1/sessions/{s2}/gaze"), Some("application/json"), batch.to_string().as_bytes());
    assert_eq!(g.json()["accepted"], 2);
    let near = http(addr, "POST", &format!("/v1/sessions/{s2}/frames?timestamp_s=1.004"), Some("image/png"), &png).json();
    assert_eq!((near["gaze_status"].as_str(), near["chi_plus"].as_bool()), (Some("valid"), Some(true)));
    let blink = http(addr, "POST", &format!("/v1/sessions/{s2}/frames?timestamp_s=1.009"), Some("image/png"), &png).json();
    assert_eq!(blink["gaze_status"], "invalid", "the missing sample at 1.010 is nearest");
    let far = http(addr, "POST", &format!("/v1/sessions/{s2}/frames?timestamp_s=1.2"), Some("image/png"), &png).json();
    assert_eq!(far["gaze_status"], "missing");

    // The OpenAPI document served is the checked-in one.
    let served: serde_json::Value = http(addr, "GET", "/openapi.json", None, b"").json();
    let checked_in: serde_json::Value = serde_json::from_str(&std::fs::read_to_string("server/openapi.json").unwrap()).unwrap();
    assert_eq!(served, checked_in, "server/openapi.json is stale: GAZEGATE_UPDATE_OPENAPI=1 cargo test -p gazegate-server");
    rt.block_on(server.shutdown());
}

#[test]
fn bad_requests_get_a_json_4xx_naming_the_problem() {
    let rt = runtime();
    let mut config = test_config();
    config.max_body_bytes = 4096;
    let server = start(&rt, config);
    let addr = server.http_addr();
    let id = http(addr, "POST", "/v1/sessions", Some("application/json"), b"{}").json()["session_id"].as_str().unwrap().to_string();
    let frames = format!("/v1/sessions/{id}/frames?timestamp_s=0");
    let png = frame_png(1, 32, 24);
    let cases: Vec<(&str, String, Option<&str>, Vec<u8>, u16, &str, &str)> = vec![
        ("POST", "/v1/sessions".into(), Some("application/json"), b"{not json".to_vec(), 400, "bad_json", ""),
        ("POST", "/v1/sessions".into(), Some("text/plain"), b"{}".to_vec(), 415, "unsupported_media_type", ""),
        ("POST", "/v1/sessions".into(), Some("application/json"), br#"{"n_onn": 3}"#.to_vec(), 422, "bad_json", "n_onn"),
        ("POST", "/v1/sessions".into(), Some("application/json"), br#"{"rho_on": 1.5}"#.to_vec(), 422, "invalid_parameter", "rho_on"),
        ("POST", frames.clone(), Some("text/plain"), png.clone(), 415, "unsupported_media_type", "image/jpeg"),
        ("POST", frames.clone(), Some("image/png"), b"GIF89a not an image".to_vec(), 400, "bad_image", "JPEG or PNG"),
        ("POST", frames.clone(), Some("image/png"), vec![0x89; 10_000], 413, "body_too_large", ""),
        ("POST", "/v1/sessions/nope/frames?timestamp_s=0".into(), Some("image/png"), png.clone(), 404, "unknown_session", "nope"),
        ("POST", format!("{frames}&gaze_x=NaN&gaze_y=0.5"), Some("image/png"), png.clone(), 422, "invalid_gaze", "gaze_x"),
        ("POST", format!("{frames}&gaze_x=0.5"), Some("image/png"), png.clone(), 400, "invalid_gaze", "both"),
        ("POST", format!("/v1/sessions/{id}/frames"), Some("image/png"), png.clone(), 400, "missing_timestamp", "timestamp_s"),
        ("POST", format!("{frames}&timestamp_s=x"), Some("image/png"), png.clone(), 400, "bad_query", ""),
        ("GET", "/v1/nowhere".into(), None, vec![], 404, "not_found", ""),
    ];
    for (method, path, ct, body, status, kind, names) in cases {
        let r = http(addr, method, &path, ct, &body);
        let v = r.json();
        assert_eq!((r.status, v["error"].as_str().unwrap()), (status, kind), "{method} {path}: {v}");
        assert!(v["message"].as_str().unwrap().contains(names), "{method} {path}: {v}");
    }
    rt.block_on(server.shutdown());
}

#[test]
fn overload_answers_503_and_resource_exhausted_and_every_accepted_frame_is_answered() {
    let rt = runtime();
    let mut config = test_config();
    // The first frame of a batch waits 150 ms for a second one; meanwhile the queue (1) is
    // full and everything else is refused at once.
    config.scheduler.queue_capacity = 1;
    config.scheduler.max_batch = 4;
    config.scheduler.max_wait_ms = 150.0;
    let server = start(&rt, config);
    let addr = server.http_addr();
    let png = frame_png(2, 64, 48);
    let replies: Vec<Reply> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..12).map(|_| s.spawn(|| http(addr, "POST", "/v1/detect", Some("image/png"), &png))).collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let ok = replies.iter().filter(|r| r.status == 200).count();
    let busy: Vec<_> = replies.iter().filter(|r| r.status == 503).collect();
    assert_eq!(ok + busy.len(), 12, "only 200 or 503: {:?}", replies.iter().map(|r| r.status).collect::<Vec<_>>());
    assert!(ok >= 1 && !busy.is_empty(), "ok {ok}, busy {}", busy.len());
    for r in &busy {
        assert_eq!(r.headers.get("retry-after").map(String::as_str), Some("1"));
        assert_eq!(r.json()["error"], "overloaded");
    }

    let grpc = format!("http://{}", server.grpc_addr());
    let codes: Vec<Result<usize, tonic::Code>> = rt.block_on(async {
        let client = GazeGateClient::connect(grpc).await.unwrap();
        let calls = (0..12).map(|_| {
            let mut c = client.clone();
            let image = png.clone();
            async move { c.detect(v1::DetectRequest { image }).await.map(|r| r.into_inner().detections.len()).map_err(|s| s.code()) }
        });
        futures_util::future::join_all(calls).await
    });
    assert!(codes.iter().all(|c| matches!(c, Ok(1..) | Err(tonic::Code::ResourceExhausted))), "{codes:?}");
    assert!(codes.iter().any(|c| c.is_err()) && codes.iter().any(|c| c.is_ok()), "{codes:?}");
    // Still healthy afterwards.
    assert_eq!(http(addr, "GET", "/readyz", None, b"").status, 200);
    let metrics = String::from_utf8(http(addr, "GET", "/metrics", None, b"").body).unwrap();
    assert!(metrics.contains("gazegate_rejections_total{reason=\"queue_full\"}"), "{metrics}");
    rt.block_on(server.shutdown());
}

#[test]
fn grpc_streams_frames_and_the_controller_client_receives_the_edge_then_falls_back() {
    use gazegate_controller::{GateClient, GateClientConfig, GateLevel, GateSource, LinkState, SharedGate};
    let rt = runtime();
    let server = start(&rt, test_config());
    let (png, _, on, _) = scene(server.http_addr());
    let grpc = format!("http://{}", server.grpc_addr());

    let mut client = rt.block_on(GazeGateClient::connect(grpc.clone())).unwrap();
    let params = v1::GateParams { n_on: Some(3), rho_on: Some(1.0), ..Default::default() };
    let session = rt.block_on(client.create_session(v1::CreateSessionRequest { params: Some(params) })).unwrap().into_inner();
    assert_eq!(session.params.as_ref().unwrap().n_on, Some(3));
    let id = session.session_id.clone();

    // The controller follows the session.
    let (publisher, mut gate) = SharedGate::new();
    let t0 = Instant::now();
    let mut cfg = GateClientConfig::new(grpc.clone(), id.clone());
    cfg.backoff_min_s = 0.05;
    let follower = GateClient::spawn(cfg, publisher, move || t0.elapsed().as_secs_f64()).unwrap();
    let wait_for = |gate: &mut SharedGate, what: &str, f: &dyn Fn(&gazegate_controller::GateSample) -> bool| {
        let start = Instant::now();
        loop {
            let s = gate.sample(0.0);
            if f(&s) {
                return s;
            }
            assert!(start.elapsed() < Duration::from_secs(10), "timed out waiting for {what}: {s:?}");
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    wait_for(&mut gate, "the subscription", &|s| s.link == LinkState::Up);

    // Gaze as a separate batch (normalized, 50 Hz), frames at 25 fps without their own gaze.
    let mut requests = vec![v1::StreamFramesRequest { item: Some(v1::stream_frames_request::Item::SessionId(id.clone())) }];
    let samples = (0..10)
        .map(|k| v1::GazeSample { timestamp_s: k as f64 * 0.02, x: on.0 / 96.0, y: on.1 / 72.0, units: v1::GazeUnits::Normalized as i32 })
        .collect();
    requests.push(v1::StreamFramesRequest { item: Some(v1::stream_frames_request::Item::Gaze(v1::GazeBatch { samples })) });
    for i in 0..5 {
        let frame = v1::Frame { timestamp_s: i as f64 * 0.04, image: png.clone(), gaze: None };
        requests.push(v1::StreamFramesRequest { item: Some(v1::stream_frames_request::Item::Frame(frame)) });
    }
    let decisions: Vec<v1::FrameDecision> = rt.block_on(async {
        let mut out = client.stream_frames(tokio_stream::iter(requests)).await.unwrap().into_inner();
        let mut v = vec![];
        while let Some(d) = out.message().await.unwrap() {
            v.push(d);
        }
        v
    });
    assert_eq!(decisions.len(), 5);
    let edges: Vec<i32> = decisions.iter().map(|d| d.edge).collect();
    assert_eq!(edges, [0, 0, v1::Edge::Rising as i32, 0, 0], "{decisions:?}");
    assert!(decisions.iter().all(|d| d.chi_plus && d.gaze_status() == v1::GazeStatus::Valid));
    let s = wait_for(&mut gate, "the gate to go on", &|s| s.latest.is_some_and(|d| d.level == GateLevel::On));
    assert_eq!(s.link, LinkState::Up);
    assert!(follower.stats().decisions.load(std::sync::atomic::Ordering::Relaxed) >= 3);

    // Health and reflection.
    rt.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(grpc.clone()).unwrap().connect().await.unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
        let h = health.check(tonic_health::pb::HealthCheckRequest { service: gazegate_api::SERVICE_NAME.into() }).await.unwrap();
        assert_eq!(h.into_inner().status(), tonic_health::pb::health_check_response::ServingStatus::Serving);
        use tonic_reflection::pb::v1::{ServerReflectionRequest, server_reflection_client::ServerReflectionClient, server_reflection_request::MessageRequest, server_reflection_response::MessageResponse};
        let mut refl = ServerReflectionClient::new(channel);
        let req = ServerReflectionRequest { host: String::new(), message_request: Some(MessageRequest::ListServices(String::new())) };
        let mut resp = refl.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
        let Some(MessageResponse::ListServicesResponse(list)) = resp.message().await.unwrap().unwrap().message_response else { panic!("no list") };
        let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        assert!(names.contains(&gazegate_api::SERVICE_NAME.to_string()) && names.iter().any(|n| n == "grpc.health.v1.Health"), "{names:?}");
    });

    // The server goes away: the controller's link drops (posture-only), no fault.
    rt.block_on(server.shutdown());
    wait_for(&mut gate, "the link to drop", &|s| s.link == LinkState::Down);
    follower.stop();
}

#[test]
fn the_control_loop_follows_the_served_gate_and_falls_back_when_the_server_dies() {
    use gazegate_controller::{GateClient, GateClientConfig, GateView, MonotonicClock, SafetyState, SharedGate, SimSetup, Tick, run_loop};
    use std::sync::atomic::Ordering;
    let rt = runtime();
    let server = start(&rt, test_config());
    let (png, _, on, _) = scene(server.http_addr());
    let grpc = format!("http://{}", server.grpc_addr());
    let mut client = rt.block_on(GazeGateClient::connect(grpc.clone())).unwrap();
    let params = v1::GateParams { n_on: Some(3), rho_on: Some(1.0), ..Default::default() };
    let id = rt.block_on(client.create_session(v1::CreateSessionRequest { params: Some(params) })).unwrap().into_inner().session_id;

    // The controller client and the 1 kHz loop on the simulated exoskeleton share one clock origin.
    let (publisher, mut gate) = SharedGate::new();
    let t0 = Instant::now();
    let mut cfg = GateClientConfig::new(grpc.clone(), id.clone());
    cfg.backoff_min_s = 0.05;
    let follower = GateClient::spawn(cfg, publisher, move || t0.elapsed().as_secs_f64()).unwrap();
    let control = std::thread::spawn(move || {
        let (mut controller, mut plant) = SimSetup::default().rig().unwrap();
        let mut clock = MonotonicClock::default();
        let mut seen: Vec<(f64, GateView, SafetyState)> = Vec::new();
        let mut sink = |t: &Tick, _applied: f64, s: SafetyState| {
            seen.push((t.t_s, t.gate, s));
            std::ops::ControlFlow::Continue(())
        };
        let summary = run_loop(&mut controller, &mut plant, &mut gate, &mut clock, 3.0, &mut sink).unwrap();
        (summary, seen)
    });
    let started = Instant::now();
    while follower.stats().connects.load(Ordering::Relaxed) == 0 {
        assert!(started.elapsed() < Duration::from_secs(10), "the controller client never subscribed");
        std::thread::sleep(Duration::from_millis(10));
    }

    // The wearer fixates a grasped box for 5 frames: the served gate goes on.
    let mut requests = vec![v1::StreamFramesRequest { item: Some(v1::stream_frames_request::Item::SessionId(id.clone())) }];
    for i in 0..5 {
        let gaze = v1::GazeSample { timestamp_s: i as f64 * 0.04, x: on.0 / 96.0, y: on.1 / 72.0, units: v1::GazeUnits::Normalized as i32 };
        let frame = v1::Frame { timestamp_s: i as f64 * 0.04, image: png.clone(), gaze: Some(gaze) };
        requests.push(v1::StreamFramesRequest { item: Some(v1::stream_frames_request::Item::Frame(frame)) });
    }
    let edges: Vec<i32> = rt.block_on(async {
        let mut out = client.stream_frames(tokio_stream::iter(requests)).await.unwrap().into_inner();
        let mut v = vec![];
        while let Some(d) = out.message().await.unwrap() {
            v.push(d.edge);
        }
        v
    });
    assert!(edges.contains(&(v1::Edge::Rising as i32)), "{edges:?}");
    std::thread::sleep(Duration::from_millis(400));
    // The server dies mid-run.
    let killed_at = t0.elapsed().as_secs_f64();
    rt.block_on(server.shutdown());

    let (summary, seen) = control.join().unwrap();
    follower.stop();
    assert!(summary.ticks > 1500, "{} ticks in 3 s", summary.ticks);
    assert!(seen.iter().any(|(_, g, _)| *g == GateView::On), "the loop saw the served gate on");
    let last = seen.last().unwrap();
    assert!(last.0 > killed_at + 0.5, "the loop kept running after the server died");
    assert_eq!(last.1, GateView::Unavailable, "posture-only after the link dropped");
    assert!(
        seen.iter().all(|(_, _, s)| matches!(s, SafetyState::Normal)),
        "losing the server is a fallback, not a fault: {:?}",
        seen.iter().find(|(_, _, s)| !matches!(s, SafetyState::Normal))
    );
    assert!(matches!(summary.final_safety, SafetyState::Normal));
}

#[test]
fn idle_sessions_expire_the_table_is_bounded_and_shutdown_drains() {
    let rt = runtime();
    let mut config = test_config();
    config.sessions.idle_s = 0.2;
    config.sessions.max_sessions = 2;
    config.scheduler.max_batch = 2;
    config.scheduler.max_wait_ms = 300.0;
    let server = start(&rt, config);
    let addr = server.http_addr();
    let a = http(addr, "POST", "/v1/sessions", Some("application/json"), b"{}").json()["session_id"].as_str().unwrap().to_string();
    assert_eq!(http(addr, "POST", "/v1/sessions", Some("application/json"), b"{}").status, 201);
    let full = http(addr, "POST", "/v1/sessions", Some("application/json"), b"{}");
    assert_eq!((full.status, full.json()["error"].as_str()), (503, Some("too_many_sessions")));
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(http(addr, "GET", &format!("/v1/sessions/{a}"), None, b"").status, 404, "expired after 0.2 s idle");
    assert_eq!(http(addr, "POST", "/v1/sessions", Some("application/json"), b"{}").status, 201, "room again");

    // A detect request waits 300 ms in the batcher; shutdown starts meanwhile and lets it finish.
    let png = frame_png(3, 64, 48);
    let in_flight = std::thread::spawn(move || http(addr, "POST", "/v1/detect", Some("image/png"), &png));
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
    std::fs::write(root.join("serve.toml"), "warmup_runs = 1\n[detector]\nintra_threads = 1\n").unwrap();
    let exe = env!("CARGO_BIN_EXE_gazegate");
    let mut child = std::process::Command::new(exe)
        .args(["serve", "--model", model().to_str().unwrap(), "--config", "serve.toml", "--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0"])
        .current_dir(root)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    assert!(line.contains("model gate (imgsz 64, 2 classes)"), "{line}");
    let http_addr: SocketAddr = line.split("http://").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
    let mut ready = String::new();
    std::io::BufRead::read_line(&mut out, &mut ready).unwrap();
    assert_eq!(ready.trim(), "ready");
    assert_eq!(http(http_addr, "GET", "/readyz", None, b"").status, 200);
    let term = std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(term.success());
    let status = child.wait().unwrap();
    assert!(status.success(), "graceful exit on SIGTERM: {status:?}");

    // The controller against a server that is not there: posture-only, no fault.
    let ctl = gazegate(&["control", "--server", "http://127.0.0.1:9", "--session", "s", "--device", "sim", "--duration-s", "0.3"], root);
    assert!(ctl.status.success(), "{}", stderr(&ctl));
    assert!(stdout(&ctl).contains("gate service: 0 connections"), "{}", stdout(&ctl));
}

#[test]
fn replay_streams_a_synth_recording_through_grpc_and_writes_the_timeline() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let synth = gazegate(&["dataset", "synth", "--out", "rec", "--images", "6", "--seed", "3", "--imgsz", "96,72"], root);
    assert!(synth.status.success(), "{}", stderr(&synth));
    let rt = runtime();
    let server = start(&rt, test_config());
    let url = format!("http://{}", server.grpc_addr());
    let out = gazegate(&["replay", "rec", "--server", &url, "--fps", "50", "--n-on", "2", "--out", "timeline.csv"], root);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stdout(&out).contains("replayed 6 frames"), "{}", stdout(&out));
    let text = std::fs::read_to_string(root.join("timeline.csv")).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(rows[0], "frame,timestamp_s,image,gaze_x_px,gaze_y_px,gaze_status,chi_plus,chi_minus,r_on,r_off,gate,edge,latency_ms");
    assert_eq!(rows.len(), 7, "{text}");
    // Frame 1 at 1/50 s; synth gaze is always inside the frame.
    let second: Vec<&str> = rows[2].split(',').collect();
    assert_eq!((second[0], second[1], second[5]), ("1", "0.0200", "valid"), "{text}");
    let bad = gazegate(&["replay", "nowhere", "--server", &url], root);
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr(&bad).contains("nowhere/gaze.csv"), "{}", stderr(&bad));
    rt.block_on(server.shutdown());
}
