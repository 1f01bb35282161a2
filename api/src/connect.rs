//! How gazegate's own clients (`control`, `replay`) reach the service: its URL, plain or, given
//! the certificate authority to trust, over TLS (`https://HOST:PORT`, the host checked against
//! the server's certificate), as `serve --tls-cert --tls-key` serves it.

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};

/// The endpoint of `url`, trusting only the CA certificates in `ca_pem` (PEM) if given.
pub fn endpoint(url: &str, ca_pem: Option<&[u8]>) -> Result<Endpoint, tonic::transport::Error> {
    let endpoint = Endpoint::from_shared(url.to_string())?;
    match ca_pem {
        Some(pem) => {
            endpoint.tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))
        }
        None => Ok(endpoint),
    }
}
