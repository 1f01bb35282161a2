//! The gRPC client of the gaze-gate service (issue 7 item 7): subscribes to a session's gate
//! decisions (`gazegate.v1.GazeGate/SubscribeDecisions`) and feeds them into the control loop
//! through a [`GatePublisher`] (the [`crate::SharedGate`] seam).
//!
//! It runs on its own thread with a small single-threaded tokio runtime, so the control loop
//! never waits on the network. Freshness comes from frames, not from the link (SPEC section 6):
//! every decision is published dated by the capture of its frame (`timestamp_s`, the glasses'
//! clock) mapped onto the controller's clock ([`GlassesClock`]: estimated from the stream, or a
//! shared clock), never by its arrival, so a decision about a frame captured 1.5 s ago is 1.5 s
//! old however fresh its arrival. Every keep-alive restates the session's last decision with
//! that decision's capture time, dated the same way (before the map has a sample, by its
//! arrival less the age the server estimated). A date after the arrival is taken as the
//! arrival: evidence is never younger than the message that brought it. So when frames stop, or
//! fall behind, while the stream stays open, the decision ages and the watchdog falls back to
//! posture-only assistance (the paper's EC2) once it is `gate_max_age_s` old; keep-alives
//! cannot hold it on. When the stream ends or fails the link goes down at once and the decision
//! is forgotten; the client reconnects with exponential backoff, and the new stream's first
//! keep-alive says how old the session's last decision is, so a stale On is not revived.
//!
//! Behind a load balancer with several service replicas (docs/deploy.md) the client sends the
//! session id as `gazegate-session` metadata, which the balancer routes by. With
//! [`GateClientConfig::create`] it creates the session itself and, when the service says the
//! session is gone (NOT_FOUND: its replica was lost), creates a new one on a live replica, with
//! posture-only assistance meanwhile; [`GateClient::session_id`] says which one to feed frames.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use gazegate_api::bearer::Bearer;
use gazegate_api::v1::gaze_gate_client::GazeGateClient;
use gazegate_api::v1::{self, decision_event::Event};
use gazegate_api::with_session;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use super::audit::Heard;
use super::clock::{ClockMap, GlassesClock};
use crate::error::{Error, Result};
use crate::gate::{GateLevel, GatePublisher};

/// Client parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GateClientConfig {
    /// The service's gRPC URL, e.g. `http://127.0.0.1:50051`.
    pub url: String,
    /// The session whose decisions to follow.
    pub session_id: String,
    /// First reconnect delay. Default 0.1 s.
    pub backoff_min_s: f64,
    /// Longest reconnect delay. Default 2 s.
    pub backoff_max_s: f64,
    /// Connection timeout. Default 1 s.
    pub connect_timeout_s: f64,
    /// Create the session to follow, with these gate parameters, instead of following
    /// `session_id`; and create a new one whenever the service no longer knows it. Default none.
    #[serde(default)]
    pub create: Option<gazegate_api::json::GateParams>,
    /// How the glasses' clock (the frames' capture times) maps onto the controller's. Default:
    /// estimated from the decisions.
    #[serde(default)]
    pub glasses_clock: GlassesClock,
    /// The bearer token the service wants (`serve --token-file`); never read from or written
    /// to a file with the rest. Default none.
    #[serde(skip)]
    pub token: Option<String>,
    /// The certificate authority (PEM) to trust for a TLS service (`https://` URL). Default
    /// none: plain.
    #[serde(skip)]
    pub tls_ca_pem: Option<Vec<u8>>,
}

impl GateClientConfig {
    /// Defaults for `url` and `session_id`.
    pub fn new(url: impl Into<String>, session_id: impl Into<String>) -> Self {
        Self {
            url: url.into(),
            session_id: session_id.into(),
            backoff_min_s: 0.1,
            backoff_max_s: 2.0,
            connect_timeout_s: 1.0,
            create: None,
            glasses_clock: GlassesClock::default(),
            token: None,
            tls_ca_pem: None,
        }
    }

