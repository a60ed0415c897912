//! The gRPC driver: `stagger-client`'s gRPC client over a few shared connections, the load's
//! operations on it and the answers counted as [`Delivered`].

use stagger_client::{AnnotateStream, Bearer, ClientError, GrpcClient};
use stagger_proto::v1 as pb;

use crate::answers::{Delivered, RunStatus};
use crate::options::ConnectOptions;
use crate::states::{Space, StateSet};
use crate::usage::Usage;

/// Opens `opts.connections` connections to `url`.
pub async fn connect(
    url: &str,
    key: &str,
    opts: &ConnectOptions,
) -> Result<GrpcClient, ClientError> {
    GrpcClient::connect(&opts.target(url), Bearer::key(key)?, opts.connections).await
}

/// The observation space of `expert`.
pub async fn observation_space(c: &GrpcClient, expert: &str) -> Result<Space, ClientError> {
    let space = c
        .expert(expert)
        .await?
        .observation_space
        .ok_or_else(|| ClientError::bad_response("the catalogue has no observation space"))?;
    Space::try_from(space).map_err(|e| ClientError::bad_response(e.to_string()))
}

/// Opens a run.
pub async fn open_run(
    c: &GrpcClient,
    expert: &str,
    environment: Option<&str>,
    label: &str,
) -> Result<RunStatus, ClientError> {
    let run = c
        .open_run(pb::OpenRunRequest {
            expert: expert.into(),
            environment: environment.unwrap_or_default().into(),
            budget_cap: None,
            label: label.into(),
        })
        .await?;
    Ok(run_info(run))
}

/// Reads a run.
pub async fn get_run(c: &GrpcClient, run_id: &str) -> Result<RunStatus, ClientError> {
    Ok(run_info(c.get_run(run_id).await?))
}

/// Usage of a run or (`None`) of the account.
pub async fn usage(c: &GrpcClient, run_id: Option<&str>) -> Result<Usage, ClientError> {
    Ok(c.usage(run_id).await?.into())
}

/// One unary annotate request.
pub async fn annotate(
    c: &GrpcClient,
    lane: usize,
    run_id: &str,
    key: &str,
    states: &StateSet,
    at: usize,
    n: usize,
) -> Result<Delivered, ClientError> {
    let r = c
        .annotate(lane, request(run_id, key, states, at, n))
        .await?;
    labels(&r, n)
}

/// One demonstrate request (full episodes), its trajectories read to the end.
pub async fn demonstrate(
    c: &GrpcClient,
    lane: usize,
    run_id: &str,
    key: &str,
    episodes: u32,
    seed: u64,
) -> Result<Delivered, ClientError> {
    let trajectories = c
        .demonstrate(
            lane,
            pb::DemonstrateRequest {
                every: 0,
                run_id: run_id.into(),
                idempotency_key: key.into(),
                episodes,
                seed,
                mode: pb::DemonstrationMode::Full as i32,
            },
        )
        .await?;
    if trajectories.len() != episodes as usize {
        return Err(ClientError::bad_response(format!(
            "{} trajectories for {episodes} episodes",
            trajectories.len()
        )));
    }
    let mut got = Delivered::default();
    for t in trajectories {
        got.labels += t.steps.len() as u64;
        got.charged += t.charged;
        got.replayed |= t.replayed;
    }
    Ok(got)
}

/// An open `AnnotateStream` of the load: one request at a time; after a failure it is over.
pub struct GrpcStream(AnnotateStream);

/// Opens an `AnnotateStream` on connection `lane`.
pub async fn open_stream(c: &GrpcClient, lane: usize) -> Result<GrpcStream, ClientError> {
    Ok(GrpcStream(c.open_stream(lane).await?))
}

impl GrpcStream {
    /// Sends one request on the stream and waits for its response.
    pub async fn annotate(
        &mut self,
        run_id: &str,
        key: &str,
        states: &StateSet,
        at: usize,
        n: usize,
    ) -> Result<Delivered, ClientError> {
        let r = self.0.annotate(request(run_id, key, states, at, n)).await?;
        labels(&r, n)
    }
}

fn request(run_id: &str, key: &str, states: &StateSet, at: usize, n: usize) -> pb::AnnotateRequest {
    pb::AnnotateRequest {
        run_id: run_id.into(),
        idempotency_key: key.into(),
        states: (0..n).map(|i| states.state(at + i).into()).collect(),
    }
}

fn labels(r: &pb::AnnotateResponse, n: usize) -> Result<Delivered, ClientError> {
    Delivered::checked(n, r.actions.len(), r.charged, r.replayed)
}

fn run_info(r: pb::Run) -> RunStatus {
    RunStatus {
        run_id: r.run_id,
        expert: r.expert,
        closed: r.closed,
    }
}
