//! Accepting connections within limits: at most `max_connections` open per listener (further
//! clients wait in the kernel's listen backlog), and for HTTP, hyper's header read timeout, so a
//! slow-loris client that sends its headers a byte at a time is dropped instead of holding a
//! connection for ever. axum's own `serve` sets no timer, so the HTTP accept loop is here.
//! With TLS, each connection's handshake runs in its own task ([`crate::tls`]).

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use futures_util::Stream;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};

use crate::evict::{GrpcPeer, Place, Places, Preface};
use crate::limits::HttpLimits;
use crate::stop::stopped;
use crate::tls::{Conn, Handshake};

/// How long the accept loop pauses after a failed accept (out of file descriptors: retrying at
/// once would spin).
const ACCEPT_BACKOFF: Duration = Duration::from_millis(20);

/// Connections the HTTP listener takes past a full `max_connections` for the probes alone
/// (`/healthz`, `/readyz`; anything else is answered 503 `connections_full`), one request each:
/// a cap full of WebSockets no longer holds the probes in the backlog. Inside
/// [`crate::limits::FD_RESERVE`].
pub(crate) const PROBE_PLACES: usize = 16;

/// How long a probe connection has to send its request's headers.
const PROBE_HEADER_TIMEOUT: Duration = Duration::from_secs(2);

/// The next connection, once one of `permits` is free, else one of `probes` (the `bool` says
/// which); the permit travels with it.
async fn accept(
    listener: &TcpListener,
    permits: &Arc<Semaphore>,
    probes: &Arc<Semaphore>,
) -> (TcpStream, OwnedSemaphorePermit, bool) {
    let (permit, probe) = tokio::select! {
        biased;
        p = Arc::clone(permits).acquire_owned() => (p, false),
        p = Arc::clone(probes).acquire_owned() => (p, true),
    };
    let permit = permit.expect("the semaphores are never closed");
    (accept_tcp(listener).await, permit, probe)
}

/// The next connection.
async fn accept_tcp(listener: &TcpListener) -> TcpStream {
    loop {
        match listener.accept().await {
            Ok((tcp, _)) => {
                // Small request/answer exchanges: Nagle's algorithm would hold a frame's last
                // segment for the peer's delayed ACK (up to 40 ms on Linux).
                let _ = tcp.set_nodelay(true);
                return tcp;
            }
            Err(_) => tokio::time::sleep(ACCEPT_BACKOFF).await,
        }
    }
}

/// Serve `router` on `listener` until `stop`, then let open connections finish their requests;
/// past the cap, [`PROBE_PLACES`] more connections get `probes` (one request each).
pub(crate) async fn serve_http(
    listener: TcpListener,
    (router, probes): (axum::Router, axum::Router),
    limits: HttpLimits,
    tls: Option<Handshake>,
    stop: watch::Receiver<bool>,
) {
    let permits = Arc::new(Semaphore::new(limits.max_connections));
    let probe_places = Arc::new(Semaphore::new(PROBE_PLACES));
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout())
        .max_headers(crate::refusals::MAX_HEADERS)
        .max_buf_size(crate::refusals::MAX_HEAD_BYTES);
    let mut probe_http = http.clone();
    probe_http
        .keep_alive(false)
        .header_read_timeout(PROBE_HEADER_TIMEOUT.min(limits.header_timeout()));
    let halt = stopped(stop.clone());
    tokio::pin!(halt);
    loop {
        let (tcp, permit, probe) = tokio::select! {
            c = accept(&listener, &permits, &probe_places) => c,
            _ = &mut halt => break,
        };
        let (http, router) = match probe {
            false => (http.clone(), router.clone()),
            true => (probe_http.clone(), probes.clone()),
        };
        let (tls, stop) = (tls.clone(), stop.clone());
        tokio::spawn(async move {
            let Ok(conn) = secure(tcp, tls.as_ref()).await else {
                return;
            };
            // The permit lives with the connection's socket, so an upgraded WebSocket, which
            // outlives this task, keeps its place under the cap until it closes.
            let io = Capped {
                conn,
                _permit: permit,
                place: None,
            };
            // hyper's bare answers to requests it cannot parse go out with a JSON body.
            let io = crate::refusals::JsonRefusals::new(io);
            let conn = http
                .serve_connection(TokioIo::new(io), TowerToHyperService::new(router))
                .with_upgrades();
            tokio::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => {}
                _ = stopped(stop) => {
                    conn.as_mut().graceful_shutdown();
                    let _ = conn.await;
                }
            }
        });
    }
    drop(listener);
    // Every permit back: every connection has closed (an upgraded WebSocket holds its permit
    // until it closes, which its session's end brings about).
    let _ = permits.acquire_many(limits.max_connections as u32).await;
    let _ = probe_places.acquire_many(PROBE_PLACES as u32).await;
}

