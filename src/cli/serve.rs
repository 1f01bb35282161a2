//! `gazegate serve`: the gaze-gate service (HTTP + WebSocket + gRPC) over an ONNX model, run in
//! process or on an Open Inference Protocol server (`--detector oip://HOST:PORT`).
//!
//! Configuration: defaults, then `--config serve.toml`, then environment / flags (a flag wins
//! over its `GAZEGATE_*` variable, both win over the file).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use gazegate_server::{RemoteModel, Server, ServerConfig, TlsFiles, Token, detector_instances};

/// Arguments of `gazegate serve`.
#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// The ONNX detection model (`gazegate export`, or an Ultralytics export). With --detector,
    /// the same export the inference server runs: its metadata (input size, class names) is
    /// checked against the server's.
    #[arg(long, env = "GAZEGATE_MODEL")]
    pub model: PathBuf,
    /// Run the model on an Open Inference Protocol server (Triton, KServe, MLServer) at
    /// `oip://HOST:PORT` instead of in process (needs --model-name).
    #[arg(
        long,
        env = "GAZEGATE_DETECTOR",
        value_name = "oip://HOST:PORT",
        requires = "model_name"
    )]
    pub detector: Option<String>,
    /// The model's name on the --detector server.
    #[arg(long, requires = "detector")]
    pub model_name: Option<String>,
    /// The model's version on the --detector server (default: the server's choice).
    #[arg(long, requires = "detector")]
    pub model_version: Option<String>,
    /// Longest wait for one --detector call, ms (default 1000; a late answer is a 504).
    #[arg(long, requires = "detector")]
    pub detector_timeout_ms: Option<u64>,
    /// A TOML configuration file (docs/service.md: "Scheduling and limits").
    #[arg(long, env = "GAZEGATE_CONFIG")]
    pub config: Option<PathBuf>,
    /// HTTP / WebSocket address (default 127.0.0.1:8080; port 0 picks a free port).
    #[arg(long, env = "GAZEGATE_HTTP")]
    pub http: Option<SocketAddr>,
    /// gRPC address (default 127.0.0.1:50051).
    #[arg(long, env = "GAZEGATE_GRPC")]
    pub grpc: Option<SocketAddr>,
    /// Detector confidence threshold (default 0.25).
    #[arg(long, env = "GAZEGATE_CONF")]
    pub conf: Option<f32>,
    /// Detections per image at most (default 300).
    #[arg(long)]
    pub max_det: Option<usize>,
    /// Frames per detector run at most (default 1, no batching: best on CPU instances; try 8 on
    /// a GPU or with --instances 1).
    #[arg(long, env = "GAZEGATE_MAX_BATCH")]
    pub max_batch: Option<usize>,
    /// How long a lone instance's batch waits for more frames, ms (default 2).
    #[arg(long)]
    pub max_wait_ms: Option<f64>,
    /// Inference queue capacity (default 32).
    #[arg(long)]
    pub queue: Option<usize>,
    /// Live sessions at most (default 64).
    #[arg(long)]
    pub max_sessions: Option<usize>,
    /// Idle seconds before a session expires (default 120).
    #[arg(long)]
    pub session_idle_s: Option<f64>,
    /// Drop a frame that would start inference older than this, ms since its capture on the
    /// glasses' clock (default none; for live glasses, below the controller's gate_max_age_s).
    #[arg(long, env = "GAZEGATE_MAX_FRAME_AGE_MS")]
    pub max_frame_age_ms: Option<f64>,
    /// Model instances, each an ONNX Runtime session on its own thread (default 2).
    #[arg(long, env = "GAZEGATE_INSTANCES")]
    pub instances: Option<usize>,
    /// ONNX Runtime intra-op threads per instance (default 1).
    #[arg(long)]
    pub threads: Option<usize>,
    /// A file holding the bearer token clients must send (`Authorization: Bearer TOKEN`); the
    /// token may also come in GAZEGATE_TOKEN. Without one, anyone who can reach the ports can
    /// use every session.
    #[arg(long, env = "GAZEGATE_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// This replica's name behind a load balancer: session ids start with `NAME-`, so the
    /// balancer can route each session to the replica that holds it (docs/deploy.md).
    #[arg(long, env = "GAZEGATE_REPLICA", value_name = "NAME")]
    pub replica: Option<String>,
    /// Serve a non-loopback address without a token (refused otherwise).
    #[arg(long)]
    pub insecure: bool,
    /// Serve TLS on both ports with this PEM certificate chain (with --tls-key).
    #[arg(long, requires = "tls_key", value_name = "FILE")]
    pub tls_cert: Option<PathBuf>,
    /// The PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert", value_name = "FILE")]
    pub tls_key: Option<PathBuf>,
}

