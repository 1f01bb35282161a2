//! The bearer token a client of a service started with one (`serve --token-file`) sends on
//! every call: `authorization: Bearer TOKEN`, as the service checks it.

use tonic::metadata::{Ascii, MetadataValue};
use tonic::{Request, Status};

/// A tonic interceptor adding the token to every call (none: calls go as they are).
#[derive(Debug, Clone, Default)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

impl Bearer {
    /// For `token` (surrounding whitespace removed), or none; refused if a header cannot carry it.
    pub fn new(token: Option<&str>) -> Result<Self, String> {
        token
            .map(|t| {
                format!("Bearer {}", t.trim())
                    .parse::<MetadataValue<Ascii>>()
                    .map_err(|_| "the token holds characters a header cannot carry".to_string())
            })
            .transpose()
            .map(Self)
    }
}

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::service::Interceptor;

    #[test]
    fn the_token_goes_on_every_call_and_none_adds_nothing() {
        let mut b = Bearer::new(Some("0123456789abcdef\n")).unwrap();
        let req = b.call(Request::new(())).unwrap();
        assert_eq!(
            req.metadata().get("authorization").unwrap(),
            "Bearer 0123456789abcdef"
        );
        let req = Bearer::new(None).unwrap().call(Request::new(())).unwrap();
        assert!(req.metadata().get("authorization").is_none());
        assert!(Bearer::new(Some("bad\u{7f}token")).is_err());
    }
}
