//! A client's wait for the gate service: `gazegate serve ... &` followed at once by a client
//! must not fail with "connection refused" while the model loads. The wait is bounded, says once
//! what it waits for, and names the likely mistake when something other than the service's
//! gRPC side answers (its HTTP port, above all).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

/// How long one probe may take.
const PROBE: Duration = Duration::from_secs(2);
/// Between probes.
const PAUSE: Duration = Duration::from_millis(200);

/// Wait at most `limit` until the gate service's gRPC side at `url` reports SERVING (gRPC
/// health of `gazegate.v1.GazeGate`, which the service sets once its model is warmed up).
/// `say` hears one line when the first probe does not find it ready.
pub(crate) fn wait_for_gate(
    url: &str,
    ca_pem: Option<&[u8]>,
    limit: Duration,
    say: &dyn Fn(&str),
) -> anyhow::Result<()> {
    let addr = socket_addr(url)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the wait's runtime")?;
    let started = Instant::now();
    let mut told = false;
    loop {
        let status = rt.block_on(probe(url, ca_pem));
        match status {
            Ok(ServingStatus::Serving) => return Ok(()),
            Err(Probe::Transport) if TcpStream::connect_timeout(&addr, PROBE).is_ok() => {
                if let Some(answer) = http1_answer(addr) {
                    bail!(
                        "{url} answers HTTP/1.1 (`{answer}`), not gRPC: that looks like the service's HTTP port; `gazegate serve` prints both addresses (`http://...` first, then `grpc://...`, 127.0.0.1:50051 by default), give the grpc one (as http://HOST:PORT)"
                    );
                }
            }
            _ => {}
        }
        if started.elapsed() >= limit {
            bail!(
                "no gate service became ready at {url} within {:.0} s: is `gazegate serve --model MODEL.onnx` running, and is this its grpc:// address (127.0.0.1:50051 by default)? (--wait-s sets the wait)",
                limit.as_secs_f64()
            );
        }
        if !told {
            say(&format!(
                "waiting up to {:.0} s for the gate service at {url} (gRPC health SERVING once its model is loaded; start it with `gazegate serve --model MODEL.onnx`) ...",
                limit.as_secs_f64()
            ));
            told = true;
        }
        std::thread::sleep(PAUSE);
    }
}

/// Why a probe found no SERVING service.
enum Probe {
    /// Nothing speaking HTTP/2 there (refused, reset, or another protocol).
    Transport,
    /// A gRPC server that does not (yet) report the service.
    NotYet,
}

async fn probe(url: &str, ca_pem: Option<&[u8]>) -> Result<ServingStatus, Probe> {
    let endpoint = gazegate_api::connect::endpoint(url, ca_pem)
        .map_err(|_| Probe::Transport)?
        .connect_timeout(PROBE)
        .timeout(PROBE);
    let channel = endpoint.connect().await.map_err(|_| Probe::Transport)?;
    let request = HealthCheckRequest {
        service: gazegate_api::SERVICE_NAME.to_string(),
    };
    match HealthClient::new(channel).check(request).await {
        Ok(r) => Ok(r.into_inner().status()),
        Err(s) if s.code() == tonic::Code::Unavailable || s.code() == tonic::Code::Unknown => {
            Err(Probe::Transport)
        }
        Err(_) => Err(Probe::NotYet),
    }
}

/// The status line of an HTTP/1.1 answer at `addr`, if it gives one.
fn http1_answer(addr: SocketAddr) -> Option<String> {
    let mut stream = TcpStream::connect_timeout(&addr, PROBE).ok()?;
    stream.set_read_timeout(Some(PROBE)).ok()?;
    stream.set_write_timeout(Some(PROBE)).ok()?;
    let request = format!("GET / HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).ok()?;
    let mut head = [0u8; 64];
    let n = stream.read(&mut head).ok()?;
    let text = String::from_utf8_lossy(&head[..n]);
    let line = text.lines().next()?.trim().to_string();
    line.starts_with("HTTP/1.").then_some(line)
}

/// The socket address of an `http://HOST:PORT` URL.
fn socket_addr(url: &str) -> anyhow::Result<SocketAddr> {
    let rest = url
        .strip_prefix("http://")
        .or_else(|| url.strip_prefix("https://"))
        .with_context(|| format!("--server {url}: give http://HOST:PORT"))?;
    let authority = rest.split('/').next().unwrap_or(rest);
    authority
        .to_socket_addrs()
        .with_context(|| format!("--server {url}: `{authority}` is not HOST:PORT"))?
        .next()
        .with_context(|| format!("--server {url}: `{authority}` resolves to no address"))
}
