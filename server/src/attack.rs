//! The attacks of issue 37 mixed into the soak ([`crate::soak`]), each bounded in count and run
//! against loopback until the soak stops them, while probes time `/healthz` and gRPC health on
//! fresh connections (a newcomer must still get in). What each attacker does:
//! - silent gRPC sockets that never send the HTTP/2 preface, reconnecting once closed;
//! - gRPC sockets that send the preface and SETTINGS and then idle;
//! - WebSocket upgrades, far more than a session's subscriber places, on a session that gets no
//!   frames (it expires, its WebSockets must close; then the next round);
//! - frames that are 64 x 64 PNGs carrying a huge `iCCP` profile (143 KB inflating to 140 MiB);
//! - gaze batches that are empty or one sample at t = 1e300.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::Duration;

use bytes::Bytes;
use serde::Serialize;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::loadgen::HttpSink;
use crate::stop::stopped;

/// How many of each attacker.
#[derive(Debug, Clone)]
pub struct AttackPlan {
    /// Silent gRPC sockets held open (the issue's 260 got past the cap of 256).
    pub silent_grpc: usize,
    /// Handshaken, idle gRPC sockets held open.
    pub idle_grpc: usize,
    /// WebSocket upgrades tried per round on one session (the issue's 600).
    pub websockets: usize,
    /// Clients sending PNG frames with a huge ICC profile (the issue's 8).
    pub icc_clients: usize,
    /// What the profile inflates to, MiB (the issue's 140).
    pub icc_inflated_mib: usize,
    /// How often each probe runs.
    pub probe_every: Duration,
    /// A probe not answered within this counts as failed.
    pub probe_timeout: Duration,
    /// How long the attackers run before the soak's first frame (and its first memory sample):
    /// their sockets and sessions are in place, so what memory does after is the steady state.
    pub ramp: Duration,
}

impl AttackPlan {
    /// The attacks as issue 37 found them.
    pub fn issue_37() -> Self {
        Self {
            silent_grpc: 300,
            idle_grpc: 32,
            websockets: 600,
            icc_clients: 8,
            icc_inflated_mib: 140,
            probe_every: Duration::from_millis(100),
            probe_timeout: Duration::from_secs(5),
            ramp: Duration::from_secs(2),
        }
    }
}

/// Sockets an attacker opened, and how many of them the server closed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Sockets {
    /// Connections made.
    pub opened: usize,
    /// Connections the server closed (timed out, evicted, or its session ended).
    pub closed_by_server: usize,
}

impl Sockets {
    fn add(&mut self, o: Sockets) {
        self.opened += o.opened;
        self.closed_by_server += o.closed_by_server;
    }
}

/// The WebSocket attacker's upgrades.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Upgrades {
    /// Rounds (one session each).
    pub rounds: usize,
    /// Upgrades accepted (101), and of those, closed by the server.
    pub accepted: Sockets,
    /// Upgrades refused, by status (503 `too_many_subscribers` or `connections_full`).
    pub refused: BTreeMap<u16, usize>,
    /// Attempts that got no answer.
    pub failed: usize,
}

/// Answers by HTTP status; `failed`: no answer at all.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Statuses {
    /// Answers by status.
    pub by_status: BTreeMap<u16, usize>,
    /// Requests that got no answer.
    pub failed: usize,
}

impl Statuses {
    fn count(&mut self, answer: Option<u16>) {
        match answer {
            Some(s) => *self.by_status.entry(s).or_default() += 1,
            None => self.failed += 1,
        }
    }

    fn add(&mut self, o: Statuses) {
        for (s, n) in o.by_status {
            *self.by_status.entry(s).or_default() += n;
        }
        self.failed += o.failed;
    }
}

/// One probe's latencies over the run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Probe {
    /// Probes sent.
    pub sent: usize,
    /// Probes not answered (or not OK) within the plan's timeout.
    pub failed: usize,
    /// Median latency of the answered ones, ms.
    pub p50_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Slowest, ms.
    pub max_ms: f64,
    /// The slowest in each tenth of the run, ms (how it went over time).
    pub max_per_tenth_ms: Vec<f64>,
}

impl Probe {
    fn of(latencies: &[Option<f64>]) -> Self {
        use gazegate_report::stats::percentile;
        let mut ok: Vec<f64> = latencies.iter().flatten().copied().collect();
        ok.sort_by(f64::total_cmp);
        let tenth = latencies.len().div_ceil(10).max(1);
        Self {
            sent: latencies.len(),
            failed: latencies.iter().filter(|l| l.is_none()).count(),
            p50_ms: percentile(&ok, 0.5),
            p99_ms: percentile(&ok, 0.99),
            max_ms: percentile(&ok, 1.0),
            max_per_tenth_ms: latencies
                .chunks(tenth)
                .map(|c| c.iter().flatten().copied().fold(f64::NAN, f64::max))
                .collect(),
        }
    }
}

