//! What the gaze-gate service tests share: the exported model, a server on loopback, frames,
//! a minimal HTTP client, gRPC session and stream helpers, the controller's follower, and the
//! library gate the served decisions are checked against.
//!
//! With `conf = 0` every anchor is a candidate, so each frame has `max_det` boxes of both
//! classes; [`scene`] picks gaze points inside a box of one class and outside every box of the
//! other, from the detections the service itself returns for the same image.

use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use burn::prelude::*;
use gazegate_api::v1::{self, gaze_gate_client::GazeGateClient, stream_frames_request::Item};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use gazegate_controller::{
    GateClient, GateClientConfig, MonotonicClock, SafetyState, SharedGate, State, Tick, run_loop,
};
use gazegate_models::YoloV9Config;
use gazegate_models::export::{Batch, ExportConfig};
use gazegate_server::gate::{XyxyPx, contains};
use gazegate_server::{
    Detection, Gate, GateConfig, GateLevel, GazePoint, ResolvedGaze, Server, ServerConfig,
    detector_instances,
};
use tonic::transport::Channel;

/// The frame size [`scene`] uses.
pub const SCENE_W: u32 = 96;
/// The frame size [`scene`] uses.
pub const SCENE_H: u32 = 72;

/// The exported model, once per test binary (kept for the binary's life): a randomly initialised
/// 2-class yolov9-t at 64 px with a dynamic batch (the tests check the service, not accuracy).
/// The seed is fixed: unseeded, about one draw in many gave no frame of [`scene`] a grasped box.
pub fn model() -> &'static Path {
    static MODEL: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &MODEL
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("gate.onnx");
            export_model(64).save(&path).unwrap();
            (dir, path)
        })
        .1
}

/// The seeded test model of [`model`], exported at `imgsz`.
pub fn export_model(imgsz: usize) -> gazegate_models::export::OnnxModel {
    let device = Device::flex();
    device.seed(1);
    let model = YoloV9Config::ultralytics_t(2).init(&device);
    let config = ExportConfig::new(imgsz)
        .with_batch(Batch::Dynamic)
        .with_names(vec!["box-grasped".into(), "box-not-grasped".into()]);
    model.to_onnx(&config).unwrap()
}

/// A free loopback port (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process killed (and reaped) when dropped.
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Loopback on free ports, every box a candidate, one ORT thread, quick warm-up and drain.
pub fn test_config() -> ServerConfig {
    let mut c = ServerConfig {
        http: "127.0.0.1:0".parse().unwrap(),
        grpc: "127.0.0.1:0".parse().unwrap(),
        ..Default::default()
    };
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

/// [`test_config`] for the replay tests, which check what the timeline says of every frame:
/// sessions evaluate every frame (`sessions.frame_policy = "every_frame"`), so that a loaded
/// machine's slow inference drops none of a replay paced like the glasses (what drops do is
/// `realtime.rs`'s).
pub fn offline_config() -> ServerConfig {
    let mut c = test_config();
    c.sessions.frame_policy = gazegate_server::FramePolicy::EveryFrame;
    c
}

/// A 2-worker runtime (the reference machine's cores).
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// The real server on [`model`], started and warmed.
pub fn start(rt: &tokio::runtime::Runtime, config: ServerConfig) -> Server {
    start_on(rt, model(), config).unwrap()
}

/// The real server on [`model`] with every detector run padded to `per_run` (a detector slower
/// than the frames), started and warmed.
pub fn start_slowed(
    rt: &tokio::runtime::Runtime,
    config: ServerConfig,
    per_run: Duration,
) -> Server {
    rt.block_on(async {
        let instances = detector_instances(model(), &config.detector).await.unwrap();
        let slowed = gazegate_server::SlowedDetector::all(instances, per_run);
        let mut s = Server::start(config, slowed).await.unwrap();
        s.ready().await.unwrap();
        s
    })
}

/// The real server on the model file `onnx` (run as `config.detector` says: in process, or on
/// its remote server), started and warmed.
pub fn start_on(
    rt: &tokio::runtime::Runtime,
    onnx: &Path,
    config: ServerConfig,
) -> gazegate_server::Result<Server> {
    rt.block_on(async {
        let instances = detector_instances(onnx, &config.detector).await?;
        let mut s = Server::start(config, instances).await?;
        s.ready().await?;
        Ok(s)
    })
}

/// A deterministic textured PNG frame.
pub fn frame_png(seed: u32, w: u32, h: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        let v = (x * 7 + y * 13 + seed * 31) ^ (x * y + seed);
        image::Rgb([(v % 251) as u8, (v * 3 % 241) as u8, (v * 5 % 239) as u8])
    });
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

