//! The learner's seller over the network: [`GrpcAnnotator`] is the [`Annotator`] adapter of
//! `stagger-client`'s gRPC client.
//!
//! Every charging request gets an idempotency key derived from the run and a request counter; a retry
//! after a transient error (UNAVAILABLE, DEADLINE_EXCEEDED, ABORTED, a lost connection, a rate
//! limit) resends the same key, so the server replays instead of charging twice. A run taken up
//! again ([`Annotator::resume_run`]) restarts the counter, so a resumed learner repeats the keys of
//! its earlier process. The adapter checks what the server answers against the run's prices.

use std::future::Future;

use stagger_client::{Bearer, ClientError, GrpcClient, RetryPolicy, Status, Target};
use stagger_proto::v1;

use stagger_core::{Action, AnnotationKind};

use crate::annotator::{
    Annotator, AnnotatorError, DemoMode, Demonstration, Labels, Prices, RunInfo, RunSpec, Usage,
};

/// How to reach the server and how hard to try.
#[derive(Debug, Clone)]
pub struct GrpcConfig {
    /// The server (`http://` or, with its CA, `https://`) and the timeouts (connect 5 s, request
    /// 60 s by default).
    pub target: Target,
    /// The account's API key (sent as `authorization: Bearer <key>`).
    pub api_key: String,
    /// Retries after a transient error (6 by default, backoff from 50 ms doubling to 2 s).
    pub retry: RetryPolicy,
}

impl GrpcConfig {
    /// Defaults for a server at `url` with `api_key`.
    pub fn new(url: impl Into<String>, api_key: impl Into<String>) -> Self {
        Self {
            target: Target::new(url),
            api_key: api_key.into(),
            retry: RetryPolicy::default(),
        }
    }
}

/// A failed call as the learner sees it: a spent budget and a refused key typed, transient
/// failures that outlasted the retries said so, the rest refusals with the gRPC code's name.
impl From<ClientError> for AnnotatorError {
    fn from(e: ClientError) -> Self {
        let name = match e.status {
            Status::Grpc(code) => format!("{code:?}"),
            other => other.to_string(),
        };
        if let Some(attempts) = e.gave_up_after {
            return AnnotatorError::RetriesExhausted {
                attempts,
                message: format!("{name}: {}", e.message),
            };
        }
        if e.is_budget_exhausted() {
            AnnotatorError::BudgetExhausted(e.message)
        } else if e.is_unauthenticated() {
            AnnotatorError::Unauthenticated(e.message)
        } else if e.status == Status::BadResponse {
            AnnotatorError::Malformed(e.message)
        } else {
            AnnotatorError::Refused {
                code: name,
                message: e.message,
            }
        }
    }
}

/// A learner's connection to the annotation server. Blocking: it drives its own small runtime, so
/// call it from a plain thread (not from inside an async task).
pub struct GrpcAnnotator {
    rt: tokio::runtime::Runtime,
    client: GrpcClient,
    config: GrpcConfig,
    run: Option<RunInfo>,
    counter: u64,
    retries: u64,
}