/// What the attackers and probes saw.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AttackReport {
    /// Silent gRPC sockets.
    pub silent_grpc: Sockets,
    /// Handshaken idle gRPC sockets.
    pub idle_grpc: Sockets,
    /// WebSocket upgrades.
    pub websockets: Upgrades,
    /// Frames carrying the ICC profile.
    pub icc_frames: Statuses,
    /// Empty and far-future gaze batches.
    pub gaze: Statuses,
    /// `GET /healthz` on a new connection each time.
    pub healthz: Probe,
    /// gRPC `Health/Check` on a new connection each time.
    pub grpc_health: Probe,
}

impl AttackReport {
    /// Every probe answered, and every ICC frame answered (decoded or refused, never dropped).
    pub fn passed(&self) -> bool {
        self.healthz.sent > 0
            && self.healthz.failed == 0
            && self.grpc_health.sent > 0
            && self.grpc_health.failed == 0
            && self.icc_frames.failed == 0
    }
}

/// The attackers at work; [`Attacks::stop`] ends them and gives their report.
pub struct Attacks {
    stop: watch::Sender<bool>,
    silent: Vec<JoinHandle<Sockets>>,
    idle: Vec<JoinHandle<Sockets>>,
    websockets: JoinHandle<Upgrades>,
    icc: Vec<JoinHandle<Statuses>>,
    gaze: JoinHandle<Statuses>,
    healthz: JoinHandle<Vec<Option<f64>>>,
    grpc_health: JoinHandle<Vec<Option<f64>>>,
}

/// Start every attacker and probe of `plan` against the service at `http` / `grpc`.
pub fn start(plan: &AttackPlan, http: SocketAddr, grpc: SocketAddr) -> Attacks {
    let (stop, rx) = watch::channel(false);
    let bomb = Bytes::from(icc_bomb_png(plan.icc_inflated_mib));
    let hold_n = |n: usize, hello: &'static [u8]| -> Vec<_> {
        (0..n)
            .map(|_| tokio::spawn(hold(grpc, rx.clone(), hello)))
            .collect()
    };
    Attacks {
        silent: hold_n(plan.silent_grpc, b""),
        idle: hold_n(plan.idle_grpc, PREFACE_AND_SETTINGS),
        websockets: tokio::spawn(upgrade_rounds(http, plan.websockets, rx.clone())),
        icc: (0..plan.icc_clients)
            .map(|_| tokio::spawn(send_frames(http, bomb.clone(), rx.clone())))
            .collect(),
        gaze: tokio::spawn(send_bad_gaze(http, rx.clone())),
        healthz: tokio::spawn(probe(plan.clone(), rx.clone(), move || healthz(http))),
        grpc_health: tokio::spawn(probe(plan.clone(), rx, move || grpc_health(grpc))),
        stop,
    }
}

impl Attacks {
    /// Stop every attacker (their sockets close, their sessions are deleted) and report.
    pub async fn stop(self) -> AttackReport {
        let _ = self.stop.send(true);
        let mut r = AttackReport::default();
        for t in self.silent {
            r.silent_grpc.add(t.await.unwrap_or_default());
        }
        for t in self.idle {
            r.idle_grpc.add(t.await.unwrap_or_default());
        }
        r.websockets = self.websockets.await.unwrap_or_default();
        for t in self.icc {
            r.icc_frames.add(t.await.unwrap_or_default());
        }
        r.gaze = self.gaze.await.unwrap_or_default();
        r.healthz = Probe::of(&self.healthz.await.unwrap_or_default());
        r.grpc_health = Probe::of(&self.grpc_health.await.unwrap_or_default());
        r
    }
}

/// A 64 x 64 PNG whose `iCCP` chunk inflates to `mib` MiB of zeros (about 1 KB a MiB).
pub fn icc_bomb_png(mib: usize) -> Vec<u8> {
    png_with_chunk(b"iCCP", mib)
}

/// A 64 x 64 PNG (a gradient) with a compressed `kind` chunk (`iCCP`, `zTXt`) inflating to
/// `mib` MiB of zeros, before its image data.
pub(crate) fn png_with_chunk(kind: &[u8; 4], mib: usize) -> Vec<u8> {
    use std::io::Write;
    let img = image::RgbImage::from_fn(64, 64, |x, y| image::Rgb([x as u8, y as u8, 7]));
    let mut plain = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut plain),
        image::ImageFormat::Png,
    )
    .expect("a PNG encodes into memory");
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..mib {
        z.write_all(&zeros).expect("into memory");
    }
    // Profile name / keyword "x", compression method 0, then the zlib stream.
    let mut data = b"x\0\0".to_vec();
    data.extend(z.finish().expect("into memory"));
    let mut chunk = (data.len() as u32).to_be_bytes().to_vec();
    chunk.extend_from_slice(kind);
    chunk.extend_from_slice(&data);
    let crc = crc32fast::hash(&chunk[4..]);
    chunk.extend_from_slice(&crc.to_be_bytes());
    // After the signature (8 bytes) and IHDR (8 + 13 + 4).
    let at = 8 + 25;
    [&plain[..at], &chunk, &plain[at..]].concat()
}