/// An HTTP answer.
pub struct Reply {
    pub status: u16,
    pub headers: HashMap<String, String>,
    pub body: Vec<u8>,
}

impl Reply {
    /// The body as JSON (panics with the body when it is not).
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
}

/// A minimal HTTP/1.1 client (one request per connection).
pub fn http(
    addr: SocketAddr,
    method: &str,
    path: &str,
    content_type: Option<&str>,
    body: &[u8],
) -> Reply {
    http_with(addr, method, path, content_type, &[], body)
}

/// [`http`] with extra request headers.
pub fn http_with(
    addr: SocketAddr,
    method: &str,
    path: &str,
    content_type: Option<&str>,
    extra: &[(&str, &str)],
    body: &[u8],
) -> Reply {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let mut head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    if let Some(ct) = content_type {
        head.push_str(&format!("Content-Type: {ct}\r\n"));
    }
    for (k, v) in extra {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    s.write_all(head.as_bytes()).unwrap();
    // The server may answer (413) before reading a large body.
    let _ = s.write_all(body);
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("HTTP head");
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let mut lines = head.lines();
    let status = lines
        .next()
        .unwrap()
        .split(' ')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    Reply {
        status,
        headers,
        body: raw[split + 4..].to_vec(),
    }
}

/// A new session over HTTP with these gate parameters (JSON); its id.
pub fn http_session(addr: SocketAddr, params: &str) -> String {
    let created = http(
        addr,
        "POST",
        "/v1/sessions",
        Some("application/json"),
        params.as_bytes(),
    );
    assert_eq!(
        created.status,
        201,
        "{}",
        String::from_utf8_lossy(&created.body)
    );
    created.json()["session_id"].as_str().unwrap().to_string()
}

/// The detections of a JSON answer.
pub fn detections_of(v: &serde_json::Value) -> Vec<Detection> {
    let f = |d: &serde_json::Value, k: &str| d[k].as_f64().unwrap() as f32;
    v["detections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| Detection {
            bbox: XyxyPx {
                x1: f(d, "x1"),
                y1: f(d, "y1"),
                x2: f(d, "x2"),
                y2: f(d, "y2"),
            },
            score: f(d, "confidence"),
            class: d["class_id"].as_u64().unwrap() as usize,
        })
        .collect()
}

/// A pixel inside a box of class `inside` and outside every box of the other class.
pub fn point_on(dets: &[Detection], inside: usize, w: u32, h: u32) -> Option<(f64, f64)> {
    (0..h)
        .step_by(2)
        .flat_map(|y| {
            (0..w)
                .step_by(2)
                .map(move |x| (x as f64 + 0.5, y as f64 + 0.5))
        })
        .find(|&(x, y)| {
            dets.iter()
                .any(|d| d.class == inside && contains(d, x, y, 0.0))
                && !dets
                    .iter()
                    .any(|d| d.class != inside && contains(d, x, y, 0.0))
        })
}

/// A test scene: the frame, its detections, a gaze on a grasped box, and one on a not-grasped box.
pub type Scene = (Vec<u8>, Vec<Detection>, (f64, f64), Option<(f64, f64)>);

/// A [`SCENE_W`] x [`SCENE_H`] frame, its detections (from `POST /v1/detect`) and two gaze points
/// on it in pixels: one on a grasped box only, and, when the fresh weights give a not-grasped
/// box apart from the grasped ones, one on that (else `None`).
pub fn scene(addr: SocketAddr) -> Scene {
    let (w, h) = (SCENE_W, SCENE_H);
    let mut first_on = None;
    for seed in 0..40 {
        let png = frame_png(seed, w, h);
        let r = http(addr, "POST", "/v1/detect", Some("image/png"), &png);
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        let v = r.json();
        assert_eq!(
            (v["image_width"].as_u64(), v["image_height"].as_u64()),
            (Some(u64::from(w)), Some(u64::from(h)))
        );
        let dets = detections_of(&v);
        match (point_on(&dets, 0, w, h), point_on(&dets, 1, w, h)) {
            (Some(on), Some(off)) => return (png, dets, on, Some(off)),
            (Some(on), None) if first_on.is_none() => first_on = Some((png, dets, on, None)),
            _ => {}
        }
    }
    first_on.expect("no frame gave a grasped box")
}

