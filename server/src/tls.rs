//! Optional TLS for a service off the wearer's machine (`[tls]` in the config, or
//! `serve --tls-cert FILE --tls-key FILE`): rustls with the ring provider, on both listeners.
//! HTTP offers ALPN `http/1.1`, gRPC `h2` (gRPC clients insist on it). Each handshake runs in
//! its own task under a deadline, so a client that stalls mid-handshake holds one connection
//! slot for `handshake_timeout_ms` and blocks nobody.

use std::io;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};

use crate::error::{Error, Result};
use crate::limits::millis_in;

/// The certificate chain and private key to serve TLS with (`[tls]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFiles {
    /// PEM file of the server's certificate chain, leaf first.
    pub cert: PathBuf,
    /// PEM file of its private key (PKCS#8, PKCS#1 or SEC1).
    pub key: PathBuf,
    /// Time a client has to finish the TLS handshake, ms. Default 10000.
    #[serde(default = "default_handshake_ms")]
    pub handshake_timeout_ms: u64,
}

fn default_handshake_ms() -> u64 {
    10_000
}

impl TlsFiles {
    /// TLS from these two PEM files, with the default handshake timeout.
    pub fn new(cert: impl Into<PathBuf>, key: impl Into<PathBuf>) -> Self {
        Self {
            cert: cert.into(),
            key: key.into(),
            handshake_timeout_ms: default_handshake_ms(),
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        millis_in(
            "tls.handshake_timeout_ms",
            self.handshake_timeout_ms,
            1..=600_000,
        )
    }

    /// Read both files and build the two listeners' acceptors; a bad file is named.
    pub(crate) fn acceptors(&self) -> Result<Acceptors> {
        let file_err = |path: &Path, message: String| Error::ConfigFile {
            path: path.to_path_buf(),
            message,
        };
        let certs = CertificateDer::pem_file_iter(&self.cert)
            .and_then(|certs| certs.collect::<std::result::Result<Vec<_>, _>>())
            .map_err(|e| file_err(&self.cert, format!("reading the TLS certificate: {e}")))?;
        if certs.is_empty() {
            return Err(file_err(&self.cert, "holds no PEM certificate".into()));
        }
        let key = PrivateKeyDer::from_pem_file(&self.key)
            .map_err(|e| file_err(&self.key, format!("reading the TLS private key: {e}")))?;
        // ring rather than aws-lc-rs: no C/cmake build of aws-lc. rustls 0.23.48 deprecates ring's
        // provider for lacking post-quantum key exchange; the classical suites stay sound.
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let build = |alpn: &[u8]| -> Result<TlsAcceptor> {
            let mut config = rustls::ServerConfig::builder_with_provider(Arc::clone(&provider))
                .with_safe_default_protocol_versions()
                .and_then(|b| {
                    b.with_no_client_auth()
                        .with_single_cert(certs.clone(), key.clone_key())
                })
                .map_err(|e| {
                    file_err(
                        &self.key,
                        format!(
                            "the key does not fit the certificate {}: {e}",
                            self.cert.display()
                        ),
                    )
                })?;
            config.alpn_protocols = vec![alpn.to_vec()];
            Ok(TlsAcceptor::from(Arc::new(config)))
        };
        let handshake = Duration::from_millis(self.handshake_timeout_ms);
        Ok(Acceptors {
            http: Handshake {
                acceptor: build(b"http/1.1")?,
                handshake,
            },
            grpc: Handshake {
                acceptor: build(b"h2")?,
                handshake,
            },
        })
    }
}

/// The HTTP and the gRPC listener's TLS.
#[derive(Clone)]
pub(crate) struct Acceptors {
    pub http: Handshake,
    pub grpc: Handshake,
}

/// One listener's TLS: its acceptor and handshake deadline.
#[derive(Clone)]
pub(crate) struct Handshake {
    acceptor: TlsAcceptor,
    handshake: Duration,
}

impl Handshake {
    /// Finish the handshake on `tcp`, or fail once the deadline passes.
    pub async fn accept(&self, tcp: TcpStream) -> io::Result<Conn> {
        match tokio::time::timeout(self.handshake, self.acceptor.accept(tcp)).await {
            Ok(stream) => Ok(Conn::Tls(Box::new(stream?))),
            Err(_) => Err(io::Error::new(
                io::ErrorKind::TimedOut,
                "TLS handshake timed out",
            )),
        }
    }
}

/// An accepted connection, plain or TLS.
#[derive(Debug)]
pub(crate) enum Conn {
    Plain(TcpStream),
    Tls(Box<tokio_rustls::server::TlsStream<TcpStream>>),
}

impl Conn {
    /// The TCP connection underneath.
    pub fn tcp(&self) -> &TcpStream {
        match self {
            Conn::Plain(t) => t,
            Conn::Tls(s) => s.get_ref().0,
        }
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        match self.get_mut() {
            Conn::Plain(t) => Pin::new(t).poll_read(cx, buf),
            Conn::Tls(s) => Pin::new(s.as_mut()).poll_read(cx, buf),
        }
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        match self.get_mut() {
            Conn::Plain(t) => Pin::new(t).poll_write(cx, buf),
            Conn::Tls(s) => Pin::new(s.as_mut()).poll_write(cx, buf),
        }
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        match self.get_mut() {
            Conn::Plain(t) => Pin::new(t).poll_write_vectored(cx, bufs),
            Conn::Tls(s) => Pin::new(s.as_mut()).poll_write_vectored(cx, bufs),
        }
    }

    fn is_write_vectored(&self) -> bool {
        match self {
            Conn::Plain(t) => t.is_write_vectored(),
            Conn::Tls(s) => s.is_write_vectored(),
        }
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match self.get_mut() {
            Conn::Plain(t) => Pin::new(t).poll_flush(cx),
            Conn::Tls(s) => Pin::new(s.as_mut()).poll_flush(cx),
        }
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match self.get_mut() {
            Conn::Plain(t) => Pin::new(t).poll_shutdown(cx),
            Conn::Tls(s) => Pin::new(s.as_mut()).poll_shutdown(cx),
        }
    }
}