/// The connection as plain TCP, or after its TLS handshake.
async fn secure(tcp: TcpStream, tls: Option<&Handshake>) -> io::Result<Conn> {
    match tls {
        Some(h) => h.accept(tcp).await,
        None => Ok(Conn::Plain(tcp)),
    }
}

/// A connection holding its place under the listener's cap until it closes (an HTTP one also
/// after an upgrade to a WebSocket).
#[derive(Debug)]
pub(crate) struct Capped {
    conn: Conn,
    _permit: OwnedSemaphorePermit,
    /// gRPC: its place as the eviction sees it, and its wait for the HTTP/2 client preface
    /// until that is in ([`crate::evict`]).
    place: Option<(Arc<Place>, Option<Preface>)>,
}

/// How often a newcomer to a full gRPC cap looks again for a connection to evict (one may
/// become idle long enough, or finish closing).
const EVICT_RETRY: Duration = Duration::from_millis(100);

/// The connections of `listener`, at most `limits.max_connections` open at once (handshaking
/// ones included), for tonic's `serve_with_incoming_shutdown`. Accepting stops when tonic drops
/// the stream.
pub(crate) fn capped(
    listener: TcpListener,
    limits: &crate::limits::GrpcLimits,
    tls: Option<Handshake>,
) -> impl Stream<Item = io::Result<Capped>> {
    let permits = Arc::new(Semaphore::new(limits.max_connections));
    let preface_timeout = Duration::from_millis(limits.handshake_timeout_ms);
    let min_idle = Duration::from_millis(limits.evict_idle_after_ms);
    let places = Arc::new(Places::default());
    let (tx, rx) = tokio::sync::mpsc::channel::<io::Result<Capped>>(16);
    tokio::spawn(async move {
        loop {
            // Accepted before its place is free (one socket past the cap at most): a newcomer
            // to a full cap evicts a connection without its preface or one idle long enough.
            let tcp = tokio::select! {
                t = accept_tcp(&listener) => t,
                _ = tx.closed() => break,
            };
            let permit = loop {
                if let Ok(p) = Arc::clone(&permits).try_acquire_owned() {
                    break p;
                }
                places.evict_one(min_idle);
                tokio::select! {
                    p = Arc::clone(&permits).acquire_owned() => break p.expect("never closed"),
                    _ = tokio::time::sleep(EVICT_RETRY) => {}
                    _ = tx.closed() => return,
                }
            };
            let (tx, tls, places) = (tx.clone(), tls.clone(), Arc::clone(&places));
            tokio::spawn(async move {
                if let Ok(conn) = secure(tcp, tls.as_ref()).await {
                    let (place, preface) = places.enter(preface_timeout);
                    let _ = tx
                        .send(Ok(Capped {
                            conn,
                            _permit: permit,
                            place: Some((place, Some(preface))),
                        }))
                        .await;
                }
            });
        }
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}

impl tonic::transport::server::Connected for Capped {
    type ConnectInfo = GrpcPeer;

    fn connect_info(&self) -> Self::ConnectInfo {
        GrpcPeer {
            tcp: tonic::transport::server::Connected::connect_info(self.conn.tcp()),
            place: self.place.as_ref().map(|(p, _)| Arc::clone(p)),
        }
    }
}

impl AsyncRead for Capped {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        if let Some((place, preface)) = self.place.as_mut()
            && let Some(refused) = crate::evict::refused(place, preface.as_mut(), cx)
        {
            return Poll::Ready(Err(refused));
        }
        let before = buf.filled().len();
        std::task::ready!(Pin::new(&mut self.conn).poll_read(cx, buf))?;
        let got = buf.filled().len() - before;
        if let Some((place, preface)) = self.place.as_mut()
            && preface.as_mut().is_some_and(|p| p.read(got, place))
        {
            *preface = None;
        }
        Poll::Ready(Ok(()))
    }
}

impl AsyncWrite for Capped {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.conn).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.conn).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.conn.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.conn).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.conn).poll_shutdown(cx)
    }
}
