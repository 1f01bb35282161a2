//! Connection and request limits of the HTTP and gRPC listeners (issue 19: slow clients, idle
//! streams and connection floods must not starve the service), and the range checks every
//! duration in the configuration passes at load.

use std::ops::RangeInclusive;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Limits of the HTTP / WebSocket listener (`[http_limits]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpLimits {
    /// Open connections at most; further clients wait in the listen backlog. Default 512.
    pub max_connections: usize,
    /// Time a client has to send a request's headers, ms, from the connection's start or the
    /// previous answer (so it also closes idle keep-alive connections). Default 10000.
    pub header_timeout_ms: u64,
    /// Time a client has to send a request's whole body, ms (else 408). Default 10000.
    pub body_timeout_ms: u64,
}

impl Default for HttpLimits {
    fn default() -> Self {
        Self {
            max_connections: 512,
            header_timeout_ms: 10_000,
            body_timeout_ms: 10_000,
        }
    }
}

impl HttpLimits {
    /// The header read timeout.
    pub fn header_timeout(&self) -> Duration {
        Duration::from_millis(self.header_timeout_ms)
    }

    /// The body read timeout.
    pub fn body_timeout(&self) -> Duration {
        Duration::from_millis(self.body_timeout_ms)
    }

    fn validate(&self) -> Result<()> {
        count_in(
            "http_limits.max_connections",
            self.max_connections,
            1..=65_536,
        )?;
        millis_in(
            "http_limits.header_timeout_ms",
            self.header_timeout_ms,
            1..=600_000,
        )?;
        millis_in(
            "http_limits.body_timeout_ms",
            self.body_timeout_ms,
            1..=600_000,
        )
    }
}

/// Limits of the gRPC listener (`[grpc_limits]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GrpcLimits {
    /// Open connections at most. Default 256.
    pub max_connections: usize,
    /// Longest time a call may take to answer (for a stream: to start answering), ms. A
    /// client's shorter `grpc-timeout` wins. Default 30000.
    pub timeout_ms: u64,
    /// Calls in flight per connection at most. Default 64.
    pub concurrency_per_connection: usize,
    /// HTTP/2 streams open per connection at most. Default 64.
    pub max_concurrent_streams: u32,
    /// HTTP/2 keep-alive ping period, ms: a dead peer is found and its streams end. Default 20000.
    pub keepalive_interval_ms: u64,
    /// How long an unanswered keep-alive ping waits before the connection is closed, ms.
    /// Default 10000.
    pub keepalive_timeout_ms: u64,
    /// How long `StreamFrames` waits for its first message (the session id), ms. Default 5000.
    pub first_message_timeout_ms: u64,
    /// How long a new connection has to send the HTTP/2 preface (after TLS, if any), ms; a
    /// silent one is closed and its place freed. Default 10000.
    pub handshake_timeout_ms: u64,
    /// How long a connection must have had no call in flight before a newcomer to a full
    /// `max_connections` may evict it, ms (a connection still without its preface goes first;
    /// one with a call or stream open never). Default 2000.
    pub evict_idle_after_ms: u64,
}

impl Default for GrpcLimits {
    fn default() -> Self {
        Self {
            max_connections: 256,
            timeout_ms: 30_000,
            concurrency_per_connection: 64,
            max_concurrent_streams: 64,
            keepalive_interval_ms: 20_000,
            keepalive_timeout_ms: 10_000,
            first_message_timeout_ms: 5_000,
            handshake_timeout_ms: 10_000,
            evict_idle_after_ms: 2_000,
        }
    }
}

impl GrpcLimits {
    fn validate(&self) -> Result<()> {
        count_in(
            "grpc_limits.max_connections",
            self.max_connections,
            1..=65_536,
        )?;
        millis_in("grpc_limits.timeout_ms", self.timeout_ms, 1..=3_600_000)?;
        count_in(
            "grpc_limits.concurrency_per_connection",
            self.concurrency_per_connection,
            1..=10_000,
        )?;
        count_in(
            "grpc_limits.max_concurrent_streams",
            self.max_concurrent_streams as usize,
            1..=10_000,
        )?;
        millis_in(
            "grpc_limits.keepalive_interval_ms",
            self.keepalive_interval_ms,
            10..=3_600_000,
        )?;
        millis_in(
            "grpc_limits.keepalive_timeout_ms",
            self.keepalive_timeout_ms,
            10..=600_000,
        )?;
        millis_in(
            "grpc_limits.first_message_timeout_ms",
            self.first_message_timeout_ms,
            1..=600_000,
        )?;
        millis_in(
            "grpc_limits.handshake_timeout_ms",
            self.handshake_timeout_ms,
            1..=600_000,
        )?;
        millis_in(
            "grpc_limits.evict_idle_after_ms",
            self.evict_idle_after_ms,
            0..=3_600_000,
        )
    }
}

/// File descriptors kept beyond both listeners' connection caps: the listening sockets, the
/// model, configuration and log files, the runtime's own. Probes then never meet a full
/// descriptor table, only (at worst) a full connection cap.
pub(crate) const FD_RESERVE: u64 = 64;

/// Make room for `http` + `grpc` connections and [`FD_RESERVE`] under the process's descriptor
/// limit: raise its soft limit up to the hard one if need be, else refuse naming the numbers (600
/// WebSockets at a 1,024 limit used every descriptor, and `/healthz` timed out).
pub(crate) fn ensure_descriptors(http: usize, grpc: usize) -> Result<()> {
    let need = (http + grpc) as u64 + FD_RESERVE;
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct it is given, which lives here.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 || lim.rlim_cur >= need {
        return Ok(());
    }
    if lim.rlim_max >= need {
        let raised = libc::rlimit {
            rlim_cur: need,
            rlim_max: lim.rlim_max,
        };
        // SAFETY: setrlimit reads the struct it is given, which lives here.
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } == 0 {
            return Ok(());
        }
    }
    Err(Error::Config {
        name: "http_limits.max_connections",
        message: format!(
            "{http} HTTP and {grpc} gRPC connections and {FD_RESERVE} descriptors in reserve need {need} file descriptors, but this process may open {} (hard limit {}): lower http_limits.max_connections / grpc_limits.max_connections or raise `ulimit -n`",
            lim.rlim_cur, lim.rlim_max
        ),
    })
}