impl ServeArgs {
    /// The configuration these arguments describe.
    pub fn config(&self) -> anyhow::Result<ServerConfig> {
        let mut c = match &self.config {
            Some(p) => ServerConfig::load(p)?,
            None => ServerConfig::default(),
        };
        if let Some(a) = self.http {
            c.http = a;
        }
        if let Some(a) = self.grpc {
            c.grpc = a;
        }
        if let Some(v) = self.conf {
            c.detector.conf = v;
        }
        if let Some(v) = self.max_det {
            c.detector.max_det = v;
        }
        if let Some(v) = self.instances {
            c.detector.instances = v;
        }
        if let Some(v) = self.threads {
            c.detector.intra_threads = v;
        }
        if let Some(v) = self.max_batch {
            c.scheduler.max_batch = v;
        }
        if let Some(v) = self.max_wait_ms {
            c.scheduler.max_wait_ms = v;
        }
        if let Some(v) = self.queue {
            c.scheduler.queue_capacity = v;
        }
        if let Some(v) = self.max_sessions {
            c.sessions.max_sessions = v;
        }
        if let Some(v) = self.session_idle_s {
            c.sessions.idle_s = v;
        }
        if let Some(v) = self.max_frame_age_ms {
            c.max_frame_age_ms = Some(v);
        }
        if let Some(r) = &self.replica {
            c.replica = Some(r.clone());
        }
        if let (Some(url), Some(name)) = (&self.detector, &self.model_name) {
            let file_timeout = c.detector.remote.as_ref().map(|r| r.timeout_ms);
            c.detector.remote = Some(RemoteModel {
                url: url.clone(),
                model_name: name.clone(),
                model_version: self.model_version.clone().unwrap_or_default(),
                timeout_ms: self
                    .detector_timeout_ms
                    .or(file_timeout)
                    .unwrap_or(RemoteModel::DEFAULT_TIMEOUT_MS),
            });
        }
        c.token = token_from(self.token_file.as_deref())?;
        c.insecure = self.insecure;
        if let (Some(cert), Some(key)) = (&self.tls_cert, &self.tls_key) {
            let handshake = c.tls.as_ref().map(|t| t.handshake_timeout_ms);
            let mut tls = TlsFiles::new(cert, key);
            tls.handshake_timeout_ms = handshake.unwrap_or(tls.handshake_timeout_ms);
            c.tls = Some(tls);
        }
        c.validate()?;
        Ok(c)
    }
}

/// Ctrl-C or SIGTERM. The handlers are installed when this is called (before "ready" is
/// printed), so a signal sent right after cannot be missed.
fn shutdown_signal() -> impl std::future::Future<Output = ()> {
    #[cfg(unix)]
    let term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
    let ctrl_c = tokio::signal::ctrl_c();
    async move {
        #[cfg(unix)]
        {
            let mut term = term;
            let sigterm = async {
                match term.as_mut() {
                    Some(t) => {
                        t.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            };
            tokio::select! {
                _ = ctrl_c => {}
                _ = sigterm => {}
            }
        }
        #[cfg(not(unix))]
        let _ = ctrl_c.await;
    }
}

/// Run the service until Ctrl-C / SIGTERM, then drain.
pub fn run(args: ServeArgs) -> anyhow::Result<ExitCode> {
    let config = args.config()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the runtime")?;
    let (http, grpc) = if config.tls.is_some() {
        ("https", "grpcs")
    } else {
        ("http", "grpc")
    };
    rt.block_on(async move {
        let instances = detector_instances(&args.model, &config.detector)
            .await
            .with_context(|| format!("loading {}", args.model.display()))?;
        let mut server = Server::start(config, instances).await?;
        let m = server.core().model().clone();
        println!(
            "gazegate serve: model {} (input {}x{}, {} classes) {http}://{} {grpc}://{}",
            m.name,
            m.input_size.0,
            m.input_size.1,
            m.names.len(),
            server.http_addr(),
            server.grpc_addr()
        );
        let stop = shutdown_signal();
        server.ready().await?;
        println!("ready");
        stop.await;
        eprintln!("shutting down: draining in-flight requests");
        server.shutdown().await;
        anyhow::Ok(())
    })?;
    Ok(ExitCode::SUCCESS)
}

/// The bearer token from `--token-file FILE`, else from `GAZEGATE_TOKEN`, else none: what
/// `serve` wants and what its clients (`control`, `replay`) send.
pub(crate) fn token_from(file: Option<&std::path::Path>) -> anyhow::Result<Option<Token>> {
    Ok(match (file, std::env::var("GAZEGATE_TOKEN")) {
        (Some(path), _) => Some(Token::from_file(path)?),
        (None, Ok(text)) => Some(Token::new(&text).context("GAZEGATE_TOKEN")?),
        (None, Err(_)) => None,
    })
}

/// The CA certificates (PEM) in `file`, for a client of a TLS service, or none.
pub(crate) fn tls_ca(file: Option<&std::path::Path>) -> anyhow::Result<Option<Vec<u8>>> {
    file.map(|path| {
        gazegate_report::bounded::read(path, gazegate_report::bounded::FileBound::SMALL)
            .with_context(|| format!("--tls-ca {}", path.display()))
    })
    .transpose()
}
