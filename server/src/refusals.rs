//! hyper answers a request it cannot parse itself (400 malformed, 414 URI too long, 431 head too
//! large) with an empty body, before any route runs. A client must still learn why in the
//! service's JSON error shape, so the connection's writer swaps that bare answer, as hyper
//! writes it, for the same status with an `ErrorBody`. The service's own answers always carry a
//! body, so a head with `content-length: 0` and one of these statuses can only be hyper's.

use std::io;
use std::pin::Pin;
use std::task::{Context, Poll, ready};

use gazegate_api::json::ErrorBody;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};

/// Header fields a request may carry at most (hyper's default, set explicitly).
pub(crate) const MAX_HEADERS: usize = 100;
/// Bytes of a request head (request line and headers) at most: hyper's read buffer.
pub(crate) const MAX_HEAD_BYTES: usize = 400 << 10;

/// A connection whose bare parse-error answers go out as JSON.
#[derive(Debug)]
pub(crate) struct JsonRefusals<T> {
    io: T,
    /// A replacement answer and how much of it is written.
    pending: Option<(Vec<u8>, usize)>,
}

impl<T> JsonRefusals<T> {
    pub(crate) fn new(io: T) -> Self {
        Self { io, pending: None }
    }
}

/// The JSON answer for `head` if it is one of hyper's bare parse-error answers.
fn replacement(head: &[u8]) -> Option<Vec<u8>> {
    let (status, kind, message) = if head.starts_with(b"HTTP/1.1 431 ") {
        (
            "431 Request Header Fields Too Large",
            "headers_too_large",
            format!(
                "the request head exceeds the server's limits: at most {MAX_HEADERS} header fields and {MAX_HEAD_BYTES} bytes"
            ),
        )
    } else if head.starts_with(b"HTTP/1.1 414 ") {
        (
            "414 URI Too Long",
            "uri_too_long",
            "the request's URI is longer than the server parses".to_string(),
        )
    } else if head.starts_with(b"HTTP/1.1 400 ") {
        (
            "400 Bad Request",
            "bad_request",
            "the request is not valid HTTP/1.1 (request line or a header field malformed)"
                .to_string(),
        )
    } else {
        return None;
    };
    let text = std::str::from_utf8(head).ok()?;
    let bare = text.ends_with("\r\n\r\n")
        && text
            .to_ascii_lowercase()
            .contains("\r\ncontent-length: 0\r\n");
    if !bare {
        return None;
    }
    let body = serde_json::to_string(&ErrorBody {
        error: kind.into(),
        message,
    })
    .ok()?;
    let answer = format!(
        "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
        body.len()
    );
    Some(answer.into_bytes())
}

impl<T: AsyncWrite + Unpin> JsonRefusals<T> {
    /// Write out a pending replacement first.
    fn poll_pending(&mut self, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        while let Some((answer, done)) = self.pending.as_mut() {
            let n = ready!(Pin::new(&mut self.io).poll_write(cx, &answer[*done..]))?;
            if n == 0 {
                return Poll::Ready(Err(io::ErrorKind::WriteZero.into()));
            }
            *done += n;
            if *done == answer.len() {
                self.pending = None;
            }
        }
        Poll::Ready(Ok(()))
    }
}

impl<T: AsyncRead + Unpin> AsyncRead for JsonRefusals<T> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for JsonRefusals<T> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        ready!(self.poll_pending(cx))?;
        if let Some(answer) = replacement(buf) {
            // Taken whole; it goes out before anything else and at the flush.
            self.pending = Some((answer, 0));
            let _ = self.poll_pending(cx)?;
            return Poll::Ready(Ok(buf.len()));
        }
        Pin::new(&mut self.io).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        ready!(self.poll_pending(cx))?;
        let mut filled = bufs.iter().filter(|b| !b.is_empty());
        if let (Some(head), None) = (filled.next(), filled.next())
            && let Some(answer) = replacement(head)
        {
            self.pending = Some((answer, 0));
            let _ = self.poll_pending(cx)?;
            return Poll::Ready(Ok(head.len()));
        }
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        ready!(self.poll_pending(cx))?;
        Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        ready!(self.poll_pending(cx))?;
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_bare_parse_error_answers_are_replaced() {
        let bare =
            b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-length: 0\r\ndate: x\r\n\r\n";
        let json = String::from_utf8(replacement(bare).unwrap()).unwrap();
        assert!(
            json.starts_with("HTTP/1.1 431 ") && json.contains("\"error\":\"headers_too_large\""),
            "{json}"
        );
        // The service's own answers carry a body and pass untouched.
        let own = b"HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\ncontent-length: 40\r\n\r\n";
        assert_eq!(replacement(own), None);
        assert_eq!(
            replacement(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\n\r\n"),
            None
        );
    }
}
