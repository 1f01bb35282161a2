//! Replicas behind a real load balancer: nginx (Debian's package, installed by `scripts/test`)
//! in front of two `gazegate serve` processes (`--replica a`, `--replica b`), on loopback, with
//! the configuration of `docs/deploy/nginx.conf`. Each session stays on the replica that made
//! it (over HTTP by its path, over gRPC by the controller's `gazegate-session` metadata); when
//! that replica dies its frames answer 410, the controller falls back to posture-only
//! assistance, creates a new session that lands on the other replica, and follows it.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gazegate_api::json::GateParams;
use gazegate_controller::{
    GateClient, GateClientConfig, GateSource, GateView, GateWatchdog, SharedGate,
};

use crate::server::support::*;

/// nginx's binary, when installed (`None` prints why the test is skipped).
fn nginx() -> Option<PathBuf> {
    let found = ["/usr/sbin/nginx", "/usr/bin/nginx"]
        .into_iter()
        .map(PathBuf::from)
        .find(|p| p.exists());
    if found.is_none() {
        eprintln!(
            "\n!!!!! SKIPPED: no nginx (scripts/test installs Debian's nginx package) !!!!!\n"
        );
    }
    found
}

fn free_addr() -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], free_port()))
}

/// nginx, stopped the way it stops itself (SIGTERM to the master, which ends its workers).
struct Nginx(Child);

impl Drop for Nginx {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let _ = self.0.wait();
    }
}

/// nginx on `http` and `grpc` in front of the replicas, from the documented configuration.
fn start_nginx(bin: &Path, prefix: &Path, fill: &[(&str, String)]) -> Nginx {
    let mut conf = include_str!("../docs/deploy/nginx.conf").to_string();
    for (key, value) in fill {
        conf = conf.replace(&format!("{{{{{key}}}}}"), value);
    }
    assert!(!conf.contains("{{"), "a placeholder is left: {conf}");
    let path = prefix.join("nginx.conf");
    std::fs::write(&path, conf).unwrap();
    let child = Command::new(bin)
        .arg("-p")
        .arg(prefix)
        .arg("-c")
        .arg(&path)
        .args(["-g", "daemon off;"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    Nginx(child)
}

/// Prints nginx's error log if the test fails.
struct PrintOnPanic(PathBuf);

impl Drop for PrintOnPanic {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!(
                "nginx error.log:\n{}",
                std::fs::read_to_string(&self.0).unwrap_or_default()
            );
        }
    }
}

