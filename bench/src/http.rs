//! The HTTP/JSON driver: `stagger-client`'s HTTP client, the load's operations on the `/v1` routes
//! and the answers counted as [`Delivered`]. Annotate bodies are assembled from the states' JSON text
//! (no serialization per request) and the answers' actions are counted, not parsed.

use serde::Deserialize;
use serde::de::IgnoredAny;
use stagger_client::{ClientError, HttpClient};

use crate::answers::{Delivered, RunStatus};
use crate::options::ConnectOptions;
use crate::states::{Space, StateSet};
use crate::usage::Usage;

/// A client of the API at `url` (`http://host:port`).
pub fn connect(url: &str, key: &str, opts: &ConnectOptions) -> Result<HttpClient, ClientError> {
    HttpClient::new(&opts.target(url), key)
}

#[derive(Deserialize)]
struct RunBody {
    run_id: String,
    expert: String,
    closed: bool,
}

impl From<RunBody> for RunStatus {
    fn from(r: RunBody) -> Self {
        RunStatus {
            run_id: r.run_id,
            expert: r.expert,
            closed: r.closed,
        }
    }
}

/// The observation space of `expert`.
pub async fn observation_space(c: &HttpClient, expert: &str) -> Result<Space, ClientError> {
    #[derive(Deserialize)]
    struct Catalog {
        experts: Vec<Expert>,
    }
    #[derive(Deserialize)]
    struct Expert {
        name: String,
        observation_space: Space,
    }
    let catalog: Catalog = c.get("/v1/catalog").await?;
    catalog
        .experts
        .into_iter()
        .find(|e| e.name == expert)
        .map(|e| e.observation_space)
        .ok_or_else(|| {
            ClientError::local(format!("the server's catalogue has no expert {expert:?}"))
        })
}

/// Opens a run.
pub async fn open_run(
    c: &HttpClient,
    expert: &str,
    environment: Option<&str>,
    label: &str,
) -> Result<RunStatus, ClientError> {
    let body = serde_json::json!({
        "expert": expert,
        "environment": environment,
        "label": label,
    });
    let run: RunBody = c.post("/v1/runs", &body).await?;
    Ok(run.into())
}

/// Reads a run.
pub async fn get_run(c: &HttpClient, run_id: &str) -> Result<RunStatus, ClientError> {
    let run: RunBody = c.get(&format!("/v1/runs/{run_id}")).await?;
    Ok(run.into())
}

/// Usage of a run or (`None`) of the account.
pub async fn usage(c: &HttpClient, run_id: Option<&str>) -> Result<Usage, ClientError> {
    match run_id {
        Some(r) => c.get(&format!("/v1/runs/{r}/usage")).await,
        None => c.get("/v1/usage").await,
    }
}

/// One annotate request.
pub async fn annotate(
    c: &HttpClient,
    run_id: &str,
    key: &str,
    states: &StateSet,
    at: usize,
    n: usize,
) -> Result<Delivered, ClientError> {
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
    let r: Annotation = c
        .post_text(&format!("/v1/runs/{run_id}/annotate"), body)
        .await?;
    Delivered::checked(n, r.actions.len(), r.charged, r.replayed)
}

/// One demonstrate request (full episodes).
pub async fn demonstrate(
    c: &HttpClient,
    run_id: &str,
    key: &str,
    episodes: u32,
    seed: u64,
) -> Result<Delivered, ClientError> {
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
    let d: Demonstration = c
        .post(&format!("/v1/runs/{run_id}/demonstrate"), &body)
        .await?;
    if d.trajectories.len() != episodes as usize {
        return Err(ClientError::bad_response(format!(
            "{} trajectories for {episodes} episodes",
            d.trajectories.len()
        )));
    }
    Ok(Delivered {
        labels: d.trajectories.iter().map(|t| t.steps.len() as u64).sum(),
        charged: d.charged,
        replayed: d.replayed,
    })
}
