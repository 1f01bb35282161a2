//! Which gRPC connection gives up its place when a newcomer finds `grpc_limits.max_connections`
//! full (issue 37, item 1). hyper's HTTP/2 keep-alive starts only after the handshake, so a
//! socket that never sends the preface would hold its place for ever (260 of them shut gRPC
//! out), and one that finishes the handshake and then only answers pings would too. So:
//! - a connection has `grpc_limits.handshake_timeout_ms` to send its preface;
//! - a newcomer to a full cap evicts the oldest connection still waiting for its preface, else
//!   the one idle longest (no call in flight for at least `grpc_limits.evict_idle_after_ms`);
//!   a connection with a call or stream open is never evicted.
//!
//! An evicted connection's next read fails, so hyper closes it.

use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use futures_util::task::AtomicWaker;

/// `PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n`: what an HTTP/2 client sends first.
const PREFACE_BYTES: usize = 24;

/// One connection's place, as the eviction sees it.
#[derive(Debug)]
pub(crate) struct Place {
    evicted: AtomicBool,
    waker: AtomicWaker,
    /// Still waiting for its preface.
    waiting: AtomicBool,
    /// Calls (and streams) in flight.
    calls: AtomicUsize,
    /// When its last call ended (or its preface came), ms after [`Places::epoch`].
    idle_since_ms: AtomicU64,
    epoch: Instant,
}

impl Place {
    fn now_ms(&self) -> u64 {
        self.epoch.elapsed().as_millis() as u64
    }

    /// A call starts; the guard ends it.
    pub(crate) fn call(self: &Arc<Self>) -> CallGuard {
        self.calls.fetch_add(1, Ordering::AcqRel);
        CallGuard(Arc::clone(self))
    }
}

/// A call in flight on its connection, until dropped (with the answer's body, for a stream).
#[derive(Debug)]
pub(crate) struct CallGuard(Arc<Place>);

impl Drop for CallGuard {
    fn drop(&mut self) {
        self.0
            .idle_since_ms
            .store(self.0.now_ms(), Ordering::Release);
        self.0.calls.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Every open gRPC connection's place, oldest first.
#[derive(Debug)]
pub(crate) struct Places {
    epoch: Instant,
    list: Mutex<Vec<Weak<Place>>>,
}

impl Default for Places {
    fn default() -> Self {
        Self {
            epoch: Instant::now(),
            list: Mutex::default(),
        }
    }
}

impl Places {
    /// A new connection's place; it waits at most `timeout` for its preface.
    pub(crate) fn enter(&self, timeout: Duration) -> (Arc<Place>, Preface) {
        let place = Arc::new(Place {
            evicted: AtomicBool::new(false),
            waker: AtomicWaker::new(),
            waiting: AtomicBool::new(true),
            calls: AtomicUsize::new(0),
            idle_since_ms: AtomicU64::new(0),
            epoch: self.epoch,
        });
        let mut list = self.list.lock().unwrap_or_else(|p| p.into_inner());
        // Connections that closed leave dead entries behind: drop them.
        list.retain(|w| w.strong_count() > 0);
        list.push(Arc::downgrade(&place));
        let preface = Preface {
            due: PREFACE_BYTES,
            deadline: Box::pin(tokio::time::sleep(timeout)),
        };
        (place, preface)
    }

    /// Evict one connection to make room (the oldest still waiting for its preface, else the
    /// one idle longest, if at least `min_idle`); none while an evicted one is still closing.
    /// Whether one was evicted.
    pub(crate) fn evict_one(&self, min_idle: Duration) -> bool {
        let list = self.list.lock().unwrap_or_else(|p| p.into_inner());
        let live: Vec<Arc<Place>> = list.iter().filter_map(Weak::upgrade).collect();
        if live.iter().any(|p| p.evicted.load(Ordering::Acquire)) {
            return false;
        }
        let now = self.epoch.elapsed().as_millis() as u64;
        let min_idle = min_idle.as_millis() as u64;
        let waiting = live.iter().find(|p| p.waiting.load(Ordering::Acquire));
        let idle = || {
            live.iter()
                .filter(|p| p.calls.load(Ordering::Acquire) == 0)
                .map(|p| (p, p.idle_since_ms.load(Ordering::Acquire)))
                .filter(|(_, since)| now.saturating_sub(*since) >= min_idle)
                .min_by_key(|(_, since)| *since)
                .map(|(p, _)| p)
        };
        let Some(victim) = waiting.or_else(idle) else {
            return false;
        };
        victim.evicted.store(true, Ordering::Release);
        victim.waker.wake();
        true
    }
}

/// One connection's wait for its preface.
#[derive(Debug)]
pub(crate) struct Preface {
    due: usize,
    deadline: Pin<Box<tokio::time::Sleep>>,
}

/// Before a read: the error that ends the connection, if it was evicted or its time for the
/// preface is up. `preface` is `None` once the preface is in.
pub(crate) fn refused(
    place: &Place,
    preface: Option<&mut Preface>,
    cx: &mut Context<'_>,
) -> Option<io::Error> {
    place.waker.register(cx.waker());
    if place.evicted.load(Ordering::Acquire) {
        return Some(io::Error::new(
            io::ErrorKind::ConnectionAborted,
            "evicted: grpc_limits.max_connections was full and this connection had not sent the HTTP/2 preface or was idle",
        ));
    }
    let late = preface.is_some_and(|p| p.deadline.as_mut().poll(cx).is_ready());
    late.then(|| {
        io::Error::new(
            io::ErrorKind::TimedOut,
            "no HTTP/2 preface within grpc_limits.handshake_timeout_ms",
        )
    })
}

impl Preface {
    /// `n` bytes were read: whether the preface is complete (then `place` counts as idle from
    /// now, no longer as waiting).
    pub(crate) fn read(&mut self, n: usize, place: &Place) -> bool {
        self.due = self.due.saturating_sub(n);
        let done = self.due == 0;
        if done {
            place.idle_since_ms.store(place.now_ms(), Ordering::Release);
            place.waiting.store(false, Ordering::Release);
        }
        done
    }
}

/// The tower layer that counts each connection's calls in flight (a stream's until its
/// answer's body is dropped), from the [`GrpcPeer`] tonic puts in every request.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct CountCalls;

impl<S> tower::Layer<S> for CountCalls {
    type Service = Counted<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Counted(inner)
    }
}

/// A gRPC connection's identity in its requests' extensions (tonic's `ConnectInfo`): its TCP
/// peer and its place.
#[derive(Debug, Clone)]
pub(crate) struct GrpcPeer {
    /// What tonic would have given (`Request::remote_addr` reads it from `TcpConnectInfo`).
    pub(crate) tcp: tonic::transport::server::TcpConnectInfo,
    pub(crate) place: Option<Arc<Place>>,
}

/// [`CountCalls`]'s service.
#[derive(Debug, Clone)]
pub(crate) struct Counted<S>(S);

type BoxFuture<T> = Pin<Box<dyn std::future::Future<Output = T> + Send>>;

impl<S, B> tower::Service<axum::http::Request<B>> for Counted<S>
where
    S: tower::Service<axum::http::Request<B>, Response = axum::http::Response<tonic::body::Body>>
        + Clone
        + Send
        + 'static,
    S::Future: Send,
    B: Send + 'static,
{
    type Response = axum::http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.0.poll_ready(cx)
    }