/// Whether `stop` has been sent.
fn stopping(rx: &watch::Receiver<bool>) -> bool {
    *rx.borrow()
}

/// Read and discard until the server closes `s` (true) or `stop` (false).
async fn until_closed(s: &mut TcpStream, rx: &watch::Receiver<bool>) -> bool {
    let mut buf = [0u8; 4096];
    let read = async {
        loop {
            match s.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
        }
    };
    tokio::select! {
        _ = read => true,
        _ = stopped(rx.clone()) => false,
    }
}

/// Connect to `addr` within a second (a full backlog may not answer).
async fn connect(addr: SocketAddr) -> Option<TcpStream> {
    match tokio::time::timeout(Duration::from_secs(1), TcpStream::connect(addr)).await {
        Ok(Ok(s)) => Some(s),
        _ => {
            tokio::time::sleep(Duration::from_millis(100)).await;
            None
        }
    }
}

/// `PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n` and an empty SETTINGS frame.
const PREFACE_AND_SETTINGS: &[u8] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\0\0\0\x04\0\0\0\0\0";

/// One socket at a time that sends `hello` (nothing: a silent socket; the preface and
/// SETTINGS: a handshaken one that then idles, answering no ping), reconnecting whenever the
/// server closes it, until `stop`.
async fn hold(addr: SocketAddr, rx: watch::Receiver<bool>, hello: &[u8]) -> Sockets {
    let mut n = Sockets::default();
    while !stopping(&rx) {
        let Some(mut s) = connect(addr).await else {
            continue;
        };
        n.opened += 1;
        if s.write_all(hello).await.is_err() || until_closed(&mut s, &rx).await {
            n.closed_by_server += 1;
        }
    }
    n
}

/// Rounds of `per_round` WebSocket upgrades on a new session each (which gets no frames, so it
/// expires and must close its WebSockets), until `stop`.
async fn upgrade_rounds(http: SocketAddr, per_round: usize, rx: watch::Receiver<bool>) -> Upgrades {
    let mut up = Upgrades::default();
    while !stopping(&rx) {
        let Ok(session) = HttpSink::connect(http, Bytes::new()).await else {
            tokio::time::sleep(Duration::from_millis(100)).await;
            continue;
        };
        up.rounds += 1;
        let id = crate::loadgen::FrameSink::session_id(&session).to_string();
        let mut held = Vec::new();
        for _ in 0..per_round {
            if stopping(&rx) {
                break;
            }
            match upgrade(http, &id).await {
                Some((101, s)) => held.push(s),
                Some((status, _)) => *up.refused.entry(status).or_default() += 1,
                None => up.failed += 1,
            }
        }
        up.accepted.opened += held.len();
        let waits: Vec<_> = held
            .into_iter()
            .map(|mut s| {
                let rx = rx.clone();
                tokio::spawn(async move { until_closed(&mut s, &rx).await })
            })
            .collect();
        for w in waits {
            up.accepted.closed_by_server += usize::from(w.await.unwrap_or(false));
        }
        let _ = crate::loadgen::http_delete(http, &format!("/v1/sessions/{id}")).await;
    }
    up
}

/// One WebSocket upgrade of `/v1/sessions/{id}/stream`: the answer's status and the socket.
async fn upgrade(http: SocketAddr, id: &str) -> Option<(u16, TcpStream)> {
    let mut s = connect(http).await?;
    let req = format!(
        "GET /v1/sessions/{id}/stream HTTP/1.1\r\nhost: x\r\nconnection: Upgrade\r\nupgrade: websocket\r\nsec-websocket-version: 13\r\nsec-websocket-key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"
    );
    s.write_all(req.as_bytes()).await.ok()?;
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    let read_head = async {
        while !head.ends_with(b"\r\n\r\n") && head.len() < 8192 {
            if s.read(&mut byte).await.ok()? == 0 {
                return None;
            }
            head.push(byte[0]);
        }
        Some(())
    };
    tokio::time::timeout(Duration::from_secs(5), read_head)
        .await
        .ok()??;
    let status = String::from_utf8_lossy(&head)
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some((status, s))
}

