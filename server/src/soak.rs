//! The soak (issue 19, item 9): a long run at the overload point against a service in another
//! process, with its resident memory sampled throughout. It checks three things a short
//! benchmark cannot: memory stays flat, every request is answered (a decision, 503, 504 or, for
//! a frame a session dropped to answer a newer one of its other connection, 409 / a dropped
//! answer; never a dropped connection), and sessions and stream tasks do not outlive their clients (counted
//! in `/metrics` before, during and after).
//!
//! Sessions alternate between HTTP and gRPC; each is fed by `in_flight` connections at once (so
//! more frames wait than the queue takes, and the 503 path runs all the time) and watched by one
//! `SubscribeDecisions` subscriber, as the controller watches it. When the frames are sent, the
//! clients go: every other session is deleted, the rest are left to expire.

use std::net::SocketAddr;
use std::sync::Mutex;
use std::time::Duration;

use bytes::Bytes;
use serde::Serialize;
use tokio::time::Instant;

use crate::loadgen::{FloodCount, GrpcSink, LoadError, Sink, Transport, flood};

/// Memory growth the soak allows: the last tenth of the run's median resident memory may
/// exceed the first tenth's by this much (allocator pools and caches settle; a leak of a few
/// bytes per frame over 1e5 frames does not fit).
pub const GROWTH_BOUND_MIB: f64 = 16.0;

/// What to run.
#[derive(Debug, Clone)]
pub struct SoakPlan {
    /// Frames in all, split evenly over sessions and their connections.
    pub frames: usize,
    /// Sessions (alternately HTTP and gRPC).
    pub sessions: usize,
    /// Connections feeding each session at once.
    pub in_flight: usize,
    /// The encoded frame every request carries.
    pub frame: Bytes,
    /// How often resident memory is read.
    pub sample_every: Duration,
    /// How long the leftover sessions and tasks may take to go after the clients (the server's
    /// session idle time and a margin).
    pub settle: Duration,
    /// Attackers mixed in from the first frame to the last (issue 37), if any.
    pub attacks: Option<crate::attack::AttackPlan>,
}

/// The service under soak.
#[derive(Debug, Clone, Copy)]
pub struct Target {
    /// Its HTTP address.
    pub http: SocketAddr,
    /// Its gRPC address.
    pub grpc: SocketAddr,
    /// Its process id, for `/proc/PID/status`.
    pub pid: u32,
}

/// Live sessions and open streams, from `/metrics`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Live {
    /// `gazegate_sessions`.
    pub sessions: f64,
    /// `gazegate_streams`, all kinds.
    pub streams: f64,
}

/// Resident memory of the service over the run, MiB.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Memory {
    /// Samples taken.
    pub samples: usize,
    /// Before the first frame.
    pub start_mib: f64,
    /// Median of the first tenth of the samples under load.
    pub first_tenth_mib: f64,
    /// Median of the last tenth.
    pub last_tenth_mib: f64,
    /// The largest sample.
    pub max_mib: f64,
    /// After the clients went and the sessions expired.
    pub end_mib: f64,
}

impl Memory {
    /// Last tenth minus first tenth.
    pub fn growth_mib(&self) -> f64 {
        self.last_tenth_mib - self.first_tenth_mib
    }

    /// Whether the growth is within [`GROWTH_BOUND_MIB`].
    pub fn flat(&self) -> bool {
        self.samples >= 10 && self.growth_mib() <= GROWTH_BOUND_MIB
    }
}

/// The service's open file descriptors over the run (`/proc/PID/fd`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Descriptors {
    /// Before the first frame.
    pub start: usize,
    /// The most at any sample.
    pub max: usize,
    /// The most in each tenth of the run.
    pub max_per_tenth: Vec<usize>,
    /// After the clients went.
    pub end: usize,
}

