//! The service in front of a real Open Inference Protocol server: Seldon MLServer (PyPI
//! `mlserver`, installed into the project cache by `scripts/mlserver`) serving the exported ONNX
//! model through the runtime `gazegate export --mlserver` writes, on loopback. The service's
//! remote detector (`serve --detector oip://...`) must give what ONNX Runtime in process gives,
//! refuse a model that is not its export, and turn the remote server's outage into 503s, its
//! silence into 504s, and its return into recovery.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gazegate_api::v1;
use gazegate_models::export::mlserver::write_mlserver_repo;
use gazegate_server::{RemoteModel, Server, ServerConfig};

use crate::server::support::*;

/// `scripts/mlserver`'s install folder (the test command provisions it); `None` prints why the
/// test is skipped.
fn mlserver_path() -> Option<PathBuf> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/mlserver");
    let out = Command::new(script).output().ok()?;
    if !out.status.success() {
        eprintln!(
            "\n!!!!! SKIPPED: scripts/mlserver could not install MLServer (no python3 or no PyPI) !!!!!\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    Some(PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()))
}

/// The test model (a seeded 2-class yolov9-t at `imgsz`, dynamic batch), exported to
/// `dir/NAME.onnx` and as the MLServer model `NAME` in `dir/repo`.
fn export(dir: &Path, name: &str, imgsz: usize) -> PathBuf {
    let onnx = export_model(imgsz);
    let path = dir.join(format!("{name}.onnx"));
    onnx.save(&path).unwrap();
    write_mlserver_repo(&dir.join("repo"), &onnx, name).unwrap();
    path
}

/// An MLServer process on loopback, killed when dropped.
struct MlServer {
    child: Option<Child>,
    grpc: u16,
    http: u16,
    metrics: u16,
    repo: PathBuf,
    python_path: PathBuf,
}

impl MlServer {
    fn start(python_path: &Path, repo: &Path) -> Self {
        let mut s = Self {
            child: None,
            grpc: free_port(),
            http: free_port(),
            metrics: free_port(),
            repo: repo.to_path_buf(),
            python_path: python_path.to_path_buf(),
        };
        s.restart();
        s
    }

    /// (Re)start on the same ports and wait until it reports ready (60 s at most).
    fn restart(&mut self) {
        self.kill();
        let child = Command::new("python3")
            .args([
                "-c",
                "import sys; from mlserver.cli.main import main; sys.argv[0] = 'mlserver'; main()",
                "start",
            ])
            .arg(&self.repo)
            .current_dir(self.repo.parent().unwrap())
            .env("PYTHONPATH", &self.python_path)
            .env("MLSERVER_HOST", "127.0.0.1")
            .env("MLSERVER_GRPC_PORT", self.grpc.to_string())
            .env("MLSERVER_HTTP_PORT", self.http.to_string())
            .env("MLSERVER_METRICS_PORT", self.metrics.to_string())
            // Inference in the server's own process: no worker pool to spawn or to orphan.
            .env("MLSERVER_PARALLEL_WORKERS", "0")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("python3");
        let child = self.child.insert(child);
        let deadline = Instant::now() + Duration::from_secs(60);
        let addr = format!("127.0.0.1:{}", self.http).parse().unwrap();
        loop {
            let ready = std::net::TcpStream::connect(addr).is_ok()
                && http(addr, "GET", "/v2/models/gazegate/ready", None, b"").status == 200;
            if ready {
                return;
            }
            assert!(
                child.try_wait().unwrap().is_none(),
                "MLServer exited during start"
            );
            assert!(Instant::now() < deadline, "MLServer not ready in 60 s");
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Send `signal` (`-STOP`, `-CONT`) to the running server.
    fn signal(&self, signal: &str) -> bool {
        self.child.as_ref().is_some_and(|c| {
            Command::new("kill")
                .args([signal, &c.id().to_string()])
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        })
    }

    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            c.kill().unwrap();
            c.wait().unwrap();
        }
    }

    fn remote(&self, model_name: &str) -> RemoteModel {
        RemoteModel {
            url: format!("oip://127.0.0.1:{}", self.grpc),
            model_name: model_name.into(),
            model_version: String::new(),
            timeout_ms: 500,
        }
    }
}

impl Drop for MlServer {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The service with `remote` as its detector (the local ONNX file gives the metadata to check).
fn start_remote(
    rt: &tokio::runtime::Runtime,
    onnx: &Path,
    remote: &RemoteModel,
    mut config: ServerConfig,
) -> gazegate_server::Result<Server> {
    config.detector.remote = Some(remote.clone());
    start_on(rt, onnx, config)
}

/// `POST /v1/detect` of `png` to `server`: the status and the JSON body.
fn detect(server: &Server, png: &[u8]) -> (u16, serde_json::Value) {
    let r = http(
        server.http_addr(),
        "POST",
        "/v1/detect",
        Some("image/png"),
        png,
    );
    (r.status, r.json())
}

fn assert_same_boxes(local: &serde_json::Value, remote: &serde_json::Value) {
    let (a, b) = (detections_of(local), detections_of(remote));
    assert_eq!(a.len(), b.len());
    assert!(!a.is_empty());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.class, y.class);
        let d = [
            x.bbox.x1 - y.bbox.x1,
            x.bbox.y1 - y.bbox.y1,
            x.bbox.x2 - y.bbox.x2,
            x.bbox.y2 - y.bbox.y2,
        ];
        assert!(d.iter().all(|v| v.abs() <= 1e-3), "{x:?} vs {y:?}");
        assert!((x.score - y.score).abs() <= 1e-5, "{x:?} vs {y:?}");
    }
}