/// The library gate the served decisions are compared with.
pub struct LibraryGate {
    gate: Gate,
    dets: Vec<Detection>,
}

impl LibraryGate {
    /// A gate with these windows and thresholds over the scene's detections (every box read).
    pub fn new(n_on: usize, n_off: usize, rho_on: f64, rho_off: f64, dets: &[Detection]) -> Self {
        let config = GateConfig {
            n_on,
            n_off,
            rho_on,
            rho_off,
            min_confidence: 0.0,
            ..GateConfig::default()
        };
        Self {
            gate: Gate::new(config).unwrap(),
            dets: dets.to_vec(),
        }
    }

    /// Feed the next frame (gaze in scene pixels, or none) and check the served JSON decision
    /// `d` against it field by field; returns the served edge.
    pub fn check(&mut self, i: usize, gaze: Option<(f64, f64)>, d: &serde_json::Value) -> String {
        let resolved =
            ResolvedGaze::resolve(gaze.map(|(x, y)| GazePoint::pixels(x, y)), SCENE_W, SCENE_H);
        let want = self.gate.frame(&self.dets, &resolved);
        assert_eq!(d["chi_plus"], want.hits.chi_plus, "frame {i}: {d}");
        assert_eq!(d["chi_minus"], want.hits.chi_minus, "frame {i}: {d}");
        assert_eq!(d["r_on"].as_f64().unwrap(), want.r_on, "frame {i}: {d}");
        assert_eq!(d["r_off"].as_f64().unwrap(), want.r_off, "frame {i}: {d}");
        assert_eq!(
            d["gate"],
            if want.level == GateLevel::On {
                "on"
            } else {
                "off"
            },
            "frame {i}: {d}"
        );
        assert_eq!(d["frame_index"], i, "frame {i}: {d}");
        if gaze.is_none() {
            assert_eq!(d["gaze_status"], "missing", "frame {i}: {d}");
        }
        d["edge"].as_str().unwrap().to_string()
    }
}

/// The edges [`LibraryGate`] gives for the plan "4 frames on the grasped box, 3 on the
/// not-grasped one, one without gaze" at N_on 3, N_off 2, rho 1: rising at the third grasped
/// frame (index 2); falling at the second not-grasped one (index 5) when there is one.
pub fn planned_edges(has_off: bool) -> Vec<&'static str> {
    let mut want = vec![
        "none", "none", "rising", "none", "none", "none", "none", "none",
    ];
    if has_off {
        want[5] = "falling";
    }
    want
}

/// The gaze plan [`planned_edges`] describes.
pub fn gaze_plan(on: (f64, f64), off: Option<(f64, f64)>) -> Vec<Option<(f64, f64)>> {
    let mut plan = vec![Some(on); 4];
    plan.extend([off; 3]);
    plan.push(None);
    plan
}

/// A gRPC client and a new session with `n_on` 3, `rho_on` 1 (its id).
pub fn grpc_session(rt: &tokio::runtime::Runtime, url: &str) -> (GazeGateClient<Channel>, String) {
    let mut client = rt
        .block_on(GazeGateClient::connect(url.to_string()))
        .unwrap();
    let params = v1::GateParams {
        n_on: Some(3),
        rho_on: Some(1.0),
        ..Default::default()
    };
    let session = rt
        .block_on(client.create_session(v1::CreateSessionRequest {
            params: Some(params),
        }))
        .unwrap()
        .into_inner();
    assert_eq!(session.params.as_ref().unwrap().n_on, Some(3));
    (client, session.session_id)
}

/// The first `StreamFrames` message: the session.
pub fn open_stream(id: &str) -> v1::StreamFramesRequest {
    v1::StreamFramesRequest {
        item: Some(Item::SessionId(id.to_string())),
    }
}

