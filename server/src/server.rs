//! Running the service: bind HTTP and gRPC (loopback by default), warm the model, expire idle
//! sessions, and shut down gracefully (stop accepting, let in-flight requests finish within
//! `drain_timeout_s`, then drain the inference queue).

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use gazegate_api::v1::gaze_gate_server::GazeGateServer;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::config::ServerConfig;
use crate::core::Core;
use crate::error::{Error, Result};
use crate::grpc::GrpcService;
use crate::stop::stopped;
use gazegate_infer::Detect;

/// A running server.
#[derive(Debug)]
pub struct Server {
    core: Arc<Core>,
    http_addr: SocketAddr,
    grpc_addr: SocketAddr,
    stop: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
    warmup: JoinHandle<Result<()>>,
}

async fn bind(addr: SocketAddr, what: &str) -> Result<TcpListener> {
    TcpListener::bind(addr).await.map_err(|source| Error::Io {
        what: format!("binding the {what} address {addr}"),
        source,
    })
}

/// Keep the gRPC health status in step with readiness: SERVING once warmed while some model
/// instance lives (and a remote detector's server is ready), NOT_SERVING otherwise (the count itself is in `/readyz` and `/metrics`).
async fn report_health(
    core: Arc<Core>,
    health: tonic_health::server::HealthReporter,
    stop: watch::Receiver<bool>,
) {
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut serving = false;
    let halt = stopped(stop);
    tokio::pin!(halt);
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = &mut halt => break,
        }
        let now = core.is_ready()
            && core.scheduler.instances() > 0
            && core.scheduler.remote_ready().is_ok();
        if now != serving {
            serving = now;
            if now {
                health.set_serving::<GazeGateServer<GrpcService>>().await;
            } else {
                health
                    .set_not_serving::<GazeGateServer<GrpcService>>()
                    .await;
            }
        }
    }
}

impl Server {
    /// Bind both listeners and start serving; the model warms up in the background
    /// (`/readyz` and the gRPC health status turn ready when it is done). `instances` are the
    /// model's copies (see [`onnx_instances`](crate::onnx_instances)).
    pub async fn start(config: ServerConfig, instances: Vec<Box<dyn Detect>>) -> Result<Self> {
        crate::limits::ensure_descriptors(
            config.http_limits.max_connections,
            config.grpc_limits.max_connections,
        )?;
        let http = bind(config.http, "HTTP").await?;
        let grpc = bind(config.grpc, "gRPC").await?;
        let http_addr = http.local_addr().map_err(|source| Error::Io {
            what: "reading the HTTP address".into(),
            source,
        })?;
        let grpc_addr = grpc.local_addr().map_err(|source| Error::Io {
            what: "reading the gRPC address".into(),
            source,
        })?;
        let max_message = config.max_body_bytes + (64 << 10);
        let tls = config.tls.as_ref().map(|t| t.acceptors()).transpose()?;
        let core = Core::new(config, instances)?;
        let (stop, stop_rx) = watch::channel(false);
        let mut tasks = vec![];

        let routers = (
            crate::http::router(Arc::clone(&core)),
            crate::http::probe_router(Arc::clone(&core)),
        );
        tasks.push(tokio::spawn(crate::listen::serve_http(
            http,
            routers,
            core.config.http_limits.clone(),
            tls.as_ref().map(|t| t.http.clone()),
            stop_rx.clone(),
        )));

        let (health, health_service) = tonic_health::server::health_reporter();
        health
            .set_not_serving::<GazeGateServer<GrpcService>>()
            .await;
        // Reflection in both versions: grpcurl and tonic ask for v1; grpcio's Python client,
        // Postman, Evans and older grpcurl builds ask for v1alpha.
        let reflection = || {
            // Each lists both reflection services, as both are served.
            tonic_reflection::server::Builder::configure()
                .include_reflection_service(false)
                .register_encoded_file_descriptor_set(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(
                    tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET,
                )
                .register_encoded_file_descriptor_set(gazegate_api::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        };
        let reflection_err = |e: tonic_reflection::server::Error| Error::Config {
            name: "grpc reflection",
            message: e.to_string(),
        };
        let reflection_v1 = reflection().build_v1().map_err(reflection_err)?;
        let reflection_v1alpha = reflection().build_v1alpha().map_err(reflection_err)?;
        let service = GazeGateServer::new(GrpcService::new(Arc::clone(&core)))
            .max_decoding_message_size(max_message)
            .max_encoding_message_size(max_message);
        let service = tonic::service::interceptor::InterceptedService::new(
            service,
            crate::auth::GrpcAuth::new(core.config.token.clone()),
        );
        let rx = stop_rx.clone();
        let limits = core.config.grpc_limits.clone();
        let grpc_tls = tls.map(|t| t.grpc);
        let ms = Duration::from_millis;
        tasks.push(tokio::spawn(async move {
            let _ = tonic::transport::Server::builder()
                .timeout(ms(limits.timeout_ms))
                .concurrency_limit_per_connection(limits.concurrency_per_connection)
                .max_concurrent_streams(limits.max_concurrent_streams)
                .http2_keepalive_interval(Some(ms(limits.keepalive_interval_ms)))
                .http2_keepalive_timeout(Some(ms(limits.keepalive_timeout_ms)))
                .layer(crate::evict::CountCalls)
                .add_service(health_service)
                .add_service(reflection_v1)
                .add_service(reflection_v1alpha)
                .add_service(service)
                .serve_with_incoming_shutdown(
                    crate::listen::capped(grpc, &limits, grpc_tls),
                    stopped(rx),
                )
                .await;
        }));

        // Expire idle sessions a few times per idle period.
        let reaper_core = Arc::clone(&core);
        let every = Duration::from_secs_f64((core.config.sessions.idle_s / 4.0).clamp(0.05, 5.0));
        let rx = stop_rx.clone();
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            let stop = stopped(rx);
            tokio::pin!(stop);
            loop {
                tokio::select! {
                    _ = tick.tick() => { reaper_core.expire_sessions(); }
                    _ = &mut stop => break,
                }
            }
        }));