/// Check both listeners' limits.
pub(crate) fn validate(http: &HttpLimits, grpc: &GrpcLimits) -> Result<()> {
    http.validate()?;
    grpc.validate()
}

/// A count key must lie in `range`.
pub(crate) fn count_in(
    name: &'static str,
    value: usize,
    range: RangeInclusive<usize>,
) -> Result<()> {
    if range.contains(&value) {
        return Ok(());
    }
    Err(Error::Config {
        name,
        message: format!("{value}: must be {}..={}", range.start(), range.end()),
    })
}

/// A duration in milliseconds must lie in `range`.
pub(crate) fn millis_in(name: &'static str, value: u64, range: RangeInclusive<u64>) -> Result<()> {
    if range.contains(&value) {
        return Ok(());
    }
    Err(Error::Config {
        name,
        message: format!("{value} ms: must be {}..={} ms", range.start(), range.end()),
    })
}

/// A duration in seconds must be finite and lie in `range`: `Duration::from_secs_f64` panics on
/// NaN, negative and huge values, so an unchecked `1e20` would pass the load and panic later.
pub(crate) fn seconds_in(name: &'static str, value: f64, range: RangeInclusive<f64>) -> Result<()> {
    if value.is_finite() && range.contains(&value) {
        return Ok(());
    }
    Err(Error::Config {
        name,
        message: format!(
            "{value} s: must be a duration in [{}, {}] s",
            range.start(),
            range.end()
        ),
    })
}