/// A `StreamFrames` frame at `t` (s), optionally with its own normalized gaze.
pub fn frame_request(t: f64, image: &[u8], gaze: Option<(f64, f64)>) -> v1::StreamFramesRequest {
    let gaze = gaze.map(|(x, y)| v1::GazeSample {
        timestamp_s: t,
        x,
        y,
        units: v1::GazeUnits::Normalized as i32,
    });
    v1::StreamFramesRequest {
        item: Some(Item::Frame(v1::Frame {
            timestamp_s: t,
            image: image.to_vec(),
            gaze,
        })),
    }
}

/// A `StreamFrames` call opened with `first` (the session's message), fed through the sender.
pub async fn frame_call(
    client: &mut GazeGateClient<Channel>,
    first: v1::StreamFramesRequest,
) -> (
    tokio::sync::mpsc::Sender<v1::StreamFramesRequest>,
    tonic::Streaming<v1::FrameDecision>,
) {
    let (tx, rx) = tokio::sync::mpsc::channel(64);
    tx.send(first).await.unwrap();
    let out = client
        .stream_frames(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    (tx, out)
}

/// Send `requests` in one `StreamFrames` call, each frame after the decision of the one
/// before (one frame in flight, so the service drops none), and collect every decision until
/// the stream ends.
pub fn stream_decisions(
    rt: &tokio::runtime::Runtime,
    client: &mut GazeGateClient<Channel>,
    requests: Vec<v1::StreamFramesRequest>,
) -> Vec<v1::FrameDecision> {
    rt.block_on(async {
        let mut requests = requests.into_iter();
        // The first message (the session) opens the call.
        let first = requests.next().expect("the session's message");
        let (tx, mut out) = frame_call(client, first).await;
        let mut v = vec![];
        for r in requests {
            let frame = matches!(r.item, Some(Item::Frame(_)));
            tx.send(r).await.unwrap();
            if frame {
                v.push(out.message().await.unwrap().expect("a decision"));
            }
        }
        drop(tx);
        while let Some(d) = out.message().await.unwrap() {
            v.push(d);
        }
        v
    })
}

/// The controller's client following `id` (quick reconnects), its gate, and the clock origin.
pub fn follow(url: &str, id: &str) -> (GateClient, SharedGate, Instant) {
    let (publisher, gate) = SharedGate::new();
    let t0 = Instant::now();
    let mut cfg = GateClientConfig::new(url.to_string(), id.to_string());
    cfg.backoff_min_s = 0.05;
    let follower = GateClient::spawn(cfg, publisher, move || t0.elapsed().as_secs_f64()).unwrap();
    (follower, gate, t0)
}

/// The 1 kHz loop of `setup` on the simulated wearer behind the safety layer, on the clock of
/// `t0`, following `gate` for `seconds`, on its own thread: every tick with its safety state,
/// and the gate. It returns once the wearer bends to pick (when the glasses' frames show the
/// grasp).
pub fn wearer_bending(
    setup: gazegate_controller::SimSetup,
    mut gate: SharedGate,
    t0: Instant,
    seconds: f64,
) -> std::thread::JoinHandle<(Vec<(Tick, SafetyState)>, SharedGate)> {
    let bending = Arc::new(AtomicBool::new(false));
    let in_loop = Arc::clone(&bending);
    let control = std::thread::spawn(move || {
        let (mut controller, mut plant) = setup.rig().unwrap();
        let mut clock = MonotonicClock::from_origin(t0);
        let mut seen = Vec::new();
        let mut sink = |t: &Tick, _applied: f64, s: SafetyState| {
            if t.state == State::BendToPick {
                in_loop.store(true, Ordering::Relaxed);
            }
            seen.push((*t, s));
            std::ops::ControlFlow::Continue(())
        };
        run_loop(
            &mut controller,
            &mut plant,
            &mut gate,
            &mut clock,
            seconds,
            &mut sink,
        )
        .unwrap();
        (seen, gate)
    });
    let started = Instant::now();
    while !bending.load(Ordering::Relaxed) {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "the simulated wearer never bent to pick"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    control
}

/// Resident memory of this process, bytes (Linux `/proc/self/statm`).
pub fn rss_bytes() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    let pages: u64 = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4096
}