    /// A client that creates its own session with `params` (see [`GateClientConfig::create`]).
    pub fn creating(url: impl Into<String>, params: gazegate_api::json::GateParams) -> Self {
        Self {
            create: Some(params),
            ..Self::new(url, "")
        }
    }
}

/// Counters of a running client.
#[derive(Debug, Default)]
pub struct GateClientStats {
    /// Successful subscriptions.
    pub connects: AtomicU64,
    /// Streams that ended or failed, and failed connection attempts.
    pub drops: AtomicU64,
    /// Decisions received.
    pub decisions: AtomicU64,
    /// Keep-alives received.
    pub keep_alives: AtomicU64,
    /// Sessions created (with [`GateClientConfig::create`]).
    pub sessions_created: AtomicU64,
    /// Frames the session has dropped unanswered, as its latest decision says.
    pub frames_dropped: AtomicU64,
}

/// What the client heard, kept for an audit of a run (at most the capacity given to
/// [`GateClient::spawn_recording`]; later ones are not kept).
#[derive(Debug, Default)]
struct HeardLog {
    capacity: usize,
    heard: Mutex<Vec<Heard>>,
}

impl HeardLog {
    fn push(&self, h: Heard) {
        let mut heard = self.heard.lock().unwrap_or_else(|p| p.into_inner());
        if heard.len() < self.capacity {
            heard.push(h);
        }
    }
}

/// A running subscription thread; dropping it stops the thread.
#[derive(Debug)]
pub struct GateClient {
    stop: watch::Sender<bool>,
    thread: Option<JoinHandle<()>>,
    stats: Arc<GateClientStats>,
    session: Arc<Mutex<Option<String>>>,
    log: Arc<HeardLog>,
}

impl GateClient {
    /// Start following `config.session_id`, publishing into `publisher` with times from `now_s`
    /// (the control loop's clock).
    pub fn spawn(
        config: GateClientConfig,
        publisher: GatePublisher,
        now_s: impl FnMut() -> f64 + Send + 'static,
    ) -> Result<Self> {
        Self::spawn_recording(config, publisher, now_s, 0)
    }

