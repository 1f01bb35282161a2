//! Who may touch a session: an optional bearer token, checked on every HTTP route but the
//! probes (`/healthz`, `/readyz`), on the WebSocket upgrade, and on every `gazegate.v1` gRPC
//! call (health and reflection stay open for probes and tools). Clients send
//! `Authorization: Bearer TOKEN` (gRPC: the `authorization` metadata entry). The HTTP middleware
//! lives with the routes (`http::auth`).

use std::path::Path;

use subtle::ConstantTimeEq;

use crate::error::{Error, Result};

/// A shared secret of at least [`Token::MIN_LEN`] visible ASCII characters (it travels in a
/// header). Compared in constant time; never printed.
#[derive(Clone)]
pub struct Token(String);

impl std::fmt::Debug for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Token(..)")
    }
}

impl PartialEq for Token {
    fn eq(&self, other: &Self) -> bool {
        self.matches(&other.0)
    }
}

impl Token {
    /// Characters at least: 16 random hex digits are 64 bits.
    pub const MIN_LEN: usize = 16;

    /// A token from its text (surrounding whitespace, such as a file's last newline, removed).
    pub fn new(text: &str) -> Result<Self> {
        let t = text.trim();
        if t.len() < Self::MIN_LEN || !t.bytes().all(|b| b.is_ascii_graphic()) {
            let message = format!(
                "must be at least {} visible ASCII characters without spaces (e.g. `openssl rand -hex 16`)",
                Self::MIN_LEN
            );
            return Err(Error::Config {
                name: "token",
                message,
            });
        }
        Ok(Self(t.to_string()))
    }

    /// The token itself, for a client to send.
    pub fn secret(&self) -> &str {
        &self.0
    }

    /// The token held in `path`.
    pub fn from_file(path: &Path) -> Result<Self> {
        let small = gazegate_report::bounded::FileBound::SMALL;
        let text = gazegate_report::bounded::read_to_string(path, small).map_err(|e| {
            Error::ConfigFile {
                path: path.to_path_buf(),
                message: e.to_string(),
            }
        })?;
        Self::new(&text).map_err(|e| Error::ConfigFile {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// Whether `given` is this token (in time independent of where they differ).
    pub fn matches(&self, given: &str) -> bool {
        self.0.as_bytes().ct_eq(given.as_bytes()).into()
    }

    /// Whether an `authorization` value carries this token as `Bearer TOKEN`.
    pub(crate) fn authorizes(&self, value: Option<&[u8]>) -> bool {
        let given = value
            .and_then(|v| std::str::from_utf8(v).ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        given.is_some_and(|t| self.matches(t.trim()))
    }
}

/// The gRPC interceptor: `UNAUTHENTICATED` unless the call carries the token, when there is one.
#[derive(Debug, Clone)]
pub struct GrpcAuth(Option<Token>);

impl GrpcAuth {
    /// Checking `token`, or letting every call through when `None`.
    pub fn new(token: Option<Token>) -> Self {
        Self(token)
    }
}

impl tonic::service::Interceptor for GrpcAuth {
    fn call(&mut self, req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        match &self.0 {
            Some(token)
                if !token.authorizes(req.metadata().get("authorization").map(|v| v.as_bytes())) =>
            {
                Err(tonic::Status::unauthenticated(
                    "this server needs the metadata `authorization: Bearer TOKEN`",
                ))
            }
            _ => Ok(req),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_must_be_long_and_header_safe_and_matches_only_itself() {
        for bad in ["short", "", "sixteen chars ok", "0123456789abcde\u{e9}"] {
            assert!(
                Token::new(bad)
                    .unwrap_err()
                    .to_string()
                    .contains("at least 16"),
                "{bad:?}"
            );
        }
        let t = Token::new("  0123456789abcdef\n").unwrap();
        assert!(t.matches("0123456789abcdef"));
        for wrong in [
            "0123456789abcdeF",
            "0123456789abcde",
            "0123456789abcdef0",
            "",
        ] {
            assert!(!t.matches(wrong), "{wrong:?}");
        }
        assert!(t.authorizes(Some(b"Bearer 0123456789abcdef")));
        assert!(!t.authorizes(Some(b"Basic 0123456789abcdef")) && !t.authorizes(None));
        assert_eq!(format!("{t:?}"), "Token(..)", "never printed");
    }
}