/// Frames carrying `png` to a session of its own, as fast as they are answered, until `stop`;
/// the session is deleted at the end.
async fn send_frames(http: SocketAddr, png: Bytes, rx: watch::Receiver<bool>) -> Statuses {
    let mut n = Statuses::default();
    let Ok(sink) = HttpSink::connect(http, png.clone()).await else {
        n.failed += 1;
        return n;
    };
    let id = crate::loadgen::FrameSink::session_id(&sink).to_string();
    let t0 = Instant::now();
    while !stopping(&rx) {
        let path = format!(
            "/v1/sessions/{id}/frames?timestamp_s={}",
            t0.elapsed().as_secs_f64()
        );
        let answer = sink
            .request(hyper::Method::POST, &path, "image/png", png.clone())
            .await;
        n.count(answer.ok().map(|(status, _)| status));
    }
    let _ = crate::loadgen::http_delete(http, &format!("/v1/sessions/{id}")).await;
    n
}

/// Empty gaze batches and a sample at t = 1e300, in turn, every 50 ms, to one session (it
/// expires, since gaze is no activity; the 404s that follow are counted too), until `stop`.
async fn send_bad_gaze(http: SocketAddr, rx: watch::Receiver<bool>) -> Statuses {
    let mut n = Statuses::default();
    let Ok(sink) = HttpSink::connect(http, Bytes::new()).await else {
        n.failed += 1;
        return n;
    };
    let id = crate::loadgen::FrameSink::session_id(&sink).to_string();
    let bodies: [&'static [u8]; 2] = [
        br#"{"samples": []}"#,
        br#"{"samples": [{"timestamp_s": 1e300, "x": 0.5, "y": 0.5}]}"#,
    ];
    for body in bodies.iter().cycle() {
        if stopping(&rx) {
            break;
        }
        let path = format!("/v1/sessions/{id}/gaze");
        let answer = sink
            .request(
                hyper::Method::POST,
                &path,
                "application/json",
                Bytes::from_static(body),
            )
            .await;
        n.count(answer.ok().map(|(status, _)| status));
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let _ = crate::loadgen::http_delete(http, &format!("/v1/sessions/{id}")).await;
    n
}

/// Run `check` every `plan.probe_every` until `stop`: each latency in ms, `None` when it failed
/// or took longer than `plan.probe_timeout`.
async fn probe<F, Fut>(plan: AttackPlan, rx: watch::Receiver<bool>, check: F) -> Vec<Option<f64>>
where
    F: Fn() -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let mut out = Vec::new();
    let mut tick = tokio::time::interval(plan.probe_every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    while !stopping(&rx) {
        tick.tick().await;
        let t = Instant::now();
        let ok = matches!(
            tokio::time::timeout(plan.probe_timeout, check()).await,
            Ok(true)
        );
        out.push(ok.then(|| t.elapsed().as_secs_f64() * 1e3));
    }
    out
}

async fn healthz(http: SocketAddr) -> bool {
    matches!(
        crate::loadgen::http_get(http, "/healthz").await,
        Ok((200, _))
    )
}

async fn grpc_health(grpc: SocketAddr) -> bool {
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let Ok(endpoint) = tonic::transport::Endpoint::from_shared(format!("http://{grpc}")) else {
        return false;
    };
    let Ok(channel) = endpoint.connect().await else {
        return false;
    };
    let request = HealthCheckRequest {
        service: String::new(),
    };
    HealthClient::new(channel).check(request).await.is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_probe_that_failed_or_slowed_shows_in_its_figures() {
        let mut l: Vec<Option<f64>> = (0..100).map(|i| Some(1.0 + i as f64 / 100.0)).collect();
        l[95] = Some(900.0);
        l[3] = None;
        let p = Probe::of(&l);
        assert_eq!((p.sent, p.failed), (100, 1));
        assert!(p.p50_ms < 2.0 && p.max_ms == 900.0, "{p:?}");
        assert_eq!(p.max_per_tenth_ms.len(), 10);
        assert_eq!(p.max_per_tenth_ms[9], 900.0);
        assert!(p.max_per_tenth_ms[0] < 2.0);
        let report = AttackReport {
            healthz: p.clone(),
            grpc_health: Probe::of(&[Some(1.0)]),
            ..Default::default()
        };
        assert!(!report.passed(), "a failed probe fails the run");
    }

    #[test]
    fn the_icc_bomb_is_small_and_inflates_to_its_size() {
        let png = icc_bomb_png(8);
        assert!(png.len() < 16 << 10, "{} bytes", png.len());
        let mut d = png::Decoder::new(std::io::Cursor::new(&png[..]));
        d.set_transformations(png::Transformations::normalize_to_color8());
        let reader = d.read_info().unwrap();
        assert_eq!(
            reader.info().icc_profile.as_ref().map(|p| p.len()),
            Some(8 << 20)
        );
    }
}