/// What the soak found.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    /// Frames sent.
    pub frames: usize,
    /// Seconds from the first frame to the last answer.
    pub seconds: f64,
    /// Answers over HTTP.
    pub http: FloodCount,
    /// Answers over gRPC.
    pub grpc: FloodCount,
    /// Decisions the subscribers received (keep-alives not counted).
    pub subscriber_decisions: usize,
    /// The first failed request's error, if any.
    pub first_error: Option<String>,
    /// Resident memory.
    pub memory: Memory,
    /// Open descriptors.
    pub descriptors: Descriptors,
    /// What the attackers and the probes saw, when the plan had attacks.
    pub attacks: Option<crate::attack::AttackReport>,
    /// Before the clients came.
    pub live_before: Live,
    /// While every client was connected (the attackers' sessions and WebSockets included).
    pub live_during: Live,
    /// After the clients went (and the undeleted sessions' idle time passed).
    pub live_after: Live,
    /// How long it took from the clients' going to `live_after` equal to `live_before`, s
    /// (none: it never did within the plan's `settle`).
    pub settled_s: Option<f64>,
}

impl SoakReport {
    /// Answers per second, all kinds.
    pub fn answers_per_s(&self) -> f64 {
        (self.http.total() + self.grpc.total()) as f64 / self.seconds.max(1e-9)
    }

    /// Every request answered, memory flat, nothing left behind, and under attack every probe
    /// and attacking frame answered.
    pub fn passed(&self) -> bool {
        self.http.failed + self.grpc.failed == 0
            && self.http.total() + self.grpc.total() == self.frames
            && self.memory.flat()
            && self.settled_s.is_some()
            && self.attacks.as_ref().is_none_or(|a| a.passed())
    }
}

/// The service's resident memory, MiB (none off Linux or once the process is gone).
pub fn resident_mib(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kib: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    Some(kib / 1024.0)
}

/// The service's open file descriptors (none off Linux or once the process is gone).
pub fn open_descriptors(pid: u32) -> Option<usize> {
    Some(std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count())
}