    /// [`GateClient::spawn`], keeping the first `capacity` decisions and keep-alives heard
    /// ([`GateClient::heard`]) for an audit of the run ([`crate::audit_evidence`]).
    pub fn spawn_recording(
        config: GateClientConfig,
        publisher: GatePublisher,
        mut now_s: impl FnMut() -> f64 + Send + 'static,
        capacity: usize,
    ) -> Result<Self> {
        let endpoint = gazegate_api::connect::endpoint(&config.url, config.tls_ca_pem.as_deref())
            .map_err(|e| Error::Inconsistent {
                what: "gate server URL",
                message: format!("{:?}: {e}", config.url),
            })?
            .connect_timeout(Duration::from_secs_f64(config.connect_timeout_s));
        let bearer =
            Bearer::new(config.token.as_deref()).map_err(|message| Error::Inconsistent {
                what: "gate service token",
                message,
            })?;
        if !(config.backoff_min_s > 0.0 && config.backoff_max_s >= config.backoff_min_s) {
            return Err(Error::Inconsistent {
                what: "backoff_min_s, backoff_max_s",
                message: "need 0 < min <= max".into(),
            });
        }
        let (stop, stop_rx) = watch::channel(false);
        let stats = Arc::new(GateClientStats::default());
        let thread_stats = Arc::clone(&stats);
        let session = Arc::new(Mutex::new(
            (!config.session_id.is_empty()).then(|| config.session_id.clone()),
        ));
        let thread_session = Arc::clone(&session);
        let log = Arc::new(HeardLog {
            capacity,
            heard: Mutex::new(Vec::with_capacity(capacity.min(1 << 16))),
        });
        let thread_log = Arc::clone(&log);
        let thread = std::thread::Builder::new()
            .name("gazegate-gate-client".into())
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(_) => {
                        publisher.link_down();
                        return;
                    }
                };
                let link = Link {
                    endpoint,
                    bearer,
                    clock: Mutex::new(ClockMap::new(config.glasses_clock)),
                    config,
                    stats: thread_stats,
                    session: thread_session,
                    log: thread_log,
                };
                rt.block_on(link.follow(publisher, &mut now_s, stop_rx));
            })
            .map_err(|e| Error::Inconsistent {
                what: "gate client thread",
                message: e.to_string(),
            })?;
        Ok(Self {
            stop,
            thread: Some(thread),
            stats,
            session,
            log,
        })
    }

    /// The decisions and keep-alives heard so far (none unless made with
    /// [`GateClient::spawn_recording`]).
    pub fn heard(&self) -> Vec<Heard> {
        self.log
            .heard
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// The session followed now (`None` while a creating client has none).
    pub fn session_id(&self) -> Option<String> {
        self.session
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// The counters.
    pub fn stats(&self) -> &GateClientStats {
        &self.stats
    }

    /// Stop and join the thread.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        let _ = self.stop.send(true);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for GateClient {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn level_of(level: v1::GateLevel) -> Option<GateLevel> {
    match level {
        v1::GateLevel::On => Some(GateLevel::On),
        v1::GateLevel::Off => Some(GateLevel::Off),
        // A stale read claims no level: it proves nothing about the frames.
        v1::GateLevel::Unspecified | v1::GateLevel::Stale => None,
    }
}

/// The controller-clock time of evidence captured at `capture_s`, heard at `arrival_s`: never
/// after the arrival.
fn dated(clock: &ClockMap, capture_s: f64, arrival_s: f64) -> Option<f64> {
    clock
        .local_time(capture_s, arrival_s)
        .map(|t| t.min(arrival_s))
}

/// The decision a keep-alive arriving at `arrival_s` restates, dated on the controller clock by
/// its capture time, or, while `clock` has no sample, by the age the server estimated: `None`
/// before the session's first decision, or when neither is a usable number (such a keep-alive
/// proves nothing about the frames).
fn restated(k: &v1::KeepAlive, arrival_s: f64, clock: &ClockMap) -> Option<(GateLevel, f64)> {
    let level = level_of(k.last_gate())?;
    if let Some(at_s) = k
        .last_capture_time_s
        .and_then(|c| dated(clock, c, arrival_s))
    {
        return Some((level, at_s));
    }
    let age = k
        .last_decision_age_s
        .filter(|a| a.is_finite() && *a >= 0.0)?;
    Some((level, arrival_s - age))
}

/// A decision heard at `arrival_s`: its level and evidence time on the controller clock, after
/// `clock` has learnt from it.
fn decided(
    d: &v1::FrameDecision,
    arrival_s: f64,
    clock: &mut ClockMap,
) -> Option<(GateLevel, f64)> {
    let level = level_of(d.gate())?;
    clock.observe(d.timestamp_s, arrival_s, d.latency_ms / 1e3);
    Some((level, dated(clock, d.timestamp_s, arrival_s)?))
}

/// What the client thread holds.
struct Link {
    endpoint: tonic::transport::Endpoint,
    bearer: Bearer,
    config: GateClientConfig,
    stats: Arc<GateClientStats>,
    session: Arc<Mutex<Option<String>>>,
    /// The glasses' clock of the session followed.
    clock: Mutex<ClockMap>,
    log: Arc<HeardLog>,
}

/// Why no stream came.
enum NoStream {
    /// The service does not know the session (it expired, or its replica was lost).
    Gone,
    /// Anything else: unreachable, refused, overloaded.
    Failed,
}

impl Link {
    fn current(&self) -> Option<String> {
        self.session
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    fn set_current(&self, id: Option<String>) {
        *self.session.lock().unwrap_or_else(|p| p.into_inner()) = id;
        // Another session may be other glasses, with a clock of their own.
        self.clock
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .restart();
    }

    /// Publish what one message says, and log it.
    fn hear(&self, publisher: &GatePublisher, event: Event, arrival_s: f64) {
        let mut clock = self.clock.lock().unwrap_or_else(|p| p.into_inner());
        let (heard, capture_s, frames_dropped, server_s) = match &event {
            Event::Decision(d) => {
                self.stats.decisions.fetch_add(1, Ordering::Relaxed);
                self.stats
                    .frames_dropped
                    .store(d.frames_dropped, Ordering::Relaxed);
                (
                    decided(d, arrival_s, &mut clock),
                    Some(d.timestamp_s),
                    d.frames_dropped,
                    d.latency_ms / 1e3,
                )
            }
            Event::KeepAlive(k) => {
                self.stats.keep_alives.fetch_add(1, Ordering::Relaxed);
                (
                    restated(k, arrival_s, &clock),
                    k.last_capture_time_s,
                    self.stats.frames_dropped.load(Ordering::Relaxed),
                    0.0,
                )
            }
        };
        drop(clock);
        // Nothing but a decision or a restated one dates the gate: a message without a usable
        // level or time leaves the held decision to age.
        let Some((level, at_s)) = heard else { return };
        publisher.decision(level, at_s);
        self.log.push(Heard {
            arrival_s,
            capture_s: capture_s.unwrap_or(f64::NAN),
            level,
            decision: matches!(event, Event::Decision(_)),
            frames_dropped,
            server_s,
            dated_s: at_s,
        });
    }

    /// Connect, create the session if this client creates its own and has none, subscribe.
    async fn subscribe(
        &self,
    ) -> std::result::Result<tonic::Streaming<v1::DecisionEvent>, NoStream> {
        let channel = self
            .endpoint
            .connect()
            .await
            .map_err(|_| NoStream::Failed)?;
        let mut client = GazeGateClient::with_interceptor(channel, self.bearer.clone());
        let id = match (self.current(), &self.config.create) {
            (Some(id), _) => id,
            (None, Some(params)) => {
                let created = client
                    .create_session(v1::CreateSessionRequest {
                        params: Some(params.clone().into()),
                    })
                    .await
                    .map_err(|_| NoStream::Failed)?
                    .into_inner();
                self.stats.sessions_created.fetch_add(1, Ordering::Relaxed);
                self.set_current(Some(created.session_id.clone()));
                created.session_id
            }
            (None, None) => return Err(NoStream::Failed),
        };
        let request = v1::SubscribeDecisionsRequest {
            session_id: id.clone(),
        };
        match client.subscribe_decisions(with_session(request, &id)).await {
            Ok(stream) => Ok(stream.into_inner()),
            Err(s) if s.code() == tonic::Code::NotFound => Err(NoStream::Gone),
            Err(_) => Err(NoStream::Failed),
        }
    }

    async fn follow(
        &self,
        publisher: GatePublisher,
        now_s: &mut dyn FnMut() -> f64,
        mut stop: watch::Receiver<bool>,
    ) {
        let (config, stats) = (&self.config, &self.stats);
        let mut backoff = config.backoff_min_s;
        while !*stop.borrow() {
            let stream = tokio::select! {
                s = self.subscribe() => s,
                _ = stop.wait_for(|s| *s) => break,
            };
            match stream {
                Ok(mut stream) => {
                    stats.connects.fetch_add(1, Ordering::Relaxed);
                    publisher.connected();
                    backoff = config.backoff_min_s;
                    loop {
                        let msg = tokio::select! {
                            m = stream.message() => m,
                            _ = stop.wait_for(|s| *s) => break,
                        };
                        match msg {
                            Ok(Some(ev)) => {
                                if let Some(event) = ev.event {
                                    self.hear(&publisher, event, now_s());
                                }
                            }
                            Ok(None) | Err(_) => break,
                        }
                    }
                }
                // A session of our own that the service lost: the next try makes a new one.
                Err(NoStream::Gone) if config.create.is_some() => self.set_current(None),
                Err(_) => {}
            }
            // Dropped, refused or never connected: posture-only until the stream is back.
            publisher.link_down();
            stats.drops.fetch_add(1, Ordering::Relaxed);
            if *stop.borrow() {
                break;
            }
            tokio::select! {
                _ = tokio::time::sleep(Duration::from_secs_f64(backoff)) => {}
                _ = stop.wait_for(|s| *s) => break,
            }
            backoff = (backoff * 2.0).min(config.backoff_max_s);
        }
        publisher.link_down();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fsm::GateView;
    use crate::gate::{GateSource, GateWatchdog, LinkState, SharedGate};

    fn keep_alive(age_s: Option<f64>, level: v1::GateLevel) -> v1::KeepAlive {
        v1::KeepAlive {
            server_time_s: 0.0,
            last_decision_age_s: age_s,
            last_gate: level as i32,
            last_capture_time_s: None,
        }
    }

    /// A map with no sample yet: keep-alives fall back to the server's age.
    fn unknown_clock() -> ClockMap {
        ClockMap::new(GlassesClock::default())
    }

    fn decision(capture_s: f64, server_ms: f64, level: v1::GateLevel) -> v1::FrameDecision {
        v1::FrameDecision {
            timestamp_s: capture_s,
            latency_ms: server_ms,
            gate: level as i32,
            ..Default::default()
        }
    }

    #[test]
    fn a_keep_alive_restates_the_last_decision_dated_by_its_age() {
        let clock = unknown_clock();
        let k = keep_alive(Some(0.25), v1::GateLevel::On);
        assert_eq!(restated(&k, 10.0, &clock), Some((GateLevel::On, 9.75)));
        let off = keep_alive(Some(0.0), v1::GateLevel::Off);
        assert_eq!(restated(&off, 3.0, &clock), Some((GateLevel::Off, 3.0)));
        assert_eq!(
            restated(&keep_alive(None, v1::GateLevel::Unspecified), 1.0, &clock),
            None,
            "no frame yet"
        );
        for bad in [-0.1, f64::NAN, f64::INFINITY] {
            assert_eq!(
                restated(&keep_alive(Some(bad), v1::GateLevel::On), 1.0, &clock),
                None,
                "{bad}"
            );
        }
        assert_eq!(
            restated(
                &keep_alive(Some(0.1), v1::GateLevel::Unspecified),
                1.0,
                &clock
            ),
            None
        );
        // The server marks a decision whose evidence is past its bound STALE: it restates nothing.
        assert_eq!(
            restated(&keep_alive(Some(2.0), v1::GateLevel::Stale), 10.0, &clock),
            None
        );
    }

    #[test]
    fn a_keep_alive_counts_from_the_capture_once_the_clock_is_known() {
        // The glasses' clock is 20 s behind ours. The server says 0.1 s, but the last decision's
        // frame was captured at 4.0, which is 24.0 here: at 24.9 it is 0.9 s old.
        let mut clock = ClockMap::new(GlassesClock::Shared { offset_s: 20.0 });
        let mut k = keep_alive(Some(0.1), v1::GateLevel::On);
        k.last_capture_time_s = Some(4.0);
        assert_eq!(restated(&k, 24.9, &clock), Some((GateLevel::On, 24.0)));
        // The estimated clock learns from a decision first (80 ms on the server, 5 ms transit).
        clock = unknown_clock();
        let (_, fallback) = restated(&k, 24.9, &clock).unwrap();
        assert!(
            (fallback - 24.8).abs() < 1e-9,
            "the server's age: {fallback}"
        );
        decided(&decision(3.9, 80.0, v1::GateLevel::On), 23.985, &mut clock).unwrap();
        let (_, at) = restated(&k, 24.9, &clock).unwrap();
        assert!((at - 24.005).abs() < 1e-4, "{at}");
    }

    #[test]
    fn a_decision_is_dated_by_its_capture_not_its_arrival() {
        // Shared clock: a decision about a frame captured at 5.0 arrives now, at 6.5: 1.5 s old,
        // so the watchdog (0.3 s) does not take it, though it arrived this instant.
        let (publisher, mut gate) = SharedGate::new();
        let w = GateWatchdog::new(0.3);
        let mut clock = ClockMap::new(GlassesClock::Shared { offset_s: 0.0 });
        publisher.connected();
        let (level, at_s) =
            decided(&decision(5.0, 20.0, v1::GateLevel::On), 6.5, &mut clock).unwrap();
        publisher.decision(level, at_s);
        assert_eq!((level, at_s), (GateLevel::On, 5.0));
        assert_eq!(w.view(&gate.sample(6.5), 6.5), GateView::Unavailable);
        // A fresh one counts.
        let (level, at_s) =
            decided(&decision(6.45, 20.0, v1::GateLevel::On), 6.5, &mut clock).unwrap();
        publisher.decision(level, at_s);
        assert_eq!(w.view(&gate.sample(6.5), 6.5), GateView::On);
        // A capture time after the arrival (a wrong offset, a glasses clock ahead) is dated at
        // the arrival: it ages from there instead of staying fresh for its lead.
        let (_, at_s) = decided(&decision(60.0, 20.0, v1::GateLevel::On), 6.5, &mut clock).unwrap();
        assert_eq!(at_s, 6.5);
        assert!(
            decided(
                &decision(6.6, 20.0, v1::GateLevel::Unspecified),
                6.7,
                &mut clock
            )
            .is_none()
        );
    }

    #[test]
    fn keep_alives_never_make_an_old_decision_fresh() {
        // Frames stop at 1.0 s with the gate On; the stream stays open and a keep-alive arrives
        // every 0.1 s restating that decision, with its capture time and with the age the
        // server measures (either alone must let it go stale).
        for with_capture in [false, true] {
            let (publisher, mut gate) = SharedGate::new();
            let w = GateWatchdog::new(0.3);
            let mut clock = unknown_clock();
            publisher.connected();
            let (level, at_s) =
                decided(&decision(1.0, 0.0, v1::GateLevel::On), 1.0, &mut clock).unwrap();
            publisher.decision(level, at_s);
            for k in 0..20 {
                let arrival = 1.05 + 0.1 * f64::from(k);
                let mut ka = keep_alive(Some(arrival - 1.0), v1::GateLevel::On);
                if with_capture {
                    ka.last_decision_age_s = Some(0.0); // a server that lies: the capture wins
                    ka.last_capture_time_s = Some(1.0);
                }
                let (level, at_s) = restated(&ka, arrival, &clock).unwrap();
                publisher.decision(level, at_s);
                let want = if arrival < 1.3 {
                    GateView::On
                } else {
                    GateView::Unavailable
                };
                assert_eq!(
                    w.view(&gate.sample(arrival), arrival),
                    want,
                    "at {arrival} s (capture {with_capture})"
                );
            }
        }
    }

    #[test]
    fn a_bad_url_is_refused_with_its_text() {
        let (p, _) = SharedGate::new();
        let e = GateClient::spawn(GateClientConfig::new("not a url", "s"), p, || 0.0).unwrap_err();
        assert!(e.to_string().contains("not a url"), "{e}");
    }

    #[test]
    fn no_server_means_link_down_and_retries() {
        // Port 9 on loopback (discard) has no gRPC server: connections fail fast.
        let (p, mut gate) = SharedGate::new();
        let mut cfg = GateClientConfig::new("http://127.0.0.1:9", "s");
        cfg.backoff_min_s = 0.01;
        cfg.backoff_max_s = 0.02;
        let client = GateClient::spawn(cfg, p, || 0.0).unwrap();
        let t0 = std::time::Instant::now();
        while client.stats().drops.load(Ordering::Relaxed) < 3 {
            assert!(t0.elapsed() < Duration::from_secs(10), "no retries");
            std::thread::sleep(Duration::from_millis(10));
        }
        assert_eq!(gate.sample(0.0).link, LinkState::Down);
        assert_eq!(client.stats().connects.load(Ordering::Relaxed), 0);
        client.stop();
    }
}
