//! gRPC connections waiting for their HTTP/2 client preface (issue 37, item 1): hyper's HTTP/2
//! keep-alive starts only after the handshake, so a socket that never sends the preface would
//! hold its place under `grpc_limits.max_connections` for ever (260 of them shut gRPC out). Each
//! such connection has a deadline (`grpc_limits.handshake_timeout_ms`), and when the cap is full
//! and a new client arrives, the oldest connection still waiting is evicted to make room.

use std::collections::VecDeque;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::task::Context;
use std::time::Duration;

use futures_util::task::AtomicWaker;

/// `PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n`: what an HTTP/2 client sends first.
const PREFACE_BYTES: usize = 24;

/// An eviction notice for one waiting connection.
#[derive(Debug, Default)]
struct Notice {
    evicted: AtomicBool,
    waker: AtomicWaker,
}

/// The connections still waiting for their preface, oldest first.
#[derive(Debug, Default)]
pub(crate) struct Waiting(Mutex<VecDeque<Weak<Notice>>>);

impl Waiting {
    /// A new connection's wait, of at most `timeout`.
    pub(crate) fn enter(&self, timeout: Duration) -> Preface {
        let notice = Arc::new(Notice::default());
        let mut queue = self.0.lock().unwrap_or_else(|p| p.into_inner());
        // Connections that finished (or closed) leave dead entries behind: drop them.
        queue.retain(|w| w.strong_count() > 0);
        queue.push_back(Arc::downgrade(&notice));
        Preface {
            due: PREFACE_BYTES,
            deadline: Box::pin(tokio::time::sleep(timeout)),
            notice,
        }
    }

    /// Evict the oldest connection still waiting: its next read fails and it closes. Whether
    /// there was one.
    pub(crate) fn evict_oldest(&self) -> bool {
        let mut queue = self.0.lock().unwrap_or_else(|p| p.into_inner());
        while let Some(w) = queue.pop_front() {
            if let Some(notice) = w.upgrade() {
                notice.evicted.store(true, Ordering::Release);
                notice.waker.wake();
                return true;
            }
        }
        false
    }
}

/// One connection's wait for its preface.
#[derive(Debug)]
pub(crate) struct Preface {
    due: usize,
    deadline: Pin<Box<tokio::time::Sleep>>,
    notice: Arc<Notice>,
}

impl Preface {
    /// Before a read: the error that ends the connection, if its time is up or it was evicted.
    pub(crate) fn poll_refused(&mut self, cx: &mut Context<'_>) -> Option<io::Error> {
        self.notice.waker.register(cx.waker());
        if self.notice.evicted.load(Ordering::Acquire) {
            return Some(io::Error::new(
                io::ErrorKind::ConnectionAborted,
                "evicted: grpc_limits.max_connections was full and this connection had not sent the HTTP/2 preface",
            ));
        }
        if self.deadline.as_mut().poll(cx).is_ready() {
            return Some(io::Error::new(
                io::ErrorKind::TimedOut,
                "no HTTP/2 preface within grpc_limits.handshake_timeout_ms",
            ));
        }
        None
    }

    /// `n` bytes were read: whether the preface is complete.
    pub(crate) fn read(&mut self, n: usize) -> bool {
        self.due = self.due.saturating_sub(n);
        self.due == 0
    }
}