/// Live sessions and streams from the exposition text.
pub fn live_from_metrics(text: &str) -> Live {
    let value = |l: &str| {
        l.rsplit(' ')
            .next()
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    let mut live = Live::default();
    for line in text.lines() {
        if line.starts_with("gazegate_sessions ") {
            live.sessions = value(line);
        } else if line.starts_with("gazegate_streams{") {
            live.streams += value(line);
        }
    }
    live
}

async fn live(http: SocketAddr) -> Result<Live, LoadError> {
    let (status, body) = crate::loadgen::http_get(http, "/metrics").await?;
    if status != 200 {
        return Err(LoadError::Unexpected {
            transport: "http",
            status: status.to_string(),
            body: String::from_utf8_lossy(&body).into(),
        });
    }
    Ok(live_from_metrics(&String::from_utf8_lossy(&body)))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// Read resident memory and open descriptors every `every` until `stop` turns true.
async fn sample_memory(
    pid: u32,
    every: Duration,
    stop: tokio::sync::watch::Receiver<bool>,
) -> (Vec<f64>, Vec<usize>) {
    let (mut mib, mut fds) = (Vec::new(), Vec::new());
    let mut tick = tokio::time::interval(every);
    while !*stop.borrow() {
        tick.tick().await;
        if let Some(m) = resident_mib(pid) {
            mib.push(m);
        }
        if let Some(n) = open_descriptors(pid) {
            fds.push(n);
        }
    }
    (mib, fds)
}

fn descriptors(samples: &[usize], start: usize, end: usize) -> Descriptors {
    let tenth = samples.len().div_ceil(10).max(1);
    Descriptors {
        start,
        max: samples.iter().copied().max().unwrap_or(start),
        max_per_tenth: samples
            .chunks(tenth)
            .map(|c| c.iter().copied().max().unwrap_or(0))
            .collect(),
        end,
    }
}

/// One session's clients: its feeding connections, its subscriber, and its id.
struct Clients {
    transport: Transport,
    feeds: Vec<Sink>,
    subscriber: tonic::Streaming<gazegate_api::v1::DecisionEvent>,
}

async fn connect(plan: &SoakPlan, target: Target, i: usize) -> Result<Clients, LoadError> {
    let transport = if i.is_multiple_of(2) {
        Transport::Http
    } else {
        Transport::Grpc
    };
    let first = Sink::connect(transport, target.http, target.grpc, plan.frame.clone()).await?;
    let id = crate::loadgen::FrameSink::session_id(&first).to_string();
    let watcher = GrpcSink::attach(target.grpc, &id, plan.frame.clone()).await?;
    let subscriber = watcher.subscribe().await?;
    let mut feeds = vec![first];
    for _ in 1..plan.in_flight {
        let next = feeds[0].join().await?;
        feeds.push(next);
    }
    Ok(Clients {
        transport,
        feeds,
        subscriber,
    })
}

/// Run the soak against `target`.
pub async fn run(plan: &SoakPlan, target: Target) -> Result<SoakReport, LoadError> {
    let live_before = live(target.http).await?;
    let start_mib = resident_mib(target.pid).unwrap_or(f64::NAN);
    let start_fds = open_descriptors(target.pid).unwrap_or(0);
    // The attackers first: the soak's sessions, created after their ramp, must not idle
    // through it (only frames keep a session alive).
    let attacks = plan
        .attacks
        .as_ref()
        .map(|a| crate::attack::start(a, target.http, target.grpc));
    if let Some(a) = &plan.attacks {
        tokio::time::sleep(a.ramp).await;
    }
    let mut clients = Vec::new();
    for i in 0..plan.sessions.max(1) {
        clients.push(connect(plan, target, i).await?);
    }
    let live_during = live(target.http).await?;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let sampler = tokio::spawn(sample_memory(target.pid, plan.sample_every, stop_rx));

    // One budget for every stream: they all flood until the run's frames are spent.
    let budget = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(plan.frames));
    let first_error = std::sync::Arc::new(Mutex::new(None));
    let t0 = Instant::now();
    let mut feeds = Vec::new();
    let mut watchers = Vec::new();
    let mut ids = Vec::new();
    let decisions_seen = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    for c in clients {
        ids.push((
            c.transport,
            crate::loadgen::FrameSink::session_id(&c.feeds[0]).to_string(),
        ));
        for sink in c.feeds {
            let errors = std::sync::Arc::clone(&first_error);
            let budget = std::sync::Arc::clone(&budget);
            feeds.push((
                c.transport,
                tokio::spawn(async move { flood(sink, &budget, &errors).await }),
            ));
        }
        let (mut sub, seen) = (c.subscriber, std::sync::Arc::clone(&decisions_seen));
        watchers.push(tokio::spawn(async move {
            while let Ok(Some(e)) = sub.message().await {
                if matches!(
                    e.event,
                    Some(gazegate_api::v1::decision_event::Event::Decision(_))
                ) {
                    seen.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            }
        }));
    }
    let (mut http, mut grpc) = (FloodCount::default(), FloodCount::default());
    for (transport, task) in feeds {
        // A flooding task does not panic; were one to, its frames would go uncounted and the
        // report's total would show it.
        let count = task.await.unwrap_or_default();
        match transport {
            Transport::Http => http.add(count),
            Transport::Grpc => grpc.add(count),
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    let attacks = match attacks {
        Some(a) => Some(a.stop().await),
        None => None,
    };

    // The clients go: the subscribers hang up, every other session is deleted.
    for w in &watchers {
        w.abort();
    }
    for w in watchers {
        let _ = w.await;
    }
    let subscriber_decisions = decisions_seen.load(std::sync::atomic::Ordering::Relaxed);
    let gone = Instant::now();
    for (k, (_, id)) in ids.iter().enumerate() {
        if k.is_multiple_of(2) {
            let _ = crate::loadgen::http_delete(target.http, &format!("/v1/sessions/{id}")).await;
        }
    }
    let mut live_after = live(target.http).await?;
    let mut settled_s = None;
    while gone.elapsed() < plan.settle {
        live_after = live(target.http).await?;
        if live_after == live_before {
            settled_s = Some(gone.elapsed().as_secs_f64());
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let _ = stop_tx.send(true);
    let (mut samples, fds) = sampler.await.unwrap_or_default();
    let end_mib = resident_mib(target.pid).unwrap_or(f64::NAN);
    let memory = summarize(&mut samples, start_mib, end_mib);
    let descriptors = descriptors(&fds, start_fds, open_descriptors(target.pid).unwrap_or(0));
    let first_error = first_error
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .clone();
    Ok(SoakReport {
        frames: plan.frames,
        seconds,
        http,
        grpc,
        subscriber_decisions,
        first_error,
        memory,
        descriptors,
        attacks,
        live_before,
        live_during,
        live_after,
        settled_s,
    })
}

fn summarize(samples: &mut [f64], start_mib: f64, end_mib: f64) -> Memory {
    let n = samples.len();
    let tenth = (n / 10).max(1).min(n);
    let max_mib = samples.iter().copied().fold(f64::NAN, f64::max);
    let first_tenth_mib = median(&mut samples[..tenth].to_vec());
    let last_tenth_mib = median(&mut samples[n - tenth..].to_vec());
    Memory {
        samples: n,
        start_mib,
        first_tenth_mib,
        last_tenth_mib,
        max_mib,
        end_mib,
    }
}

/// `gazegate serve` (the binary `exe`) as a child process on loopback ports of its own, serving
/// `model` with the `extra` flags: the child and its addresses, once it printed `ready`.
pub fn spawn_serve(
    exe: &std::path::Path,
    model: &std::path::Path,
    extra: &[&str],
) -> std::io::Result<(std::process::Child, Target)> {
    use std::io::BufRead;
    let mut child = std::process::Command::new(exe)
        .args([
            "serve",
            "--http",
            "127.0.0.1:0",
            "--grpc",
            "127.0.0.1:0",
            "--model",
        ])
        .arg(model)
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .spawn()?;
    let stdout = child.stdout.take().expect("stdout is piped");
    let mut addrs = None;
    let mut lines = std::io::BufReader::new(stdout).lines();
    for line in lines.by_ref() {
        let line = line?;
        let after = |scheme: &str| {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(scheme))
                .and_then(|a| a.parse::<SocketAddr>().ok())
        };
        if let (Some(http), Some(grpc)) = (after("http://"), after("grpc://")) {
            addrs = Some((http, grpc));
        }
        if line == "ready" {
            break;
        }
    }
    // Keep reading what it prints, so that it never writes into a closed pipe.
    std::thread::spawn(move || lines.for_each(drop));
    let Some((http, grpc)) = addrs else {
        let _ = child.kill();
        return Err(std::io::Error::other(
            "gazegate serve exited before it was ready",
        ));
    };
    let pid = child.id();
    Ok((child, Target { http, grpc, pid }))
}

impl SoakReport {
    /// The soak's two figures (answers/s and resident-memory growth), the whole report in their
    /// parameters beside `settings` (what the caller ran: model size, queue, idle time).
    pub fn measurements(
        &self,
        plan: &SoakPlan,
        settings: serde_json::Value,
    ) -> Vec<gazegate_report::bench::Measurement> {
        use gazegate_report::bench::{Measurement, Spread, params};
        let mut p = params(settings);
        p.insert("sessions".into(), plan.sessions.into());
        p.insert("connections_per_session".into(), plan.in_flight.into());
        p.insert("growth_bound_mib".into(), GROWTH_BOUND_MIB.into());
        p.insert("passed".into(), self.passed().into());
        let report = serde_json::to_value(self).unwrap_or(serde_json::Value::Null);
        p.insert("report".into(), report);
        let one = |name: &str, unit: &str, v: f64| Measurement {
            name: name.into(),
            unit: unit.into(),
            spread: Spread::of(&[v]),
            params: p.clone(),
        };
        vec![
            one("soak/answers_per_s", "answers/s", self.answers_per_s()),
            one("soak/rss_growth", "MiB", self.memory.growth_mib()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_counts_come_from_the_exposition() {
        let text = "# HELP gazegate_sessions Live gate sessions\ngazegate_sessions 3\ngazegate_streams{kind=\"grpc_subscribe\"} 2\ngazegate_streams{kind=\"websocket\"} 1\ngazegate_sessions_created_total 9\n";
        assert_eq!(
            live_from_metrics(text),
            Live {
                sessions: 3.0,
                streams: 3.0
            }
        );
    }

    #[test]
    fn a_growing_memory_is_not_flat() {
        let mut rising: Vec<f64> = (0..100).map(|i| 100.0 + i as f64).collect();
        let m = summarize(&mut rising, 90.0, 200.0);
        assert!(m.growth_mib() > GROWTH_BOUND_MIB && !m.flat(), "{m:?}");
        let mut level: Vec<f64> = (0..100).map(|i| 100.0 + (i % 7) as f64).collect();
        assert!(summarize(&mut level, 90.0, 100.0).flat());
        assert!(
            !summarize(&mut [100.0; 5], 90.0, 100.0).flat(),
            "too few samples say nothing"
        );
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn resident_memory_of_this_process_reads() {
        let m = resident_mib(std::process::id()).unwrap();
        assert!(m > 1.0 && m < 1e6, "{m}");
    }
}
