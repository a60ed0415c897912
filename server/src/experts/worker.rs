//! An expert worker process behind the `expert.v1` gRPC protocol (`proto/expert/v1/expert.proto`):
//! the server asks it for its spaces once at start and for actions on each paid batch, under a
//! deadline. A worker that is down or slower than the deadline makes the request UNAVAILABLE; one
//! that answers wrongly (an error status, too few actions, an action of another kind) makes it
//! INTERNAL. Either way nothing is charged: the service charges only after the labels are checked.
//!
//! The worker's address and the status it answered are the operator's business: they are logged
//! (with the expert's name) and never sent to clients, whose errors name the expert and what went
//! wrong in general terms only.

use std::time::Duration;

use stagger_core::{Action, Space};
use stagger_proto::expert::v1::expert_worker_client::ExpertWorkerClient;
use stagger_proto::expert::v1::{ActRequest, DescribeRequest};
use stagger_proto::v1;
use tonic::transport::{Channel, Endpoint};

use crate::error::ServiceError;

/// How long the first connection and `Describe` may take at start.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// A connected expert worker.
pub struct WorkerExpert {
    name: String,
    address: String,
    client: ExpertWorkerClient<Channel>,
    deadline: Duration,
    observation_space: Space,
    action_space: Space,
    description: String,
}

impl std::fmt::Debug for WorkerExpert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorkerExpert")
            .field("name", &self.name)
            .field("address", &self.address)
            .finish_non_exhaustive()
    }
}

impl WorkerExpert {
    /// Connects to the worker at `address` and reads its spaces (`Describe`). The channel
    /// reconnects by itself later: a worker restarted after the server started serves again.
    /// `max_message_bytes` bounds its answers as the server's own requests are bounded.
    pub async fn connect(
        name: &str,
        address: &str,
        deadline: Duration,
        max_message_bytes: usize,
    ) -> Result<Self, String> {
        let endpoint = Endpoint::from_shared(address.to_owned())
            .map_err(|e| format!("address {address:?} is not a URL: {e}"))?
            .tcp_nodelay(true);
        let channel = tokio::time::timeout(CONNECT_TIMEOUT, endpoint.connect())
            .await
            .map_err(|_| format!("no expert worker answered at {address} within 10 s"))?
            .map_err(|e| format!("cannot reach the expert worker at {address}: {e}"))?;
        let mut client = ExpertWorkerClient::new(channel)
            .max_decoding_message_size(max_message_bytes)
            .max_encoding_message_size(max_message_bytes);
        let mut request = tonic::Request::new(DescribeRequest {});
        request.set_timeout(CONNECT_TIMEOUT);
        let described = tokio::time::timeout(CONNECT_TIMEOUT, client.describe(request))
            .await
            .map_err(|_| {
                format!("the expert worker at {address} did not describe itself within 10 s")
            })?
            .map_err(|s| {
                format!(
                    "the expert worker at {address} refused Describe: {} {}",
                    s.code(),
                    s.message()
                )
            })?
            .into_inner();
        let space = |s: Option<v1::Space>, what: &str| -> Result<Space, String> {
            let s = s.ok_or_else(|| format!("the expert worker at {address} sent no {what}"))?;
            Space::try_from(s)
                .map_err(|e| format!("the expert worker at {address} sent a bad {what}: {e}"))
        };
        Ok(Self {
            name: name.to_owned(),
            address: address.to_owned(),
            client,
            deadline,
            observation_space: space(described.observation_space, "observation space")?,
            action_space: space(described.action_space, "action space")?,
            description: described.description,
        })
    }

    /// The space of the states it labels, as it described it.
    pub fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    /// The space of its actions, as it described it.
    pub fn action_space(&self) -> &Space {
        &self.action_space
    }

    /// Its one-line description.
    pub fn description(&self) -> &str {
        &self.description
    }

    /// Its address.
    pub fn address(&self) -> &str {
        &self.address
    }

    /// Asks for the actions of a batch, within the deadline.
    pub async fn act(&self, states: &[Vec<f32>]) -> Result<Vec<Action>, ServiceError> {
        let mut request = tonic::Request::new(ActRequest {
            states: stagger_proto::convert::states(states),
        });
        // The deadline travels to the worker (grpc-timeout) and is kept here as well.
        request.set_timeout(self.deadline);
        let mut client = self.client.clone();
        let answer = match tokio::time::timeout(self.deadline, client.act(request)).await {
            Err(_) => {
                tracing::warn!(
                    expert = %self.name,
                    address = %self.address,
                    deadline_ms = self.deadline.as_millis() as u64,
                    "expert worker did not answer within its deadline"
                );
                return Err(self.late());
            }
            Ok(Err(status)) => return Err(self.refused(status)),
            Ok(Ok(answer)) => answer.into_inner(),
        };
        answer
            .actions
            .into_iter()
            .enumerate()
            .map(|(index, a)| {
                Action::try_from(a).map_err(|e| {
                    tracing::warn!(
                        expert = %self.name,
                        address = %self.address,
                        state = index,
                        error = %e,
                        "expert worker sent a malformed action"
                    );
                    ServiceError::Internal(format!(
                        "expert worker {} sent a malformed action for state {index}; nothing was \
                         charged",
                        self.name
                    ))
                })
            })
            .collect()
    }

    /// The client's error for an answer later than the deadline.
    fn late(&self) -> ServiceError {
        ServiceError::Unavailable(format!(
            "expert worker {} did not answer within {} ms; nothing was charged",
            self.name,
            self.deadline.as_millis()
        ))
    }

    /// A failed call: a worker that is not there (or timed out on its side) is unavailable;
    /// one that answered with an error status failed. The status and the address go to the log.
    fn refused(&self, status: tonic::Status) -> ServiceError {
        use tonic::Code;
        tracing::warn!(
            expert = %self.name,
            address = %self.address,
            code = ?status.code(),
            status = status.message(),
            "expert worker call failed"
        );
        match status.code() {
            // The deadline travelled with the call, so the channel or the worker may end it first.
            Code::DeadlineExceeded | Code::Cancelled => self.late(),
            Code::Unavailable | Code::ResourceExhausted => ServiceError::Unavailable(format!(
                "expert worker {} is unavailable; nothing was charged",
                self.name
            )),
            _ => ServiceError::Internal(format!(
                "expert worker {} failed to label the batch; nothing was charged",
                self.name
            )),
        }
    }
}
