//! The API key on every gRPC call.

use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;

use crate::error::ClientError;

/// Adds `authorization: <value>` to every call; with `None`, nothing (an unauthenticated call).
/// [`Bearer::key`] is the usual way to make one; the field is public so that tests can send any
/// header value at all.
#[derive(Debug, Clone)]
pub struct Bearer(pub Option<MetadataValue<Ascii>>);

impl Bearer {
    /// `authorization: Bearer <key>`; a key that is not printable ASCII is refused here.
    pub fn key(key: &str) -> Result<Self, ClientError> {
        let value = format!("Bearer {key}")
            .parse()
            .map_err(|_| ClientError::local("the API key must be printable ASCII"))?;
        Ok(Self(Some(value)))
    }

    /// No `authorization` header.
    pub fn none() -> Self {
        Self(None)
    }
}

impl Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_goes_in_the_authorization_header() {
        let mut b = Bearer::key("sk-1").unwrap();
        let req = b.call(tonic::Request::new(())).unwrap();
        assert_eq!(req.metadata().get("authorization").unwrap(), "Bearer sk-1");
        let req = Bearer::none().call(tonic::Request::new(())).unwrap();
        assert!(req.metadata().get("authorization").is_none());
        assert!(Bearer::key("caf\u{e9}").is_err());
        assert!(Bearer::key("a\nb").is_err());
    }
}
