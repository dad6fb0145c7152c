//! What every client of the coordinator needs (the CLI, workers): an endpoint that speaks
//! TLS for `https://`, and the bearer token on every request.

use std::path::Path;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};

/// An endpoint for `url`: `https://` gets TLS with the system's roots, plus `ca_cert` (PEM)
/// when given. Callers set their own timeouts and connect.
pub fn endpoint(url: &str, ca_cert: Option<&Path>) -> Result<Endpoint, String> {
    let endpoint =
        Endpoint::from_shared(url.to_owned()).map_err(|e| format!("coordinator address {url:?} is not a URL: {e}"))?;
    if !url.starts_with("https://") {
        return Ok(endpoint);
    }
    let mut tls = ClientTlsConfig::new().with_enabled_roots();
    if let Some(ca) = ca_cert {
        let pem = std::fs::read(ca).map_err(|e| format!("cannot read {}: {e}", ca.display()))?;
        tls = tls.ca_certificate(Certificate::from_pem(pem));
    }
    endpoint.tls_config(tls).map_err(|e| format!("TLS for {url}: {e}"))
}

/// Sends `authorization: Bearer <token>` with every request, when there is a token.
#[derive(Clone, Default)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl BearerToken {
    /// `who` names the token in the error ("client", "worker").
    pub fn new(token: Option<&str>, who: &str) -> Result<Self, String> {
        token
            .map(|t| format!("Bearer {t}").parse())
            .transpose()
            .map(BearerToken)
            .map_err(|_| format!("the {who} token has characters a header cannot carry"))
    }
}

impl tonic::service::Interceptor for BearerToken {
    fn call(&mut self, mut request: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(t) = &self.0 {
            request.metadata_mut().insert("authorization", t.clone());
        }
        Ok(request)
    }
}

/// A channel whose requests carry the token.
pub type Authorized = tonic::service::interceptor::InterceptedService<tonic::transport::Channel, BearerToken>;
