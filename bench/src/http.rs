//! The HTTP/JSON driver: the `/v1` routes of the API with reqwest, the key as a bearer token.
//! Annotate bodies are assembled from the states' JSON text (no serialization per request).

use serde::Deserialize;
use serde::de::IgnoredAny;

use crate::client::{ConnectOptions, Labels, RunInfo, bad_response, error_chain};
use crate::failure::Failure;
use crate::grpc::unknown_expert;
use crate::states::{Space, StateSet};
use crate::usage::Usage;

/// An HTTP client of one server with one key.
#[derive(Debug, Clone)]
pub struct HttpClient {
    url: String,
    key: String,
    http: reqwest::Client,
}

#[derive(Deserialize)]
struct RunBody {
    run_id: String,
    expert: String,
    closed: bool,
}

impl From<RunBody> for RunInfo {
    fn from(r: RunBody) -> Self {
        RunInfo {
            run_id: r.run_id,
            expert: r.expert,
            closed: r.closed,
        }
    }
}

impl HttpClient {
    /// A client of the API at `url` (`http://host:port`).
    pub fn new(url: &str, key: &str, opts: &ConnectOptions) -> Result<Self, Failure> {
        if !url.starts_with("http://") {
            return Err(Failure::transport(format!(
                "the HTTP driver takes an http:// URL, not {url:?}"
            )));
        }
        let http = reqwest::Client::builder()
            .pool_max_idle_per_host(1024)
            .timeout(opts.timeout)
            .tcp_nodelay(true)
            .build()
            .map_err(|e| Failure::transport(error_chain(&e)))?;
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
    async fn send<T: for<'de> Deserialize<'de>>(
        &self,
        req: reqwest::RequestBuilder,
    ) -> Result<T, Failure> {
        let r = req
            .bearer_auth(&self.key)
            .send()
            .await
            .map_err(|e| Failure::transport(error_chain(&e)))?;
        let status = r.status();
        let body = r
            .bytes()
            .await
            .map_err(|e| Failure::transport(error_chain(&e)))?;
        if !status.is_success() {
            return Err(Failure::http(status.as_u16(), &body));
        }
        serde_json::from_slice(&body)
            .map_err(|e| bad_response(format!("unexpected JSON from the server: {e}")))
    }

    async fn get<T: for<'de> Deserialize<'de>>(&self, path: &str) -> Result<T, Failure> {
        self.send(self.http.get(format!("{}{path}", self.url)))
            .await
    }

    async fn post<T: for<'de> Deserialize<'de>>(
        &self,
        path: &str,
        body: String,
    ) -> Result<T, Failure> {
        self.send(
            self.http
                .post(format!("{}{path}", self.url))
                .header("content-type", "application/json")
                .body(body),
        )
        .await
    }

    /// The observation space of `expert`.
    pub async fn observation_space(&self, expert: &str) -> Result<Space, Failure> {
        #[derive(Deserialize)]
        struct Catalog {
            experts: Vec<Expert>,
        }
        #[derive(Deserialize)]
        struct Expert {
            name: String,
            observation_space: Space,
        }
        let catalog: Catalog = self.get("/v1/catalog").await?;
        catalog
            .experts
            .into_iter()
            .find(|e| e.name == expert)
            .map(|e| e.observation_space)
            .ok_or_else(|| unknown_expert(expert))
    }

    /// Opens a run.
    pub async fn open_run(
        &self,
        expert: &str,
        environment: Option<&str>,
        label: &str,
    ) -> Result<RunInfo, Failure> {
        let body = serde_json::json!({
            "expert": expert,
            "environment": environment,
            "label": label,
        });
        let run: RunBody = self.post("/v1/runs", body.to_string()).await?;
        Ok(run.into())
    }

    /// Reads a run.
    pub async fn get_run(&self, run_id: &str) -> Result<RunInfo, Failure> {
        let run: RunBody = self.get(&format!("/v1/runs/{run_id}")).await?;
        Ok(run.into())
    }

    /// Usage of a run or (`None`) of the account.
    pub async fn usage(&self, run_id: Option<&str>) -> Result<Usage, Failure> {
        match run_id {
            Some(r) => self.get(&format!("/v1/runs/{r}/usage")).await,
            None => self.get("/v1/usage").await,
        }
    }

    /// One annotate request.
    pub async fn annotate(
        &self,
        run_id: &str,
        key: &str,
        states: &StateSet,
        at: usize,
        n: usize,
    ) -> Result<Labels, Failure> {
        #[derive(Deserialize)]
        struct Annotation {
            actions: Vec<IgnoredAny>,
            charged: u64,
            replayed: bool,
        }
        let key = serde_json::to_string(key).expect("a string serializes");
        let mut body = String::with_capacity(64 + n * 48);
        body.push_str(r#"{"idempotency_key":"#);
        body.push_str(&key);
        body.push_str(r#","states":["#);
        for i in 0..n {
            if i > 0 {
                body.push(',');
            }
            body.push_str(states.json(at + i));
        }
        body.push_str("]}");
        let r: Annotation = self
            .post(&format!("/v1/runs/{run_id}/annotate"), body)
            .await?;
        Labels::checked(n, r.actions.len(), r.charged, r.replayed)
    }

    /// One demonstrate request (full episodes).
    pub async fn demonstrate(
        &self,
        run_id: &str,
        key: &str,
        episodes: u32,
        seed: u64,
    ) -> Result<Labels, Failure> {
        #[derive(Deserialize)]
        struct Demonstration {
            trajectories: Vec<Trajectory>,
            charged: u64,
            replayed: bool,
        }
        #[derive(Deserialize)]
        struct Trajectory {
            steps: Vec<IgnoredAny>,
        }
        let body = serde_json::json!({
            "idempotency_key": key,
            "episodes": episodes,
            "seed": seed,
            "mode": "full",
        });
        let d: Demonstration = self
            .post(&format!("/v1/runs/{run_id}/demonstrate"), body.to_string())
            .await?;
        if d.trajectories.len() != episodes as usize {
            return Err(bad_response(format!(
                "{} trajectories for {episodes} episodes",
                d.trajectories.len()
            )));
        }
        Ok(Labels {
            labels: d.trajectories.iter().map(|t| t.steps.len() as u64).sum(),
            charged: d.charged,
            replayed: d.replayed,
        })
    }
}
