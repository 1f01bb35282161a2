//! Prometheus metrics of one server instance (served as text at `/metrics`).
//!
//! Names follow the Prometheus conventions (`_seconds`, `_total`); the set mirrors what Triton
//! and BentoML expose: request and inference latency histograms, queue depth, batch sizes,
//! sessions, and, for this service, gate edges and rejections.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// Labels of a request.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct RequestLabels {
    /// `http` or `grpc`.
    pub api: String,
    /// The route template or gRPC method.
    pub route: String,
    /// HTTP status or gRPC code.
    pub status: String,
}

/// Labels of a gate edge.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct EdgeLabels {
    /// `rising` or `falling`.
    pub direction: String,
}

/// Labels of a rejection.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct RejectLabels {
    /// `queue_full`, `timeout`, `too_many_sessions`.
    pub reason: String,
}

/// Labels of a dropped frame.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct DropLabels {
    /// `overtaken` (a newer frame came before its turn) or `too_old` (past
    /// `max_frame_age_ms` when inference would start).
    pub reason: String,
}

/// Labels of an open stream.
#[derive(Debug, Clone, PartialEq, Eq, Hash, EncodeLabelSet)]
pub struct StreamLabels {
    /// `grpc_stream_frames`, `grpc_subscribe` or `websocket`.
    pub kind: String,
}

type HistogramFamily<L> = Family<L, Histogram, fn() -> Histogram>;

/// One open stream's place in [`Metrics::streams`], given back when the stream's task ends
/// (however it ends), so a leaked task shows as a gauge that does not fall.
#[derive(Debug)]
pub struct StreamGuard(Gauge);

impl Drop for StreamGuard {
    fn drop(&mut self) {
        self.0.dec();
    }
}

fn latency_histogram() -> Histogram {
    // 0.5 ms .. ~2 s.
    Histogram::new(exponential_buckets(0.0005, 2.0, 13))
}

