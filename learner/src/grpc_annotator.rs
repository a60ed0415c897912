//! The gRPC client of the annotation server, behind the [`Annotator`] interface.
//!
//! Every charging request gets an idempotency key derived from the run and a request counter; a retry
//! after a transient error (UNAVAILABLE, DEADLINE_EXCEEDED, ABORTED) resends the same key, so the
//! server replays instead of charging twice. A run taken up again ([`Annotator::resume_run`])
//! restarts the counter, so a resumed learner repeats the keys of its earlier process.

use std::future::Future;
use std::time::Duration;

use futures::StreamExt;
use stagger_proto::v1;
use stagger_proto::v1::annotation_client::AnnotationClient;
use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};
use tonic::{Code, Request, Status};

use stagger_core::{Action, AnnotationKind};

use crate::annotator::{
    Annotator, AnnotatorError, DemoMode, Demonstration, Labels, Prices, RunInfo, RunSpec, Usage,
};

/// How to reach the server and how hard to try.
#[derive(Debug, Clone)]
pub struct GrpcConfig {
    /// Server address, e.g. `http://127.0.0.1:50051`; `https://` connects with TLS.
    pub url: String,
    /// PEM file of the certificate authorities an `https://` server's certificate is checked
    /// against (required for `https://`: no system roots are built in).
    pub ca_cert: Option<std::path::PathBuf>,
    /// The account's API key (sent as `authorization: Bearer <key>`).
    pub api_key: String,
    /// Time allowed to establish the connection (default 5 s).
    pub connect_timeout: Duration,
    /// Time allowed for one request (default 60 s).
    pub request_timeout: Duration,
    /// Retries after a transient error (default 6).
    pub max_retries: u32,
    /// First backoff delay, doubled after each retry (default 50 ms).
    pub backoff_initial: Duration,
    /// Longest backoff delay (default 2 s).
    pub backoff_max: Duration,
}

impl GrpcConfig {
    /// Defaults for a server at `url` with `api_key`.
    pub fn new(url: impl Into<String>, api_key: impl Into<String>) -> Self {
        Self {
            url: url.into(),
            api_key: api_key.into(),
            ca_cert: None,
            connect_timeout: Duration::from_secs(5),
            request_timeout: Duration::from_secs(60),
            max_retries: 6,
            backoff_initial: Duration::from_millis(50),
            backoff_max: Duration::from_secs(2),
        }
    }
}

/// Adds the bearer token to every call.
#[derive(Clone)]
struct BearerAuth(MetadataValue<tonic::metadata::Ascii>);

impl Interceptor for BearerAuth {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        req.metadata_mut().insert("authorization", self.0.clone());
        Ok(req)
    }
}

/// The fault-injection hook, compiled only with the `fault-injection` feature (the workspace tests
/// enable it), so production calls go straight to tonic's channel.
#[cfg(feature = "fault-injection")]
mod lossy {
    use std::future::Future;
    use std::pin::Pin;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU32, Ordering};
    use std::task::{Context, Poll};

    use tonic::Status;
    use tonic::codegen::http;

    use super::Channel;

    /// The channel, able to lose responses on purpose: after the server has answered (so any charge
    /// is committed), the answer is replaced by UNAVAILABLE, as a dropped connection would do. Used
    /// to test that retries reuse the idempotency key and never pay twice; inactive unless asked for.
    #[derive(Clone)]
    pub(super) struct LossyChannel {
        inner: Channel,
        lose: Arc<AtomicU32>,
    }

    impl LossyChannel {
        /// Wraps `inner`; the counter is the number of answers still to lose.
        pub(super) fn new(inner: Channel) -> (Self, Arc<AtomicU32>) {
            let lose = Arc::new(AtomicU32::new(0));
            let channel = Self {
                inner,
                lose: lose.clone(),
            };
            (channel, lose)
        }
    }

    impl tonic::codegen::Service<http::Request<tonic::body::Body>> for LossyChannel {
        type Response = http::Response<tonic::body::Body>;
        type Error = tonic::transport::Error;
        type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

        fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            tonic::codegen::Service::poll_ready(&mut self.inner, cx)
        }

        fn call(&mut self, req: http::Request<tonic::body::Body>) -> Self::Future {
            let fut = tonic::codegen::Service::call(&mut self.inner, req);
            let lose = self.lose.clone();
            Box::pin(async move {
                let resp = fut.await?;
                let lost = lose
                    .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
                    .is_ok();
                if lost {
                    // Response headers come only after the handler returned, so any charge is
                    // committed by now; dropping the answer is what a broken connection does.
                    drop(resp);
                    return Ok(Status::unavailable("response lost (injected)").into_http());
                }
                Ok(resp)
            })
        }
    }
}