#[test]
fn mlserver_gives_the_same_detections_and_gate_decisions_as_onnx_runtime_in_process() {
    let Some(python_path) = mlserver_path() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let onnx = export(dir.path(), "gazegate", 64);
    let wrong = export(dir.path(), "wider", 96);
    let ml = MlServer::start(&python_path, &dir.path().join("repo"));
    let rt = runtime();

    // A model that is not the export given is refused at start, naming what differs.
    let Err(refused) = start_remote(&rt, &onnx, &ml.remote("wider"), test_config()) else {
        panic!("a 96 px model behind a 64 px export is refused");
    };
    assert!(refused.to_string().contains("[N, 3, 64, 64]"), "{refused}");
    assert!(wrong.exists());

    // The same through the binary: refused with that message, and served.
    let exe = Path::new(env!("CARGO_BIN_EXE_gazegate"));
    let url = ml.remote("gazegate").url;
    let out = Command::new(exe)
        .args([
            "serve",
            "--http",
            "127.0.0.1:0",
            "--grpc",
            "127.0.0.1:0",
            "--model",
        ])
        .arg(&onnx)
        .args(["--detector", &url, "--model-name", "wider"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{said}");
    assert!(said.contains("[N, 3, 64, 64]"), "{said}");
    let remote_flags = [
        "--detector",
        url.as_str(),
        "--model-name",
        "gazegate",
        "--conf",
        "0",
    ];
    let (child, at) = gazegate_server::soak::spawn_serve(exe, &onnx, &remote_flags).unwrap();
    let _child = KillOnDrop(child);

    let local = start_on(&rt, &onnx, test_config()).unwrap();
    let mut config = test_config();
    // Batches across sessions are where a remote server pays.
    config.scheduler.max_batch = 4;
    let remote = start_remote(&rt, &onnx, &ml.remote("gazegate"), config).unwrap();
    let models = http(remote.http_addr(), "GET", "/v1/models", None, b"").json();
    assert_eq!(models["models"][0]["name"], "gazegate");
    assert_eq!(models["models"][0]["imgsz"], 64);

    for seed in 0..4 {
        let png = frame_png(seed, SCENE_W, SCENE_H);
        let (a, b) = (detect(&local, &png), detect(&remote, &png));
        assert_eq!((a.0, b.0), (200, 200), "{a:?} {b:?}");
        assert_same_boxes(&a.1, &b.1);
        let c = http(at.http, "POST", "/v1/detect", Some("image/png"), &png);
        assert_eq!(c.status, 200);
        assert_same_boxes(&a.1, &c.json());
    }

    // The same gazed frames through each service's gRPC stream: the same decisions.
    let (png, _, on, off) = scene(local.http_addr());
    let plan = gaze_plan(on, off);
    let decisions = |server: &Server| {
        let url = format!("http://{}", server.grpc_addr());
        let (mut client, id) = grpc_session(&rt, &url);
        let mut requests = vec![open_stream(&id)];
        for (i, gaze) in plan.iter().enumerate() {
            let norm = gaze.map(|(x, y)| (x / f64::from(SCENE_W), y / f64::from(SCENE_H)));
            requests.push(frame_request(i as f64 * 0.04, &png, norm));
        }
        stream_decisions(&rt, &mut client, requests)
            .into_iter()
            .map(|d| (d.chi_plus, d.chi_minus, d.gate, d.edge, d.detections.len()))
            .collect::<Vec<_>>()
    };
    let (a, b) = (decisions(&local), decisions(&remote));
    assert_eq!(a, b);
    assert!(
        a.iter().any(|d| d.3 == v1::Edge::Rising as i32),
        "the gate rose: {a:?}"
    );
    drop(ml);
}

#[test]
fn a_remote_outage_answers_503_a_hung_server_504_and_the_service_recovers() {
    let Some(python_path) = mlserver_path() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let onnx = export(dir.path(), "gazegate", 64);
    let mut ml = MlServer::start(&python_path, &dir.path().join("repo"));
    let rt = runtime();
    let server = start_remote(&rt, &onnx, &ml.remote("gazegate"), test_config()).unwrap();
    let png = frame_png(3, SCENE_W, SCENE_H);
    let (status, before) = detect(&server, &png);
    assert_eq!(status, 200);
    let ready = |server: &Server| http(server.http_addr(), "GET", "/readyz", None, b"").status;
    assert_eq!(ready(&server), 200);

    // Stopped (not dead): the call is cut at the remote deadline, well before the request's.
    assert!(ml.signal("-STOP"));
    let t = Instant::now();
    let (status, body) = detect(&server, &png);
    assert_eq!(
        (status, body["error"].as_str()),
        (504, Some("detector_timeout")),
        "{body}"
    );
    assert!(
        t.elapsed() < Duration::from_millis(1800),
        "{:?}",
        t.elapsed()
    );
    assert!(ml.signal("-CONT"));

    // Killed: refused at once, and readiness follows.
    ml.kill();
    let (status, body) = detect(&server, &png);
    assert_eq!(
        (status, body["error"].as_str()),
        (503, Some("detector_unavailable")),
        "{body}"
    );
    let deadline = Instant::now() + Duration::from_secs(5);
    while ready(&server) != 503 {
        assert!(
            Instant::now() < deadline,
            "readyz still 200 after the remote server died"
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    // Back on the same port: ready again and the same answers, without restarting the service.
    ml.restart();
    let deadline = Instant::now() + Duration::from_secs(10);
    while ready(&server) != 200 {
        assert!(
            Instant::now() < deadline,
            "readyz not back after the remote server returned"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let (status, after) = detect(&server, &png);
    assert_eq!(status, 200, "{after}");
    assert_same_boxes(&before, &after);
}
