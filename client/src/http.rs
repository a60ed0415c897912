//! The HTTP/JSON client: the `/v1` routes of the API with reqwest, the key as a bearer token, JSON
//! in and out, every failure a [`ClientError`] carrying the error body's code. Plain `http://`
//! only (the JSON API over TLS is for a proxy in front of the server).

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{ClientError, error_chain};
use crate::target::Target;

/// An HTTP client of one server with one key; connections open on demand and are kept.
#[derive(Debug, Clone)]
pub struct HttpClient {
    url: String,
    key: String,
    http: reqwest::Client,
}

impl HttpClient {
    /// A client of the API at `target` (`http://host:port`) sending `key`.
    pub fn new(target: &Target, key: &str) -> Result<Self, ClientError> {
        let url = &target.url;
        if !url.starts_with("http://") {
            return Err(ClientError::local(format!(
                "the HTTP client takes an http:// URL, not {url:?}"
            )));
        }
        let http = reqwest::Client::builder()
            .pool_max_idle_per_host(1024)
            .connect_timeout(target.connect_timeout)
            .timeout(target.request_timeout)
            .tcp_nodelay(true)
            .build()
            .map_err(|e| ClientError::local(error_chain(&e)))?;
        Ok(Self {
            url: url.trim_end_matches('/').to_owned(),
            key: key.to_owned(),
            http,
        })
    }

    /// The server's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Sends `req` with the key; a success's body parsed as JSON of `T`.
    async fn send<T: DeserializeOwned>(
        &self,
        req: reqwest::RequestBuilder,
    ) -> Result<T, ClientError> {
        let r = req
            .bearer_auth(&self.key)
            .send()
            .await
            .map_err(|e| ClientError::transport(error_chain(&e)))?;
        let status = r.status();
        let retry_after = r
            .headers()
            .get(reqwest::header::RETRY_AFTER)
            .and_then(|v| v.to_str().ok())
            .map(str::to_owned);
        let body = r
            .bytes()
            .await
            .map_err(|e| ClientError::transport(error_chain(&e)))?;
        if !status.is_success() {
            return Err(ClientError::http(
                status.as_u16(),
                &body,
                retry_after.as_deref(),
            ));
        }
        serde_json::from_slice(&body)
            .map_err(|e| ClientError::bad_response(format!("unexpected JSON from the server: {e}")))
    }

    /// `GET path` (from `/v1/...`), the answer as `T`.
    pub async fn get<T: DeserializeOwned>(&self, path: &str) -> Result<T, ClientError> {
        self.send(self.http.get(format!("{}{path}", self.url)))
            .await
    }

    /// `POST path` with a JSON body already written (a client that sends the same states again and
    /// again keeps their text), the answer as `T`.
    pub async fn post_text<T: DeserializeOwned>(
        &self,
        path: &str,
        body: String,
    ) -> Result<T, ClientError> {
        self.send(
            self.http
                .post(format!("{}{path}", self.url))
                .header("content-type", "application/json")
                .body(body),
        )
        .await
    }

    /// `POST path` with `body` as JSON, the answer as `T`.
    pub async fn post<T: DeserializeOwned>(
        &self,
        path: &str,
        body: &impl Serialize,
    ) -> Result<T, ClientError> {
        let text = serde_json::to_string(body)
            .map_err(|e| ClientError::local(format!("the body does not serialize: {e}")))?;
        self.post_text(path, text).await
    }
}
