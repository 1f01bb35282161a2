//! Server configuration: defaults, a TOML file, then flags / environment (applied by the CLI).
//!
//! ```toml
//! http = "127.0.0.1:8080"
//! grpc = "127.0.0.1:50051"
//! request_timeout_ms = 2000
//! max_frame_age_ms = 250         # optional: live glasses' frames older than this are dropped
//! [detector]
//! instances = 2
//! intra_threads = 1
//! [detector.remote]            # optional: the model on an Open Inference Protocol server
//! url = "oip://127.0.0.1:8001"
//! model_name = "gazegate"
//! [scheduler]
//! max_batch = 1
//! max_wait_ms = 2.0
//! max_image_pixels = 16777216
//! [http_limits]
//! header_timeout_ms = 10000
//! [grpc_limits]
//! first_message_timeout_ms = 5000
//! handshake_timeout_ms = 10000
//! evict_idle_after_ms = 2000
//! [sessions]
//! max_sessions = 64
//! max_subscribers = 8
//! [gate]
//! n_on = 8
//! [tls]
//! cert = "server.crt"
//! key = "server.key"
//! ```

use std::net::SocketAddr;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::auth::Token;
use crate::error::{Error, Result};
use crate::gate::GateConfig;
use crate::limits::{GrpcLimits, HttpLimits, count_in, millis_in, seconds_in};
use crate::oip::RemoteModel;
use crate::scheduler::SchedulerConfig;
use crate::session::SessionLimits;
use crate::tls::TlsFiles;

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
    /// How old a frame may be when its inference starts, milliseconds since its capture on the
    /// glasses' clock (as the session estimates that clock from its frames' arrivals); an older
    /// one is dropped unanswered (sessions of frame policy `latest`). For live glasses: set it
    /// below the controller's `gate_max_age_s` less an inference, since an older frame's
    /// decision would come too late to be used. Default none: a client whose frame times are
    /// not capture times (a batch of stills, timestamps all 0) would have every frame dropped.
    /// 1..=60000.
    pub max_frame_age_ms: Option<f64>,
    /// Largest request body (an encoded frame), bytes. Default 8 MiB.
    pub max_body_bytes: usize,
    /// How long shutdown waits for in-flight requests and streams, seconds. Default 10.
    pub drain_timeout_s: f64,
    /// Keep-alive period of `SubscribeDecisions` while no decision is made, ms. Default 250.
    pub keepalive_ms: u64,
    /// Detector runs before the server reports ready. Default 2.
    pub warmup_runs: usize,
    /// Pixels a frame may declare at most (width x height, read from its header before any
    /// decoding): a small PNG can declare 23000 x 23000. Default 4096 x 4096, well above 4K video.
    pub max_image_pixels: u64,
    /// HTTP connection limits and timeouts.
    pub http_limits: HttpLimits,
    /// gRPC connection limits and timeouts.
    pub grpc_limits: GrpcLimits,
    /// The bearer token clients must send (none: no authentication). Never read from the TOML
    /// file, so a config file can be shared: `gazegate serve --token-file` or `GAZEGATE_TOKEN`.
    #[serde(skip)]
    pub token: Option<Token>,
    /// Serve a non-loopback address without a token (`--insecure`; only on the command line).
    #[serde(skip)]
    pub insecure: bool,
    /// TLS on both listeners (none: plain TCP, fine on loopback).
    pub tls: Option<TlsFiles>,
    /// Detector post-processing and threads.
    pub detector: DetectorSettings,
    /// The inference queue.
    pub scheduler: SchedulerConfig,
    /// The session table.
    pub sessions: SessionLimits,
    /// Gate parameters of sessions that do not set their own.
    pub gate: GateConfig,
    /// This service's name among replicas behind a load balancer (`--replica`): every session
    /// id starts with it and a `-`, so the balancer routes a session to the replica holding it
    /// (docs/deploy.md). 1-16 lower-case letters and digits. Default none.
    pub replica: Option<String>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            http: SocketAddr::from(([127, 0, 0, 1], 8080)),
            grpc: SocketAddr::from(([127, 0, 0, 1], 50051)),
            request_timeout_ms: 2000,
            max_frame_age_ms: None,
            max_body_bytes: 8 << 20,
            drain_timeout_s: 10.0,
            keepalive_ms: 250,
            warmup_runs: 2,
            max_image_pixels: 4096 * 4096,
            http_limits: HttpLimits::default(),
            grpc_limits: GrpcLimits::default(),
            token: None,
            insecure: false,
            tls: None,
            detector: DetectorSettings::default(),
            scheduler: SchedulerConfig::default(),
            sessions: SessionLimits::default(),
            gate: GateConfig::default(),
            replica: None,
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
    /// instance with 2 threads (docs/service.md, "Scheduling and limits").
    pub instances: usize,
    /// ONNX Runtime intra-op threads per instance. Default 1 (one core per instance).
    pub intra_threads: usize,
    /// Run the model on an Open Inference Protocol server instead of in process
    /// (`[detector.remote]`, `serve --detector oip://HOST:PORT`); `instances` is then the number
    /// of calls kept in flight. Default none.
    pub remote: Option<RemoteModel>,
}