#[cfg(not(feature = "fault-injection"))]
type Transport = Channel;
#[cfg(feature = "fault-injection")]
type Transport = lossy::LossyChannel;

type Client = AnnotationClient<InterceptedService<Transport, BearerAuth>>;

/// A learner's connection to the annotation server. Blocking: it drives its own small runtime, so
/// call it from a plain thread (not from inside an async task).
pub struct GrpcAnnotator {
    rt: tokio::runtime::Runtime,
    client: Client,
    config: GrpcConfig,
    run: Option<RunInfo>,
    counter: u64,
    retries: u64,
    /// Answers still to lose (see [`GrpcAnnotator::lose_next_responses`]).
    #[cfg(feature = "fault-injection")]
    lose: std::sync::Arc<std::sync::atomic::AtomicU32>,
}

/// Failures worth another attempt with the same request. Besides the server's own UNAVAILABLE
/// and ABORTED, and a missed deadline, a connection lost under a call surfaces in tonic as
/// CANCELLED ("operation was canceled") or UNKNOWN ("transport error", "h2 protocol error"); the
/// server never answers either itself, and a retry carries the same idempotency key.
fn is_transient(code: Code) -> bool {
    matches!(
        code,
        Code::Unavailable
            | Code::DeadlineExceeded
            | Code::Aborted
            | Code::Cancelled
            | Code::Unknown
    )
}

/// The wait a rate-limited refusal asks for (RESOURCE_EXHAUSTED with `x-stagger-error:
/// rate_limited` and the delay in `x-stagger-retry-after-ms`); `None` for any other status,
/// a spent budget included.
fn rate_limit_delay(status: &Status) -> Option<Duration> {
    if status.code() != Code::ResourceExhausted {
        return None;
    }
    let md = status.metadata();
    if md.get("x-stagger-error")?.to_str().ok()? != "rate_limited" {
        return None;
    }
    let ms = md
        .get("x-stagger-retry-after-ms")
        .and_then(|v| v.to_str().ok()?.parse().ok())
        .unwrap_or(1000);
    Some(Duration::from_millis(ms))
}

fn map_status(status: Status) -> AnnotatorError {
    match status.code() {
        Code::ResourceExhausted => AnnotatorError::BudgetExhausted(status.message().to_string()),
        Code::Unauthenticated => AnnotatorError::Unauthenticated(status.message().to_string()),
        code => AnnotatorError::Refused {
            code: format!("{code:?}"),
            message: status.message().to_string(),
        },
    }
}