impl GrpcAnnotator {
    /// Connects and checks the key with one usage query; fails fast when the server cannot be reached
    /// or refuses the key.
    pub fn connect(config: GrpcConfig) -> Result<Self, AnnotatorError> {
        let unreachable = |message: String| AnnotatorError::Unreachable {
            url: config.target.url.clone(),
            message,
        };
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| unreachable(format!("cannot start the client runtime: {e}")))?;
        let bearer = Bearer::key(&config.api_key).map_err(|_| {
            AnnotatorError::Unauthenticated("the API key is not valid ASCII".into())
        })?;
        let client = rt
            .block_on(GrpcClient::connect(&config.target, bearer, 1))
            .map_err(|e| unreachable(e.message))?;
        let mut me = Self {
            rt,
            client,
            config,
            run: None,
            counter: 0,
            retries: 0,
        };
        // One cheap authenticated call, so a wrong key fails here and not in the middle of a run.
        me.account_usage()?;
        Ok(me)
    }

    /// Usage of the whole account.
    pub fn account_usage(&mut self) -> Result<Usage, AnnotatorError> {
        let usage = self.call(|c| async move { c.usage(None).await })?;
        Ok(usage.into())
    }

    /// Test hook: the next `n` answers of the server are thrown away after they arrived (any charge
    /// is committed) and reported as UNAVAILABLE, as a broken connection would. The retries that
    /// follow must replay, not pay again. Only with the `fault-injection` feature.
    #[cfg(feature = "fault-injection")]
    pub fn lose_next_responses(&self, n: u32) {
        self.client.lose_next_responses(n);
    }

    /// Transient-error retries performed so far.
    pub fn retries(&self) -> u64 {
        self.retries
    }

    fn run(&self) -> Result<&RunInfo, AnnotatorError> {
        self.run.as_ref().ok_or(AnnotatorError::NoRun)
    }

    fn next_key(&mut self) -> Result<String, AnnotatorError> {
        let run_id = self.run()?.run_id.clone();
        self.counter += 1;
        Ok(format!("{run_id}:{}", self.counter))
    }

    /// Makes `run` the open run, with the key counter at its start and the expert's reference
    /// return from the catalogue (free: nothing is charged for it).
    fn take_up(&mut self, run: v1::Run, expert: &str) -> Result<RunInfo, AnnotatorError> {
        let catalog = self.call(|c| async move { c.catalog().await })?;
        let reference_return = catalog
            .experts
            .iter()
            .find(|e| e.name == expert)
            .and_then(|e| e.reference_return)
            .filter(|r| r.is_finite());
        let info = RunInfo {
            run_id: run.run_id,
            prices: run
                .prices
                .map(Prices::from)
                .ok_or_else(|| AnnotatorError::Malformed("run without prices".into()))?,
            budget_cap: run.budget_cap,
            reference_return,
        };
        self.run = Some(info.clone());
        self.counter = 0;
        Ok(info)
    }

    /// Runs `attempt` on the client until it succeeds, fails for good, or the retries are used
    /// up; every attempt sends the same request.
    fn call<T, F, Fut>(&mut self, mut attempt: F) -> Result<T, AnnotatorError>
    where
        F: FnMut(GrpcClient) -> Fut,
        Fut: Future<Output = Result<T, ClientError>>,
    {
        let client = &self.client;
        let (result, retries) = self
            .rt
            .block_on(stagger_client::retry(&self.config.retry, || {
                attempt(client.clone())
            }));
        self.retries += retries;
        result.map_err(AnnotatorError::from)
    }
}

impl Annotator for GrpcAnnotator {
    fn open_run(&mut self, spec: &RunSpec) -> Result<RunInfo, AnnotatorError> {
        let req = v1::OpenRunRequest {
            expert: spec.expert.clone(),
            environment: spec.environment.clone(),
            budget_cap: spec.budget_cap,
            label: spec.label.clone(),
        };
        let run = self.call(|c| {
            let req = req.clone();
            async move { c.open_run(req).await }
        })?;
        self.take_up(run, &spec.expert)
    }

    fn resume_run(&mut self, run_id: &str, spec: &RunSpec) -> Result<RunInfo, AnnotatorError> {
        let run = self.call(|c| async move { c.get_run(run_id).await })?;
        // The server's run must be the one this spec opened (a closed run still replays what it
        // bought, and refuses anything new).
        let environment_matches =
            spec.environment.is_empty() || run.environment == spec.environment;
        if run.expert != spec.expert || !environment_matches || run.budget_cap != spec.budget_cap {
            return Err(AnnotatorError::Refused {
                code: "FailedPrecondition".into(),
                message: format!(
                    "run {run_id} buys from expert {:?} in {:?} with cap {:?}; this run asks for \
                     expert {:?} in {:?} with cap {:?}",
                    run.expert,
                    run.environment,
                    run.budget_cap,
                    spec.expert,
                    spec.environment,
                    spec.budget_cap
                ),
            });
        }
        self.take_up(run, &spec.expert)
    }

