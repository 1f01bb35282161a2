//! Server configuration: defaults, a TOML file, then flags / environment (applied by the CLI).
//!
//! ```toml
//! http = "127.0.0.1:8080"
//! grpc = "127.0.0.1:50051"
//! request_timeout_ms = 2000
//! [detector]
//! instances = 2
//! intra_threads = 1
//! [scheduler]
//! max_batch = 1
//! max_wait_ms = 2.0
//! [sessions]
//! max_sessions = 64
//! [gate]
//! n_on = 8
//! ```

use std::net::SocketAddr;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::gate::GateConfig;
use crate::scheduler::SchedulerConfig;
use crate::session::SessionLimits;

/// Everything `gazegate serve` can be told.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// HTTP / WebSocket address. Default 127.0.0.1:8080 (loopback: SPEC "Across everything").
    pub http: SocketAddr,
    /// gRPC address. Default 127.0.0.1:50051.
    pub grpc: SocketAddr,
    /// Longest wait for the detector per request, milliseconds. Default 2000.
    pub request_timeout_ms: u64,
    /// Largest request body (an encoded frame), bytes. Default 8 MiB.
    pub max_body_bytes: usize,
    /// How long shutdown waits for in-flight requests and streams, seconds. Default 10.
    pub drain_timeout_s: f64,
    /// Keep-alive period of `SubscribeDecisions` while no decision is made, ms. Default 250.
    pub keepalive_ms: u64,
    /// Detector runs before the server reports ready. Default 2.
    pub warmup_runs: usize,
    /// Detector post-processing and threads.
    pub detector: DetectorSettings,
    /// The inference queue.
    pub scheduler: SchedulerConfig,
    /// The session table.
    pub sessions: SessionLimits,
    /// Gate parameters of sessions that do not set their own.
    pub gate: GateConfig,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            http: SocketAddr::from(([127, 0, 0, 1], 8080)),
            grpc: SocketAddr::from(([127, 0, 0, 1], 50051)),
            request_timeout_ms: 2000,
            max_body_bytes: 8 << 20,
            drain_timeout_s: 10.0,
            keepalive_ms: 250,
            warmup_runs: 2,
            detector: DetectorSettings::default(),
            scheduler: SchedulerConfig::default(),
            sessions: SessionLimits::default(),
            gate: GateConfig::default(),
        }
    }
}

/// How the ONNX model is run and its output filtered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorSettings {
    /// Confidence threshold. Default 0.25 (Ultralytics predict).
    pub conf: f32,
    /// NMS IoU threshold. Default 0.7 (Ultralytics).
    pub iou: f32,
    /// Detections per image at most. Default 300 (Ultralytics).
    pub max_det: usize,
    /// Copies of the model, each with its own ONNX Runtime session and worker thread, taking
    /// batches from the one queue (Triton's `instance_group`). Default 2: on the reference
    /// machine's 2 cores, two single-threaded instances answer about 1.35x the frames of one
    /// instance with 2 threads (README, "Scheduling and limits").
    pub instances: usize,
    /// ONNX Runtime intra-op threads per instance. Default 1 (one core per instance).
    pub intra_threads: usize,
}

impl Default for DetectorSettings {
    fn default() -> Self {
        Self { conf: 0.25, iou: 0.7, max_det: 300, instances: 2, intra_threads: 1 }
    }
}

impl DetectorSettings {
    /// The post-processing configuration.
    pub fn postprocess(&self) -> gazegate_infer::PostprocessConfig {
        gazegate_infer::PostprocessConfig { conf: self.conf, iou: self.iou, max_det: self.max_det, ..Default::default() }
    }

    /// The ONNX Runtime session configuration.
    pub fn session(&self) -> gazegate_infer::SessionConfig {
        gazegate_infer::SessionConfig { intra_threads: self.intra_threads.max(1), ..Default::default() }
    }
}

impl ServerConfig {
    /// Read a TOML file (missing keys take the defaults).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| Error::ConfigFile { path: path.to_path_buf(), message: e.to_string() })?;
        let config: Self =
            toml::from_str(&text).map_err(|e| Error::ConfigFile { path: path.to_path_buf(), message: e.to_string() })?;
        config.validate()?;
        Ok(config)
    }

    /// Check every field.
    pub fn validate(&self) -> Result<()> {
        self.scheduler.validate()?;
        let d = &self.detector;
        if !(0.0..=1.0).contains(&d.conf) || !(0.0..=1.0).contains(&d.iou) || d.max_det == 0 {
            return Err(Error::Config { name: "detector", message: format!("conf {} and iou {} must be in [0, 1], max_det {} >= 1", d.conf, d.iou, d.max_det) });
        }
        if !(1..=64).contains(&d.instances) {
            return Err(Error::Config { name: "detector.instances", message: format!("{}: must be 1..=64", d.instances) });
        }
        self.gate.validate()?;
        if self.sessions.max_sessions == 0 {
            return Err(Error::Config { name: "sessions.max_sessions", message: "must be at least 1".into() });
        }
        if !(self.sessions.idle_s.is_finite() && self.sessions.idle_s > 0.0) {
            return Err(Error::Config { name: "sessions.idle_s", message: format!("{}: must be > 0", self.sessions.idle_s) });
        }
        if self.request_timeout_ms == 0 {
            return Err(Error::Config { name: "request_timeout_ms", message: "must be > 0".into() });
        }
        if self.max_body_bytes < 1024 {
            return Err(Error::Config { name: "max_body_bytes", message: format!("{}: must be at least 1024", self.max_body_bytes) });
        }
        if !(self.drain_timeout_s.is_finite() && self.drain_timeout_s >= 0.0) {
            return Err(Error::Config { name: "drain_timeout_s", message: format!("{}: must be >= 0", self.drain_timeout_s) });
        }
        if self.keepalive_ms == 0 {
            return Err(Error::Config { name: "keepalive_ms", message: "must be > 0".into() });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_toml_file_overrides_only_what_it_names() {
        let dir = std::env::temp_dir().join(format!("gazegate-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("serve.toml");
        std::fs::write(&p, "http = \"127.0.0.1:9000\"\n[scheduler]\nmax_batch = 4\n[gate]\nn_on = 5\n").unwrap();
        let c = ServerConfig::load(&p).unwrap();
        assert_eq!(c.http.port(), 9000);
        assert_eq!(c.scheduler.max_batch, 4);
        assert_eq!(c.scheduler.queue_capacity, SchedulerConfig::default().queue_capacity);
        assert_eq!(c.gate.n_on, 5);
        assert!(c.grpc.ip().is_loopback(), "loopback by default");
        std::fs::write(&p, "[gate]\nn_onn = 5\n").unwrap();
        let e = ServerConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("serve.toml") && e.contains("n_onn"), "{e}");
        std::fs::write(&p, "[gate]\nrho_on = 2.0\n").unwrap();
        assert!(ServerConfig::load(&p).unwrap_err().to_string().contains("rho_on"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