impl GrpcAnnotator {
    /// Connects and checks the key with one usage query; fails fast when the server cannot be reached
    /// or refuses the key.
    pub fn connect(config: GrpcConfig) -> Result<Self, AnnotatorError> {
        let unreachable = |message: String| AnnotatorError::Unreachable {
            url: config.url.clone(),
            message,
        };
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| unreachable(format!("cannot start the client runtime: {e}")))?;
        let token =
            MetadataValue::try_from(format!("Bearer {}", config.api_key)).map_err(|_| {
                AnnotatorError::Unauthenticated("the API key is not valid ASCII".into())
            })?;
        let mut endpoint = Endpoint::from_shared(config.url.clone())
            .map_err(|e| unreachable(format!("invalid address: {e}")))?
            .connect_timeout(config.connect_timeout)
            .timeout(config.request_timeout);
        if config.url.starts_with("https://") {
            let Some(ca) = &config.ca_cert else {
                return Err(unreachable(
                    "an https:// server needs the CA certificate file (GrpcConfig::ca_cert, \
                     --ca-cert)"
                        .into(),
                ));
            };
            let pem = std::fs::read(ca)
                .map_err(|e| unreachable(format!("CA certificate {}: {e}", ca.display())))?;
            endpoint = endpoint
                .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))
                .map_err(|e| unreachable(format!("TLS set-up: {e}")))?;
        }
        let channel = rt
            .block_on(endpoint.connect())
            .map_err(|e| unreachable(format!("{e} ({})", source_chain(&e))))?;
        #[cfg(feature = "fault-injection")]
        let (channel, lose) = lossy::LossyChannel::new(channel);
        let client = AnnotationClient::with_interceptor(channel, BearerAuth(token))
            .max_decoding_message_size(256 << 20)
            .max_encoding_message_size(256 << 20);
        let mut me = Self {
            rt,
            client,
            config,
            run: None,
            counter: 0,
            retries: 0,
            #[cfg(feature = "fault-injection")]
            lose,
        };
        // One cheap authenticated call, so a wrong key fails here and not in the middle of a run.
        me.account_usage()?;
        Ok(me)
    }

    /// Usage of the whole account.
    pub fn account_usage(&mut self) -> Result<Usage, AnnotatorError> {
        let client = self.client.clone();
        let usage = self.call(move || {
            let mut c = client.clone();
            async move {
                c.get_usage(v1::GetUsageRequest {
                    run_id: String::new(),
                })
                .await
            }
        })?;
        Ok(usage.into_inner().into())
    }

    /// Test hook: the next `n` answers of the server are thrown away after they arrived (any charge
    /// is committed) and reported as UNAVAILABLE, as a broken connection would. The retries that
    /// follow must replay, not pay again. Only with the `fault-injection` feature.
    #[cfg(feature = "fault-injection")]
    pub fn lose_next_responses(&self, n: u32) {
        self.lose.store(n, std::sync::atomic::Ordering::SeqCst);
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
        let client = self.client.clone();
        let catalog = self
            .call(move || {
                let mut c = client.clone();
                async move { c.list_catalog(v1::ListCatalogRequest {}).await }
            })?
            .into_inner();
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

    /// Runs `attempt` until it succeeds, fails for good, or the retries are used up.
    fn call<T, F, Fut>(&mut self, attempt: F) -> Result<T, AnnotatorError>
    where
        F: FnMut() -> Fut,
        Fut: Future<Output = Result<T, Status>>,
    {
        let (result, retries) = self.rt.block_on(with_retries(&self.config, attempt));
        self.retries += retries;
        result
    }
}

/// Calls `attempt` again after each transient error (UNAVAILABLE, DEADLINE_EXCEEDED, ABORTED,
/// CANCELLED and UNKNOWN from a lost connection, and a rate-limited RESOURCE_EXHAUSTED after the
/// delay it asks for), with exponential backoff, up to
/// `config.max_retries` times. The caller builds every attempt from the
/// same request, so a retry carries the same idempotency key. Returns the result and the retries made.
pub async fn with_retries<T, F, Fut>(
    config: &GrpcConfig,
    mut attempt: F,
) -> (Result<T, AnnotatorError>, u64)
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, Status>>,
{
    let mut delay = config.backoff_initial;
    let mut retries = 0u64;
    loop {
        match attempt().await {
            Ok(v) => return (Ok(v), retries),
            Err(s) if is_transient(s.code()) || rate_limit_delay(&s).is_some() => {
                if retries >= u64::from(config.max_retries) {
                    let err = AnnotatorError::RetriesExhausted {
                        attempts: retries as u32 + 1,
                        message: format!("{:?}: {}", s.code(), s.message()),
                    };
                    return (Err(err), retries);
                }
                retries += 1;
                // A rate-limited refusal says how long until a request passes: no sooner.
                let wait = rate_limit_delay(&s).map_or(delay, |asked| asked.max(delay));
                tokio::time::sleep(wait).await;
                delay = (delay * 2).min(config.backoff_max);
            }
            Err(s) => return (Err(map_status(s)), retries),
        }
    }
}