        let warm_core = Arc::clone(&core);
        tasks.push(tokio::spawn(report_health(
            Arc::clone(&core),
            health.clone(),
            stop_rx.clone(),
        )));
        let warmup = tokio::spawn(async move {
            warm_core.warm_up().await?;
            // At once, so that health says SERVING when `ready` returns.
            health.set_serving::<GazeGateServer<GrpcService>>().await;
            Ok(())
        });
        Ok(Self {
            core,
            http_addr,
            grpc_addr,
            stop,
            tasks,
            warmup,
        })
    }

    /// The bound HTTP address.
    pub fn http_addr(&self) -> SocketAddr {
        self.http_addr
    }

    /// The bound gRPC address.
    pub fn grpc_addr(&self) -> SocketAddr {
        self.grpc_addr
    }

    /// The shared state.
    pub fn core(&self) -> &Arc<Core> {
        &self.core
    }

    /// Wait until the model is warmed (`/readyz` answers 200).
    pub async fn ready(&mut self) -> Result<()> {
        if self.core.is_ready() {
            return Ok(());
        }
        (&mut self.warmup)
            .await
            .map_err(|e| Error::Detector(format!("warm-up task: {e}")))?
    }

    /// Graceful shutdown: stop accepting, give in-flight requests and streams up to
    /// `drain_timeout_s`, end every session, drain the inference queue.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let drain = Duration::from_secs_f64(self.core.config.drain_timeout_s);
        // Subscriptions would keep their connections open: ending the sessions ends them.
        let deadline = tokio::time::Instant::now() + drain;
        let tasks = self.tasks;
        let core = Arc::clone(&self.core);
        let joined = tokio::spawn(async move {
            for t in tasks {
                let _ = t.await;
            }
        });
        tokio::pin!(joined);
        if tokio::time::timeout_at(deadline, &mut joined)
            .await
            .is_err()
        {
            core.sessions.clear();
            let _ = tokio::time::timeout(Duration::from_secs(1), &mut joined).await;
        }
        self.warmup.abort();
        core.sessions.clear();
        let _ = tokio::task::spawn_blocking(move || core.scheduler.shutdown()).await;
    }
}