impl Default for DetectorSettings {
    fn default() -> Self {
        Self {
            conf: 0.25,
            iou: 0.7,
            max_det: 300,
            instances: 2,
            intra_threads: 1,
            remote: None,
        }
    }
}

impl DetectorSettings {
    /// The post-processing configuration.
    pub fn postprocess(&self) -> gazegate_infer::PostprocessConfig {
        gazegate_infer::PostprocessConfig {
            conf: self.conf,
            iou: self.iou,
            max_det: self.max_det,
            ..Default::default()
        }
    }

    /// The ONNX Runtime session configuration.
    pub fn session(&self) -> gazegate_infer::SessionConfig {
        gazegate_infer::SessionConfig {
            intra_threads: self.intra_threads.max(1),
            ..Default::default()
        }
    }
}

impl ServerConfig {
    /// Read a TOML file (missing keys take the defaults).
    pub fn load(path: &Path) -> Result<Self> {
        let small = gazegate_report::bounded::FileBound::SMALL;
        let text = gazegate_report::bounded::read_to_string(path, small).map_err(|e| {
            Error::ConfigFile {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })?;
        let config: Self = toml::from_str(&text).map_err(|e| Error::ConfigFile {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        config.validate_values()?;
        Ok(config)
    }

    /// Check every field, that a non-loopback address has a token or `insecure`, and that the
    /// TLS files (if any) hold a certificate and its key.
    pub fn validate(&self) -> Result<()> {
        self.validate_values()?;
        self.check_exposure()?;
        self.tls
            .as_ref()
            .map_or(Ok(()), |t| t.acceptors().map(drop))
    }

    /// Anyone who can reach the port can read, feed or delete any session: off loopback, that
    /// takes a token, or an explicit `insecure`.
    fn check_exposure(&self) -> Result<()> {
        let exposed = [("http", self.http), ("grpc", self.grpc)]
            .into_iter()
            .find(|(_, a)| !a.ip().is_loopback());
        match exposed {
            Some((name, addr)) if self.token.is_none() && !self.insecure => Err(Error::Config {
                name,
                message: format!(
                    "{addr} is not a loopback address: give a token (--token-file or GAZEGATE_TOKEN), or pass --insecure to serve it unauthenticated"
                ),
            }),
            _ => Ok(()),
        }
    }

    /// Check every field's range (the file alone: a token may still come from the command line).
    fn validate_values(&self) -> Result<()> {
        self.scheduler.validate()?;
        let d = &self.detector;
        if !(0.0..=1.0).contains(&d.conf) || !(0.0..=1.0).contains(&d.iou) {
            return Err(Error::Config {
                name: "detector",
                message: format!("conf {} and iou {} must be in [0, 1]", d.conf, d.iou),
            });
        }
        count_in("detector.max_det", d.max_det, 1..=100_000)?;
        // 0 takes one thread, as 1 does.
        count_in("detector.intra_threads", d.intra_threads, 0..=1024)?;
        count_in("warmup_runs", self.warmup_runs, 0..=1000)?;
        if !(1..=64).contains(&d.instances) {
            return Err(Error::Config {
                name: "detector.instances",
                message: format!("{}: must be 1..=64", d.instances),
            });
        }
        if let Some(r) = &d.remote {
            r.authority().map_err(|message| Error::Config {
                name: "detector.remote.url",
                message,
            })?;
            millis_in("detector.remote.timeout_ms", r.timeout_ms, 1..=600_000)?;
            if r.model_name.is_empty() {
                return Err(Error::Config {
                    name: "detector.remote.model_name",
                    message: "the model's name on the inference server is empty".into(),
                });
            }
        }
        self.gate.validate()?;
        if let Some(r) = &self.replica {
            let fine = (1..=16).contains(&r.len())
                && r.bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit());
            if !fine {
                return Err(Error::Config {
                    name: "replica",
                    message: format!("{r:?}: must be 1-16 lower-case letters and digits"),
                });
            }
        }
        let s = &self.sessions;
        count_in("sessions.max_sessions", s.max_sessions, 1..=100_000)?;
        count_in("sessions.max_subscribers", s.max_subscribers, 1..=1024)?;
        count_in(
            "sessions.max_gaze_per_request",
            s.max_gaze_per_request,
            1..=1_000_000,
        )?;
        seconds_in(
            "sessions.max_clock_jump_s",
            s.max_clock_jump_s,
            0.001..=86_400.0,
        )?;
        seconds_in("sessions.stale_after_s", s.stale_after_s, 0.001..=3600.0)?;
        // A week at most: the reaper and `Duration::from_secs_f64` take it as it is.
        seconds_in("sessions.idle_s", s.idle_s, 0.01..=604_800.0)?;
        millis_in("request_timeout_ms", self.request_timeout_ms, 1..=600_000)?;
        if let Some(ms) = self.max_frame_age_ms
            && !(ms.is_finite() && (1.0..=60_000.0).contains(&ms))
        {
            return Err(Error::Config {
                name: "max_frame_age_ms",
                message: format!("{ms} ms: must be in [1, 60000] ms"),
            });
        }
        // 1 GiB at most: the gRPC message limit adds 64 KiB to it.
        count_in("max_body_bytes", self.max_body_bytes, 1024..=1 << 30)?;
        seconds_in("drain_timeout_s", self.drain_timeout_s, 0.0..=3600.0)?;
        millis_in("keepalive_ms", self.keepalive_ms, 1..=60_000)?;
        if !(1..=1 << 28).contains(&self.max_image_pixels) {
            return Err(Error::Config {
                name: "max_image_pixels",
                message: format!("{}: must be 1..={}", self.max_image_pixels, 1u64 << 28),
            });
        }
        crate::limits::validate(&self.http_limits, &self.grpc_limits)?;
        self.tls.as_ref().map_or(Ok(()), TlsFiles::validate)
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
        std::fs::write(
            &p,
            "http = \"127.0.0.1:9000\"\n[scheduler]\nmax_batch = 4\n[gate]\nn_on = 5\n",
        )
        .unwrap();
        let c = ServerConfig::load(&p).unwrap();
        assert_eq!(c.http.port(), 9000);
        assert_eq!(c.scheduler.max_batch, 4);
        assert_eq!(
            c.scheduler.queue_capacity,
            SchedulerConfig::default().queue_capacity
        );
        assert_eq!(c.gate.n_on, 5);
        assert!(c.grpc.ip().is_loopback(), "loopback by default");
        std::fs::write(&p, "[gate]\nn_onn = 5\n").unwrap();
        let e = ServerConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("serve.toml") && e.contains("n_onn"), "{e}");
        std::fs::write(&p, "[gate]\nrho_on = 2.0\n").unwrap();
        assert!(
            ServerConfig::load(&p)
                .unwrap_err()
                .to_string()
                .contains("rho_on")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn every_duration_is_range_checked_at_load_naming_its_key() {
        // Each of these passed the old validation and panicked later in `Duration::from_secs_f64`
        // (the reaper, shutdown) or overflowed a deadline.
        let dir = tempfile_dir("durations");
        let p = dir.join("serve.toml");
        for (toml, key) in [
            ("[sessions]\nidle_s = 1e20\n", "sessions.idle_s"),
            ("[sessions]\nidle_s = nan\n", "sessions.idle_s"),
            ("[sessions]\nidle_s = 0.0\n", "sessions.idle_s"),
            ("drain_timeout_s = 1e20\n", "drain_timeout_s"),
            ("drain_timeout_s = -1.0\n", "drain_timeout_s"),
            ("drain_timeout_s = inf\n", "drain_timeout_s"),
            ("request_timeout_ms = 9999999999999\n", "request_timeout_ms"),
            ("request_timeout_ms = 0\n", "request_timeout_ms"),
            ("max_frame_age_ms = 0.0\n", "max_frame_age_ms"),
            ("max_frame_age_ms = -5.0\n", "max_frame_age_ms"),
            ("max_frame_age_ms = nan\n", "max_frame_age_ms"),
            ("max_frame_age_ms = 1e9\n", "max_frame_age_ms"),
            ("keepalive_ms = 0\n", "keepalive_ms"),
            ("[scheduler]\nmax_wait_ms = 1e20\n", "max_wait_ms"),
            (
                "[http_limits]\nheader_timeout_ms = 0\n",
                "http_limits.header_timeout_ms",
            ),
            (
                "[http_limits]\nbody_timeout_ms = 99999999999\n",
                "http_limits.body_timeout_ms",
            ),
            ("[grpc_limits]\ntimeout_ms = 0\n", "grpc_limits.timeout_ms"),
            (
                "[grpc_limits]\nkeepalive_interval_ms = 1\n",
                "grpc_limits.keepalive_interval_ms",
            ),
            (
                "[grpc_limits]\nkeepalive_timeout_ms = 99999999999\n",
                "grpc_limits.keepalive_timeout_ms",
            ),
            (
                "[grpc_limits]\nfirst_message_timeout_ms = 0\n",
                "grpc_limits.first_message_timeout_ms",
            ),
            (
                "[http_limits]\nmax_connections = 0\n",
                "http_limits.max_connections",
            ),
            (
                "[grpc_limits]\nmax_concurrent_streams = 0\n",
                "grpc_limits.max_concurrent_streams",
            ),
            (
                "[sessions]\nmax_subscribers = 0\n",
                "sessions.max_subscribers",
            ),
            (
                "[sessions]\nmax_gaze_per_request = 0\n",
                "sessions.max_gaze_per_request",
            ),
            ("max_image_pixels = 0\n", "max_image_pixels"),
            (
                "[detector.remote]\nurl = \"oip://h:1\"\nmodel_name = \"m\"\ntimeout_ms = 0\n",
                "detector.remote.timeout_ms",
            ),
            (
                "[detector.remote]\nurl = \"http://h:1\"\nmodel_name = \"m\"\n",
                "detector.remote.url",
            ),
            (
                "[detector.remote]\nurl = \"oip://h:1\"\nmodel_name = \"\"\n",
                "detector.remote.model_name",
            ),
            ("replica = \"A-1\"\n", "replica"),
        ] {
            std::fs::write(&p, toml).unwrap();
            let e = ServerConfig::load(&p).expect_err(toml).to_string();
            assert!(e.contains(key), "{toml:?}: {e}");
        }
        // Every count too: `serve --queue 100000000000` used to abort allocating 7.2 TB.
        for (toml, key) in [
            (
                "[scheduler]\nqueue_capacity = 100000000000\n",
                "scheduler.queue_capacity",
            ),
            (
                "[scheduler]\nqueue_capacity = 0\n",
                "scheduler.queue_capacity",
            ),
            ("[scheduler]\nmax_batch = 257\n", "scheduler.max_batch"),
            ("[detector]\nmax_det = 100000000000\n", "detector.max_det"),
            (
                "[detector]\nintra_threads = 100000\n",
                "detector.intra_threads",
            ),
            ("[detector]\ninstances = 100000\n", "detector.instances"),
            ("warmup_runs = 100000000000\n", "warmup_runs"),
            ("max_body_bytes = 100000000000\n", "max_body_bytes"),
            ("max_body_bytes = 10\n", "max_body_bytes"),
            (
                "[sessions]\nmax_sessions = 100000000000\n",
                "sessions.max_sessions",
            ),
            (
                "[sessions]\nmax_clock_jump_s = 0.0\n",
                "sessions.max_clock_jump_s",
            ),
            (
                "[sessions]\nmax_clock_jump_s = inf\n",
                "sessions.max_clock_jump_s",
            ),
            (
                "[http_limits]\nmax_connections = 100000000000\n",
                "http_limits.max_connections",
            ),
            ("[gate]\nn_on = 100000000\n", "n_on"),
        ] {
            std::fs::write(&p, toml).unwrap();
            let e = ServerConfig::load(&p).expect_err(toml).to_string();
            assert!(e.contains(key), "{toml:?}: {e}");
        }
        // The defaults and the edges of the ranges load.
        std::fs::write(&p, "drain_timeout_s = 0.0\n[sessions]\nidle_s = 604800.0\n").unwrap();
        ServerConfig::load(&p).unwrap();
        std::fs::write(&p, "max_frame_age_ms = 250.0\n").unwrap();
        assert_eq!(
            ServerConfig::load(&p).unwrap().max_frame_age_ms,
            Some(250.0)
        );
        let remote = "replica = \"b2\"\n[detector.remote]\nurl = \"oip://triton:8001\"\nmodel_name = \"gazegate\"\n";
        std::fs::write(&p, remote).unwrap();
        let c = ServerConfig::load(&p).unwrap();
        let r = c.detector.remote.unwrap();
        assert_eq!((r.authority(), r.timeout_ms), (Ok("triton:8001"), 1000));
        assert_eq!(c.replica.as_deref(), Some("b2"));
        ServerConfig::default().validate().unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_config_or_token_file_linked_to_a_device_is_refused_naming_it() {
        let dir = tempfile_dir("device");
        let p = dir.join("serve.toml");
        let _ = std::fs::remove_file(&p);
        std::os::unix::fs::symlink("/dev/zero", &p).unwrap();
        let e = ServerConfig::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("serve.toml") && e.contains("not a regular file"),
            "{e}"
        );
        let e = Token::from_file(&p).unwrap_err().to_string();
        assert!(
            e.contains("serve.toml") && e.contains("not a regular file"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn tempfile_dir(name: &str) -> std::path::PathBuf {
        let dir =
            std::env::temp_dir().join(format!("gazegate-config-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_non_loopback_address_needs_a_token_or_insecure() {
        let open = ServerConfig {
            http: "0.0.0.0:8080".parse().unwrap(),
            ..Default::default()
        };
        let e = open.validate().unwrap_err().to_string();
        assert!(
            e.contains("http") && e.contains("0.0.0.0:8080") && e.contains("--insecure"),
            "{e}"
        );
        let grpc = ServerConfig {
            grpc: "192.0.2.1:50051".parse().unwrap(),
            ..Default::default()
        };
        assert!(grpc.validate().unwrap_err().to_string().contains("grpc"));
        ServerConfig {
            token: Some(Token::new("0123456789abcdef").unwrap()),
            ..open.clone()
        }
        .validate()
        .unwrap();
        ServerConfig {
            insecure: true,
            ..open
        }
        .validate()
        .unwrap();
        ServerConfig::default().validate().unwrap();
    }
}