fn source_chain(e: &dyn std::error::Error) -> String {
    let mut parts = Vec::new();
    let mut cur = e.source();
    while let Some(s) = cur {
        parts.push(s.to_string());
        cur = s.source();
    }
    if parts.is_empty() {
        "no further detail".into()
    } else {
        parts.join(": ")
    }
}

impl Annotator for GrpcAnnotator {
    fn open_run(&mut self, spec: &RunSpec) -> Result<RunInfo, AnnotatorError> {
        let client = self.client.clone();
        let req = v1::OpenRunRequest {
            expert: spec.expert.clone(),
            environment: spec.environment.clone(),
            budget_cap: spec.budget_cap,
            label: spec.label.clone(),
        };
        let run = self
            .call(move || {
                let mut c = client.clone();
                let req = req.clone();
                async move { c.open_run(req).await }
            })?
            .into_inner();
        self.take_up(run, &spec.expert)
    }

    fn resume_run(&mut self, run_id: &str, spec: &RunSpec) -> Result<RunInfo, AnnotatorError> {
        let client = self.client.clone();
        let req = v1::GetRunRequest {
            run_id: run_id.to_owned(),
        };
        let run = self
            .call(move || {
                let mut c = client.clone();
                let req = req.clone();
                async move { c.get_run(req).await }
            })?
            .into_inner();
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
        let client = self.client.clone();
        let req = v1::DemonstrateRequest {
            run_id: run.run_id.clone(),
            idempotency_key: key.clone(),
            episodes,
            seed,
            mode: v1::DemonstrationMode::from(mode) as i32,
        };
        let messages = self.call(move || {
            let mut c = client.clone();
            let req = req.clone();
            async move {
                let mut stream = c.demonstrate(req).await?.into_inner();
                let mut out = Vec::new();
                while let Some(t) = stream.next().await {
                    out.push(t?);
                }
                Ok(out)
            }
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
        let client = self.client.clone();
        let req = v1::AnnotateRequest {
            run_id: run.run_id.clone(),
            idempotency_key: key.clone(),
            states: states
                .iter()
                .map(|s| v1::State { values: s.to_vec() })
                .collect(),
        };
        let resp = self
            .call(move || {
                let mut c = client.clone();
                let req = req.clone();
                async move { c.annotate(req).await }
            })?
            .into_inner();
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
        let client = self.client.clone();
        let usage = self.call(move || {
            let mut c = client.clone();
            let run_id = run_id.clone();
            async move { c.get_usage(v1::GetUsageRequest { run_id }).await }
        })?;
        Ok(usage.into_inner().into())
    }

    fn close_run(&mut self) -> Result<(), AnnotatorError> {
        let run_id = self.run()?.run_id.clone();
        let client = self.client.clone();
        self.call(move || {
            let mut c = client.clone();
            let run_id = run_id.clone();
            async move { c.close_run(v1::CloseRunRequest { run_id }).await }
        })?;
        self.run = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};
    use std::time::Duration;

    use super::*;

    fn fast() -> GrpcConfig {
        GrpcConfig {
            backoff_initial: Duration::from_millis(1),
            backoff_max: Duration::from_millis(4),
            max_retries: 3,
            ..GrpcConfig::new("http://127.0.0.1:1", "k")
        }
    }

    /// Fails with each status of `script` in turn, then succeeds; records the key of every attempt.
    fn scripted(
        script: Vec<Code>,
        keys: Arc<Mutex<Vec<String>>>,
    ) -> impl FnMut() -> std::future::Ready<Result<u64, Status>> {
        let req = v1::AnnotateRequest {
            run_id: "r".into(),
            idempotency_key: "r:7".into(),
            states: vec![],
        };
        let mut n = 0;
        move || {
            keys.lock().unwrap().push(req.idempotency_key.clone());
            n += 1;
            std::future::ready(match script.get(n - 1) {
                Some(code) => Err(Status::new(*code, "scripted")),
                None => Ok(42),
            })
        }
    }

    fn block<T>(f: impl Future<Output = T>) -> T {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
            .block_on(f)
    }

    #[test]
    fn transient_errors_are_retried_with_the_same_idempotency_key() {
        let keys = Arc::new(Mutex::new(Vec::new()));
        let script = vec![
            Code::Unavailable,
            Code::DeadlineExceeded,
            Code::Aborted,
            Code::Cancelled,
            Code::Unknown,
        ];
        let config = GrpcConfig {
            max_retries: 5,
            ..fast()
        };
        let (r, retries) = block(with_retries(&config, scripted(script, keys.clone())));
        assert_eq!(r.unwrap(), 42);
        assert_eq!(retries, 5);
        assert_eq!(*keys.lock().unwrap(), vec!["r:7"; 6]);
    }

    #[test]
    fn retries_give_up_after_the_limit() {
        let keys = Arc::new(Mutex::new(Vec::new()));
        let (r, retries) = block(with_retries(
            &fast(),
            scripted(vec![Code::Unavailable; 9], keys.clone()),
        ));
        assert!(
            matches!(r, Err(AnnotatorError::RetriesExhausted { attempts: 4, .. })),
            "{r:?}"
        );
        assert_eq!(retries, 3);
        assert_eq!(keys.lock().unwrap().len(), 4);
    }

    #[test]
    fn budget_and_auth_errors_are_typed_and_not_retried() {
        let keys = Arc::new(Mutex::new(Vec::new()));
        let (r, _) = block(with_retries(
            &fast(),
            scripted(vec![Code::ResourceExhausted], keys.clone()),
        ));
        assert!(
            matches!(r, Err(AnnotatorError::BudgetExhausted(_))),
            "{r:?}"
        );
        let (r, _) = block(with_retries(
            &fast(),
            scripted(vec![Code::Unauthenticated], keys.clone()),
        ));
        assert!(
            matches!(r, Err(AnnotatorError::Unauthenticated(_))),
            "{r:?}"
        );
        let (r, _) = block(with_retries(
            &fast(),
            scripted(vec![Code::InvalidArgument], keys.clone()),
        ));
        assert!(matches!(r, Err(AnnotatorError::Refused { .. })), "{r:?}");
        assert_eq!(keys.lock().unwrap().len(), 3);
    }

    #[test]
    fn a_rate_limited_call_is_retried_after_the_delay_it_asks_for() {
        let limited = |ms: &str| {
            let mut s = Status::resource_exhausted("rate limited");
            s.metadata_mut()
                .insert("x-stagger-error", "rate_limited".parse().unwrap());
            s.metadata_mut()
                .insert("x-stagger-retry-after-ms", ms.parse().unwrap());
            s
        };
        assert_eq!(
            rate_limit_delay(&limited("30")),
            Some(Duration::from_millis(30))
        );
        let mut spent = Status::resource_exhausted("budget exhausted");
        spent
            .metadata_mut()
            .insert("x-stagger-error", "budget_exhausted".parse().unwrap());
        assert_eq!(rate_limit_delay(&spent), None);
        let mut calls = 0;
        let start = std::time::Instant::now();
        let (r, retries) = block(with_retries(&fast(), || {
            calls += 1;
            std::future::ready(if calls == 1 {
                Err(limited("30"))
            } else {
                Ok(7)
            })
        }));
        assert_eq!((r.unwrap(), retries), (7, 1));
        assert!(start.elapsed() >= Duration::from_millis(30));
    }
}
