//! The gRPC client of the gaze-gate service (issue 7 item 7): subscribes to a session's gate
//! decisions (`gazegate.v1.GazeGate/SubscribeDecisions`) and feeds them into the control loop
//! through a [`GatePublisher`] (the [`crate::SharedGate`] seam).
//!
//! It runs on its own thread with a small single-threaded tokio runtime, so the control loop
//! never waits on the network. Every decision is published with its arrival time on the
//! controller's clock, every keep-alive refreshes the link; when the stream ends or fails the
//! link goes down at once (the watchdog then falls back to posture-only assistance, the
//! paper's EC2) and the client reconnects with exponential backoff.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use gazegate_api::v1::gaze_gate_client::GazeGateClient;
use gazegate_api::v1::{self, decision_event::Event};
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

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
}

/// A running subscription thread; dropping it stops the thread.
#[derive(Debug)]
pub struct GateClient {
    stop: watch::Sender<bool>,
    thread: Option<JoinHandle<()>>,
    stats: Arc<GateClientStats>,
}

impl GateClient {
    /// Start following `config.session_id`, publishing into `publisher` with times from `now_s`
    /// (the control loop's clock).
    pub fn spawn(
        config: GateClientConfig,
        publisher: GatePublisher,
        mut now_s: impl FnMut() -> f64 + Send + 'static,
    ) -> Result<Self> {
        let endpoint = tonic::transport::Endpoint::from_shared(config.url.clone())
            .map_err(|e| Error::Inconsistent {
                what: "gate server URL",
                message: format!("{:?}: {e}", config.url),
            })?
            .connect_timeout(Duration::from_secs_f64(config.connect_timeout_s));
        if !(config.backoff_min_s > 0.0 && config.backoff_max_s >= config.backoff_min_s) {
            return Err(Error::Inconsistent {
                what: "backoff_min_s, backoff_max_s",
                message: "need 0 < min <= max".into(),
            });
        }
        let (stop, stop_rx) = watch::channel(false);
        let stats = Arc::new(GateClientStats::default());
        let thread_stats = Arc::clone(&stats);
        let thread = std::thread::Builder::new()
            .name("gazegate-gate-client".into())
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
                    Ok(rt) => rt,
                    Err(_) => {
                        publisher.link_down();
                        return;
                    }
                };
                rt.block_on(follow(endpoint, config, publisher, &mut now_s, stop_rx, thread_stats));
            })
            .map_err(|e| Error::Inconsistent {
                what: "gate client thread",
                message: e.to_string(),
            })?;
        Ok(Self {
            stop,
            thread: Some(thread),
            stats,
        })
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

fn level_of(d: &v1::FrameDecision) -> Option<GateLevel> {
    match d.gate() {
        v1::GateLevel::On => Some(GateLevel::On),
        v1::GateLevel::Off => Some(GateLevel::Off),
        v1::GateLevel::Unspecified => None,
    }
}

async fn follow(
    endpoint: tonic::transport::Endpoint,
    config: GateClientConfig,
    publisher: GatePublisher,
    now_s: &mut dyn FnMut() -> f64,
    mut stop: watch::Receiver<bool>,
    stats: Arc<GateClientStats>,
) {
    let mut backoff = config.backoff_min_s;
    while !*stop.borrow() {
        let session = async {
            let channel = endpoint.connect().await.ok()?;
            let mut client = GazeGateClient::new(channel);
            let stream = client
                .subscribe_decisions(v1::SubscribeDecisionsRequest {
                    session_id: config.session_id.clone(),
                })
                .await
                .ok()?;
            Some(stream.into_inner())
        };
        let stream = tokio::select! {
            s = session => s,
            _ = stop.wait_for(|s| *s) => break,
        };
        if let Some(mut stream) = stream {
            stats.connects.fetch_add(1, Ordering::Relaxed);
            publisher.heard(now_s());
            backoff = config.backoff_min_s;
            loop {
                let msg = tokio::select! {
                    m = stream.message() => m,
                    _ = stop.wait_for(|s| *s) => break,
                };
                match msg {
                    Ok(Some(ev)) => match ev.event {
                        Some(Event::Decision(d)) => match level_of(&d) {
                            Some(level) => {
                                stats.decisions.fetch_add(1, Ordering::Relaxed);
                                publisher.decision(level, now_s());
                            }
                            None => publisher.heard(now_s()),
                        },
                        Some(Event::KeepAlive(_)) | None => publisher.heard(now_s()),
                    },
                    Ok(None) | Err(_) => break,
                }
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gate::{GateSource, LinkState, SharedGate};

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