/// The metrics of one server.
#[derive(Debug)]
pub struct Metrics {
    registry: Registry,
    /// Request latency by API, route and status.
    pub requests: HistogramFamily<RequestLabels>,
    /// Detector run time per batch.
    pub inference_seconds: Histogram,
    /// Frames per detector run.
    pub batch_size: Histogram,
    /// Frames waiting for the detector.
    pub queue_depth: Gauge,
    /// Live sessions.
    pub sessions: Gauge,
    /// Gate edges.
    pub edges: Family<EdgeLabels, Counter>,
    /// Rejected requests.
    pub rejections: Family<RejectLabels, Counter>,
    /// Frames through the gate.
    pub frames: Counter,
    /// Frames dropped unanswered, by reason (latest frame wins).
    pub frames_dropped: Family<DropLabels, Counter>,
    /// Frames whose decoding or inference panicked (each answered 500, the instance lived).
    pub panics: Counter,
    /// Worker loops restarted after a panic outside a frame.
    pub instance_restarts: Counter,
    /// Model instances serving the queue.
    pub instances_live: Gauge,
    /// Open streams (each a task on the server) by kind.
    pub streams: Family<StreamLabels, Gauge>,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// A fresh registry.
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("gazegate");
        let requests = HistogramFamily::<RequestLabels>::new_with_constructor(
            latency_histogram as fn() -> Histogram,
        );
        registry.register(
            "request_duration_seconds",
            "Request latency, arrival to answer",
            requests.clone(),
        );
        let inference_seconds = latency_histogram();
        registry.register(
            "inference_duration_seconds",
            "Detector run time per batch",
            inference_seconds.clone(),
        );
        let batch_size = Histogram::new([1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 32.0]);
        registry.register(
            "inference_batch_size",
            "Frames per detector run",
            batch_size.clone(),
        );
        let queue_depth = Gauge::default();
        registry.register(
            "inference_queue_depth",
            "Frames waiting for the detector",
            queue_depth.clone(),
        );
        let sessions = Gauge::default();
        registry.register("sessions", "Live gate sessions", sessions.clone());
        let edges = Family::<EdgeLabels, Counter>::default();
        registry.register("gate_edges", "Gate edges by direction", edges.clone());
        let rejections = Family::<RejectLabels, Counter>::default();
        registry.register(
            "rejections",
            "Requests refused by reason",
            rejections.clone(),
        );
        let frames = Counter::default();
        registry.register("frames", "Frames through the gate", frames.clone());
        let frames_dropped = Family::<DropLabels, Counter>::default();
        registry.register(
            "frames_dropped",
            "Frames dropped unanswered so that a newer one is answered in time, by reason",
            frames_dropped.clone(),
        );
        // Both series from the start, so a scrape shows 0 rather than nothing.
        for reason in ["overtaken", "too_old"] {
            let _ = frames_dropped.get_or_create(&DropLabels {
                reason: reason.into(),
            });
        }
        let panics = Counter::default();
        registry.register(
            "panics",
            "Frames whose decoding or inference panicked",
            panics.clone(),
        );
        let instance_restarts = Counter::default();
        registry.register(
            "instance_restarts",
            "Model instance loops restarted after a panic",
            instance_restarts.clone(),
        );
        let instances_live = Gauge::default();
        registry.register(
            "instances_live",
            "Model instances serving the queue",
            instances_live.clone(),
        );
        let streams = Family::<StreamLabels, Gauge>::default();
        registry.register(
            "streams",
            "Open streams (server tasks) by kind",
            streams.clone(),
        );
        for kind in ["grpc_stream_frames", "grpc_subscribe", "websocket"] {
            let _ = streams.get_or_create(&StreamLabels { kind: kind.into() });
        }
        Self {
            registry,
            requests,
            inference_seconds,
            batch_size,
            queue_depth,
            sessions,
            edges,
            rejections,
            frames,
            frames_dropped,
            panics,
            instance_restarts,
            instances_live,
            streams,
        }
    }

    /// Record one request.
    pub fn request(&self, api: &str, route: &str, status: &str, seconds: f64) {
        self.requests
            .get_or_create(&RequestLabels {
                api: api.into(),
                route: route.into(),
                status: status.into(),
            })
            .observe(seconds);
    }

    /// Count a rejection.
    pub fn reject(&self, reason: &str) {
        self.rejections
            .get_or_create(&RejectLabels {
                reason: reason.into(),
            })
            .inc();
    }

    /// Count a stream of `kind` open until the guard is dropped.
    pub fn stream_open(&self, kind: &str) -> StreamGuard {
        let g = self
            .streams
            .get_or_create(&StreamLabels { kind: kind.into() })
            .clone();
        g.inc();
        StreamGuard(g)
    }

    /// The Prometheus text exposition.
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exposition_names_every_metric() {
        let m = Metrics::new();
        m.request("http", "/v1/detect", "200", 0.01);
        m.edges
            .get_or_create(&EdgeLabels {
                direction: "rising".into(),
            })
            .inc();
        m.batch_size.observe(3.0);
        let text = m.render();
        for name in [
            "gazegate_request_duration_seconds_bucket",
            "gazegate_inference_duration_seconds",
            "gazegate_inference_batch_size",
            "gazegate_inference_queue_depth",
            "gazegate_sessions",
            "gazegate_streams{kind=\"websocket\"} 0",
            "gazegate_gate_edges_total{direction=\"rising\"} 1",
            "gazegate_frames_dropped_total{reason=\"overtaken\"} 0",
            "gazegate_frames_dropped_total{reason=\"too_old\"} 0",
            "route=\"/v1/detect\"",
        ] {
            assert!(text.contains(name), "{name} missing from\n{text}");
        }
    }

    #[test]
    fn a_stream_counts_until_its_guard_drops() {
        let m = Metrics::new();
        let a = m.stream_open("grpc_subscribe");
        let b = m.stream_open("grpc_subscribe");
        assert!(
            m.render()
                .contains("gazegate_streams{kind=\"grpc_subscribe\"} 2")
        );
        drop(a);
        drop(b);
        assert!(
            m.render()
                .contains("gazegate_streams{kind=\"grpc_subscribe\"} 0")
        );
    }
}