    fn call(&mut self, mut req: axum::http::Request<B>) -> Self::Future {
        let peer = req.extensions().get::<GrpcPeer>().cloned();
        let guard = peer
            .as_ref()
            .and_then(|p| p.place.as_ref())
            .map(Place::call);
        if let Some(peer) = peer {
            // So that tonic's `Request::remote_addr` still finds the peer.
            req.extensions_mut().insert(peer.tcp);
        }
        // The service that was polled ready answers; its clone takes its place.
        let mut inner = self.0.clone();
        std::mem::swap(&mut self.0, &mut inner);
        Box::pin(async move {
            let answer = inner.call(req).await?;
            Ok(answer.map(|body| {
                use http_body_util::BodyExt;
                // The guard lives as long as the body: a stream stays a call in flight.
                tonic::body::Body::new(body.map_frame(move |f| {
                    let _ = &guard;
                    f
                }))
            }))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_waiting_connection_goes_first_then_the_one_idle_longest_never_a_busy_one() {
        let places = Places::default();
        let (busy, mut p1) = places.enter(Duration::from_secs(60));
        let (idle, mut p2) = places.enter(Duration::from_secs(60));
        assert!(p1.read(PREFACE_BYTES, &busy) && p2.read(PREFACE_BYTES, &idle));
        let (waiting, _p3) = places.enter(Duration::from_secs(60));
        let _call = busy.call();
        // The newest, but still without its preface.
        assert!(places.evict_one(Duration::ZERO));
        assert!(waiting.evicted.load(Ordering::Acquire));
        // Not again while the evicted one is still open.
        assert!(!places.evict_one(Duration::ZERO));
        drop(waiting);
        // Idle, but not for long enough yet.
        assert!(!places.evict_one(Duration::from_secs(60)));
        assert!(places.evict_one(Duration::ZERO));
        assert!(idle.evicted.load(Ordering::Acquire));
        assert!(!busy.evicted.load(Ordering::Acquire));
        drop(idle);
        // A connection with a call in flight is never evicted.
        assert!(!places.evict_one(Duration::ZERO));
    }
}