fn wait_until(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn sessions_stay_on_their_replica_and_the_controller_moves_to_the_other_when_one_dies() {
    let Some(bin) = nginx() else {
        return;
    };
    let exe = Path::new(env!("CARGO_BIN_EXE_gazegate"));
    // Every anchor a candidate, as in the other service tests (fresh weights).
    let extra = |name: &'static str| ["--replica", name, "--conf", "0"];
    let (a, a_at) = gazegate_server::soak::spawn_serve(exe, model(), &extra("a")).unwrap();
    let (b, b_at) = gazegate_server::soak::spawn_serve(exe, model(), &extra("b")).unwrap();
    let mut replicas = [Some(KillOnDrop(a)), Some(KillOnDrop(b))];
    let prefix = tempfile::tempdir().unwrap();
    let (http_at, grpc_at) = (free_addr(), free_addr());
    let _nginx = start_nginx(
        &bin,
        prefix.path(),
        &[
            ("PREFIX", prefix.path().display().to_string()),
            ("A_HTTP", a_at.http.to_string()),
            ("B_HTTP", b_at.http.to_string()),
            ("A_GRPC", a_at.grpc.to_string()),
            ("B_GRPC", b_at.grpc.to_string()),
            ("HTTP", http_at.to_string()),
            ("GRPC", grpc_at.to_string()),
        ],
    );
    let log = prefix.path().join("error.log");
    wait_until("nginx", Duration::from_secs(10), || {
        std::net::TcpStream::connect(http_at).is_ok()
            && std::net::TcpStream::connect(grpc_at).is_ok()
    });
    let _log_on_failure = PrintOnPanic(log);

    // HTTP sessions made through the balancer: both replicas get some, and each id's own
    // replica answers for it through the balancer.
    let ids: Vec<String> = (0..6).map(|_| http_session(http_at, "{}")).collect();
    for replica in ["a-", "b-"] {
        assert!(ids.iter().any(|id| id.starts_with(replica)), "{ids:?}");
    }
    for id in &ids {
        let r = http(http_at, "GET", &format!("/v1/sessions/{id}"), None, b"");
        assert_eq!(r.status, 200, "{id}: {}", String::from_utf8_lossy(&r.body));
    }

    // A frame far above nginx's default body buffer passes too (no temporary file on the way).
    let big = frame_png(7, 640, 480);
    assert!(big.len() > 256 << 10, "{} bytes", big.len());
    let r = http(http_at, "POST", "/v1/detect", Some("image/png"), &big);
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));

    // The controller makes its own session through the balancer and follows it over gRPC.
    let (png, _, on, _) = scene(http_at);
    let params = GateParams {
        n_on: Some(3),
        rho_on: Some(1.0),
        min_confidence: Some(0.0),
        ..Default::default()
    };
    let (publisher, mut gate) = SharedGate::new();
    let t0 = Instant::now();
    let mut config = GateClientConfig::creating(format!("http://{grpc_at}"), params);
    config.backoff_min_s = 0.05;
    config.backoff_max_s = 0.2;
    let client = GateClient::spawn(config, publisher, move || t0.elapsed().as_secs_f64()).unwrap();
    let watchdog = GateWatchdog::new(0.5);
    let mut frame = 0u32;
    // Feed the client's current session (as the glasses' bridge would) until the gate is on.
    let mut feed_until_on = |gate: &mut SharedGate, what: &str| -> (String, Vec<u16>) {
        let mut statuses = vec![];
        let start = Instant::now();
        loop {
            let now = t0.elapsed().as_secs_f64();
            if watchdog.view(&gate.sample(now), now) == GateView::On {
                return (client.session_id().unwrap(), statuses);
            }
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "timed out waiting for {what}: {statuses:?}"
            );
            if let Some(id) = client.session_id() {
                let path = format!(
                    "/v1/sessions/{id}/frames?timestamp_s={}&gaze_x={}&gaze_y={}",
                    f64::from(frame) * 0.04,
                    on.0 / f64::from(SCENE_W),
                    on.1 / f64::from(SCENE_H)
                );
                frame += 1;
                statuses.push(http(http_at, "POST", &path, Some("image/png"), &png).status);
            }
            std::thread::sleep(Duration::from_millis(40));
        }
    };
    let (first, statuses) = feed_until_on(&mut gate, "the gate to go on");
    assert!(statuses.iter().all(|&s| s == 200), "{statuses:?}");
    let holder = usize::from(first.starts_with("b-"));

    // Its replica dies: the session's frames answer 410 at the balancer, and the controller
    // falls back to posture-only assistance.
    replicas[holder] = None;
    let r = http(
        http_at,
        "POST",
        &format!("/v1/sessions/{first}/frames?timestamp_s=99"),
        Some("image/png"),
        &png,
    );
    assert_eq!(r.status, 410, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["error"], "session_gone");
    wait_until("posture-only assistance", Duration::from_secs(5), || {
        let now = t0.elapsed().as_secs_f64();
        watchdog.view(&gate.sample(now), now) == GateView::Unavailable
    });

    // ...then makes a new session on the live replica, and the gate comes back on it.
    let (second, _) = feed_until_on(&mut gate, "the gate on the other replica");
    let other = if holder == 0 { "b-" } else { "a-" };
    assert!(second.starts_with(other), "{first} -> {second}");
    assert_eq!(
        client
            .stats()
            .sessions_created
            .load(std::sync::atomic::Ordering::Relaxed),
        2
    );
    client.stop();
    drop(replicas);
}