    fn demonstrate(
        &mut self,
        episodes: u32,
        seed: u64,
        mode: DemoMode,
    ) -> Result<Demonstration, AnnotatorError> {
        let key = self.next_key()?;
        let run = self.run()?.clone();
        let (mode, every) = stagger_proto::convert::demo_mode_fields(mode);
        let req = v1::DemonstrateRequest {
            run_id: run.run_id.clone(),
            idempotency_key: key.clone(),
            episodes,
            seed,
            mode: mode as i32,
            every,
        };
        let messages = self.call(|c| {
            let req = req.clone();
            async move { c.demonstrate(0, req).await }
        })?;
        let mut trajectories = Vec::with_capacity(messages.len());
        let mut reported = 0u64;
        let mut replayed = false;
        for t in messages {
            reported += t.charged;
            replayed |= t.replayed;
            trajectories.push(t.try_into()?);
        }
        if trajectories.len() != episodes as usize {
            return Err(AnnotatorError::Malformed(format!(
                "asked for {episodes} demonstrations, received {}",
                trajectories.len()
            )));
        }
        let demo = Demonstration {
            trajectories,
            charged: 0,
            key: Some(key),
        };
        // The price is fixed for the run, so the charge is known; the server's figure must agree.
        let charged = run.prices.cost(AnnotationKind::Offline, demo.states());
        if !replayed && reported != charged {
            return Err(AnnotatorError::Malformed(format!(
                "server charged {reported} credits for {} offline states at {} each",
                demo.states(),
                run.prices.offline
            )));
        }
        Ok(Demonstration { charged, ..demo })
    }

    fn annotate(&mut self, states: &[Vec<f32>]) -> Result<Labels, AnnotatorError> {
        let key = self.next_key()?;
        let run = self.run()?.clone();
        let req = v1::AnnotateRequest {
            run_id: run.run_id.clone(),
            idempotency_key: key.clone(),
            states: stagger_proto::convert::states(states),
        };
        let resp = self.call(|c| {
            let req = req.clone();
            async move { c.annotate(0, req).await }
        })?;
        if resp.actions.len() != states.len() {
            return Err(AnnotatorError::Malformed(format!(
                "sent {} states, received {} actions",
                states.len(),
                resp.actions.len()
            )));
        }
        let charged = run
            .prices
            .cost(AnnotationKind::Interactive, states.len() as u64);
        if resp.charged != charged {
            return Err(AnnotatorError::Malformed(format!(
                "server charged {} credits for {} interactive states at {} each",
                resp.charged,
                states.len(),
                run.prices.interactive
            )));
        }
        let actions = resp
            .actions
            .into_iter()
            .map(Action::try_from)
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Labels {
            actions,
            charged,
            key: Some(key),
        })
    }

    fn usage(&mut self) -> Result<Usage, AnnotatorError> {
        let run_id = self.run()?.run_id.clone();
        let usage = self.call(|c| {
            let run_id = run_id.clone();
            async move { c.usage(Some(&run_id)).await }
        })?;
        Ok(usage.into())
    }

    fn close_run(&mut self) -> Result<(), AnnotatorError> {
        let run_id = self.run()?.run_id.clone();
        self.call(|c| {
            let run_id = run_id.clone();
            async move { c.close_run(&run_id).await }
        })?;
        self.run = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use tonic::Code;

    use super::*;

    /// Whether a gRPC code is one [`GrpcAnnotator`] retries.
    fn retried(code: Code) -> bool {
        ClientError::grpc(&tonic::Status::new(code, "")).is_transient()
    }

    #[test]
    fn failures_map_to_the_learners_errors() {
        let spent = {
            let mut s = tonic::Status::resource_exhausted("budget exhausted");
            s.metadata_mut()
                .insert("x-stagger-error", "budget_exhausted".parse().unwrap());
            ClientError::grpc(&s)
        };
        assert!(matches!(
            AnnotatorError::from(spent),
            AnnotatorError::BudgetExhausted(m) if m == "budget exhausted"
        ));
        let refused = ClientError::grpc(&tonic::Status::unauthenticated("unknown key"));
        assert!(matches!(
            AnnotatorError::from(refused),
            AnnotatorError::Unauthenticated(_)
        ));
        let bad = ClientError::grpc(&tonic::Status::failed_precondition("closed"));
        assert!(matches!(
            AnnotatorError::from(bad),
            AnnotatorError::Refused { code, .. } if code == "FailedPrecondition"
        ));
        let mut lost = ClientError::grpc(&tonic::Status::unknown("transport error"));
        lost.gave_up_after = Some(4);
        let e = AnnotatorError::from(lost).to_string();
        assert_eq!(e, "gave up after 4 attempts: Unknown: transport error");
        for code in [
            Code::Unavailable,
            Code::Aborted,
            Code::Cancelled,
            Code::Unknown,
        ] {
            assert!(retried(code), "{code:?}");
        }
        assert!(!retried(Code::InvalidArgument));
    }
}
