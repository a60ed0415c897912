//! Human experts: an annotate request on a human expert puts its states in the queue of the
//! [`HumanDesk`] and waits, up to the expert's deadline, until people have labelled every one of them
//! on the annotation page. Then the service charges the request as it charges any other (the label
//! is paid when it is given, at the expert's price) and the learner's call returns. A request whose
//! deadline passes, or whose caller goes away, leaves the queue and is charged nothing; the labels
//! already given for it are dropped with it.
//!
//! The desk keeps what the dashboard shows: queue length and oldest wait per expert, labels given
//! and requests expired, the mean wait of a label, and per annotator the labels given in total and
//! in the last minute.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::time::Duration;

use parking_lot::Mutex;
use serde::{Deserialize, Serialize};
use stagger_core::{Action, Space};
use tokio::sync::oneshot;

use crate::error::ServiceError;

/// Unix milliseconds (the service's clock, never before 1970 here).
fn now_ms() -> u64 {
    u64::try_from(crate::service::now_ms()).unwrap_or(0)
}

/// Window of the per-annotator "labels in the last minute".
const RATE_WINDOW_MS: u64 = 60_000;

/// One state waiting for a person, as the annotation page sees it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct PendingItem {
    /// Its id, to label it with.
    pub id: u64,
    /// The human expert it is for.
    pub expert: String,
    /// The environment the state comes from (the page draws it when it can), if any.
    pub environment: Option<String>,
    /// The run that asked.
    pub run_id: String,
    /// Position of the state in its request, and the request's size.
    pub index: usize,
    /// Number of states of the request.
    pub of: usize,
    /// The state.
    pub state: Vec<f32>,
    /// Space of the state.
    pub observation_space: Space,
    /// Space of the answer.
    pub action_space: Space,
    /// How long it has waited, in milliseconds.
    pub waiting_ms: u64,
    /// Milliseconds until its request gives up.
    pub expires_in_ms: u64,
}

/// One human expert's queue, for the dashboard.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct QueueStats {
    /// The expert.
    pub expert: String,
    /// States waiting now.
    pub pending: usize,
    /// How long the oldest waiting state has waited, in milliseconds (0 when none waits).
    pub oldest_waiting_ms: u64,
    /// Labels given since the server started.
    pub labelled: u64,
    /// Requests whose deadline passed (or whose caller left) before every label was given.
    pub expired_requests: u64,
    /// Mean time from a state entering the queue to its label, in milliseconds.
    pub mean_wait_ms: f64,
}

/// One annotator's work, for the dashboard.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct AnnotatorStats {
    /// The annotator's name.
    pub name: String,
    /// Labels given since the server started.
    pub labels: u64,
    /// Labels given in the last minute.
    pub labels_last_minute: u64,
    /// When the last label was given (Unix milliseconds).
    pub last_label_ms: u64,
}

/// The queues and the annotators, for the dashboard.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct HumanStats {
    /// One entry per human expert.
    pub queues: Vec<QueueStats>,
    /// One entry per annotator who gave a label.
    pub annotators: Vec<AnnotatorStats>,
}

/// What a label did.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, utoipa::ToSchema)]
pub struct LabelReceipt {
    /// The item labelled.
    pub id: u64,
    /// States of its request still waiting for a label.
    pub request_pending: usize,
}

struct Item {
    expert: String,
    environment: Option<String>,
    run_id: String,
    index: usize,
    of: usize,
    state: Vec<f32>,
    observation_space: Space,
    action_space: Space,
    enqueued_ms: u64,
    deadline_ms: u64,
    /// Which request it belongs to (its items leave together).
    request: u64,
    answer: oneshot::Sender<Action>,
}

#[derive(Default)]
struct ExpertCounters {
    labelled: u64,
    expired_requests: u64,
    total_wait_ms: u64,
}

#[derive(Default)]
struct AnnotatorCounters {
    labels: u64,
    recent: VecDeque<u64>,
    last_label_ms: u64,
}

#[derive(Default)]
struct Desk {
    next_id: u64,
    next_request: u64,
    items: BTreeMap<u64, Item>,
    experts: BTreeMap<String, ExpertCounters>,
    annotators: BTreeMap<String, AnnotatorCounters>,
}

/// The queue of every human expert of the server and its counters. Shared by the catalogue's
/// human experts and the annotation page's handlers.
#[derive(Default)]
pub struct HumanDesk {
    desk: Mutex<Desk>,
}

impl std::fmt::Debug for HumanDesk {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HumanDesk").finish_non_exhaustive()
    }
}

/// Takes a request's items out of the queue when it ends, however it ends (all labelled, deadline,
/// the caller gone).
struct Leave<'a> {
    desk: &'a HumanDesk,
    request: u64,
    expert: &'a str,
    delivered: bool,
}

impl Drop for Leave<'_> {
    fn drop(&mut self) {
        let mut d = self.desk.desk.lock();
        d.items.retain(|_, item| item.request != self.request);
        if !self.delivered {
            d.experts
                .entry(self.expert.to_owned())
                .or_default()
                .expired_requests += 1;
        }
    }
}

impl HumanDesk {
    /// An empty desk.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Registers a human expert, so its queue shows on the dashboard before its first request.
    pub fn register(&self, expert: &str) {
        self.desk
            .lock()
            .experts
            .entry(expert.to_owned())
            .or_default();
    }

    /// The oldest `limit` waiting states, oldest first.
    pub fn pending(&self, limit: usize) -> Vec<PendingItem> {
        let now = now_ms();
        let d = self.desk.lock();
        d.items
            .iter()
            .take(limit)
            .map(|(&id, i)| PendingItem {
                id,
                expert: i.expert.clone(),
                environment: i.environment.clone(),
                run_id: i.run_id.clone(),
                index: i.index,
                of: i.of,
                state: i.state.clone(),
                observation_space: i.observation_space.clone(),
                action_space: i.action_space.clone(),
                waiting_ms: now.saturating_sub(i.enqueued_ms),
                expires_in_ms: i.deadline_ms.saturating_sub(now),
            })
            .collect()
    }

    /// A person's answer to item `id`. The action must be in the expert's action space; an item
    /// that is gone (labelled by someone else, or its request expired) is NotFound.
    pub fn label(
        &self,
        id: u64,
        action: Action,
        annotator: &str,
    ) -> Result<LabelReceipt, ServiceError> {
        let now = now_ms();
        let mut d = self.desk.lock();
        let item = d.items.get(&id).ok_or_else(|| {
            ServiceError::NotFound(format!(
                "item {id} is not waiting (labelled already, or its request expired)"
            ))
        })?;
        item.action_space.check_action(&action).map_err(|e| {
            ServiceError::InvalidArgument(format!("the action is not in the action space: {e}"))
        })?;
        let item = d.items.remove(&id).expect("looked up above");
        let request = item.request;
        let wait = now.saturating_sub(item.enqueued_ms);
        if item.answer.send(action).is_err() {
            // The request left between the lookup and now (its guard takes the lock too, so
            // only a dropped receiver not yet cleaned up gets here).
            return Err(ServiceError::NotFound(format!(
                "item {id} is not waiting (its request expired)"
            )));
        }
        let e = d.experts.entry(item.expert).or_default();
        e.labelled += 1;
        e.total_wait_ms += wait;
        let a = d.annotators.entry(annotator.to_owned()).or_default();
        a.labels += 1;
        a.last_label_ms = now;
        a.recent.push_back(now);
        while a.recent.front().is_some_and(|t| now - t > RATE_WINDOW_MS) {
            a.recent.pop_front();
        }
        let request_pending = d.items.values().filter(|i| i.request == request).count();
        Ok(LabelReceipt {
            id,
            request_pending,
        })
    }

    /// The dashboard's view.
    pub fn stats(&self) -> HumanStats {
        let now = now_ms();
        let d = self.desk.lock();
        let queues = d
            .experts
            .iter()
            .map(|(name, c)| {
                let waiting: Vec<&Item> = d.items.values().filter(|i| &i.expert == name).collect();
                QueueStats {
                    expert: name.clone(),
                    pending: waiting.len(),
                    oldest_waiting_ms: waiting
                        .iter()
                        .map(|i| now.saturating_sub(i.enqueued_ms))
                        .max()
                        .unwrap_or(0),
                    labelled: c.labelled,
                    expired_requests: c.expired_requests,
                    mean_wait_ms: if c.labelled == 0 {
                        0.0
                    } else {
                        c.total_wait_ms as f64 / c.labelled as f64
                    },
                }
            })
            .collect();
        let annotators = d
            .annotators
            .iter()
            .map(|(name, a)| AnnotatorStats {
                name: name.clone(),
                labels: a.labels,
                labels_last_minute: a
                    .recent
                    .iter()
                    .filter(|&&t| now.saturating_sub(t) <= RATE_WINDOW_MS)
                    .count() as u64,
                last_label_ms: a.last_label_ms,
            })
            .collect();
        HumanStats { queues, annotators }
    }
}

/// An expert whose labels come from people.
#[derive(Debug)]
pub struct HumanExpert {
    name: String,
    environment: Option<String>,
    observation_space: Space,
    action_space: Space,
    deadline: Duration,
    desk: Arc<HumanDesk>,
}

impl HumanExpert {
    /// A human expert answering through `desk`.
    pub fn new(
        name: &str,
        environment: Option<String>,
        observation_space: Space,
        action_space: Space,
        deadline: Duration,
        desk: Arc<HumanDesk>,
    ) -> Self {
        desk.register(name);
        Self {
            name: name.to_owned(),
            environment,
            observation_space,
            action_space,
            deadline,
            desk,
        }
    }

    /// How long a request waits for its labels.
    pub fn deadline(&self) -> Duration {
        self.deadline
    }

    /// Queues the states and waits for every label, or for the deadline.
    pub async fn label(
        &self,
        run_id: &str,
        states: Vec<Vec<f32>>,
    ) -> Result<Vec<Action>, ServiceError> {
        let now = now_ms();
        let deadline_ms = now + self.deadline.as_millis() as u64;
        let of = states.len();
        let (request, receivers) = {
            let mut d = self.desk.desk.lock();
            d.next_request += 1;
            let request = d.next_request;
            let mut receivers = Vec::with_capacity(of);
            for (index, state) in states.into_iter().enumerate() {
                let (tx, rx) = oneshot::channel();
                d.next_id += 1;
                let id = d.next_id;
                d.items.insert(
                    id,
                    Item {
                        expert: self.name.clone(),
                        environment: self.environment.clone(),
                        run_id: run_id.to_owned(),
                        index,
                        of,
                        state,
                        observation_space: self.observation_space.clone(),
                        action_space: self.action_space.clone(),
                        enqueued_ms: now,
                        deadline_ms,
                        request,
                        answer: tx,
                    },
                );
                receivers.push(rx);
            }
            (request, receivers)
        };
        let mut leave = Leave {
            desk: &self.desk,
            request,
            expert: &self.name,
            delivered: false,
        };
        let all = futures::future::join_all(receivers);
        let answers = tokio::time::timeout(self.deadline, all)
            .await
            .map_err(|_| {
                ServiceError::Unavailable(format!(
                    "no annotator labelled all {of} states for human expert {} within {} s; \
                     nothing was charged",
                    self.name,
                    self.deadline.as_secs_f64()
                ))
            })?;
        let actions = answers
            .into_iter()
            .map(|a| a.map_err(|_| ServiceError::Internal("a queued state lost its answer".into())))
            .collect::<Result<Vec<_>, _>>()?;
        leave.delivered = true;
        Ok(actions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expert(desk: &Arc<HumanDesk>, deadline_ms: u64) -> Arc<HumanExpert> {
        Arc::new(HumanExpert::new(
            "people",
            Some("cartpole".into()),
            Space::Box {
                low: vec![f32::NEG_INFINITY; 4],
                high: vec![f32::INFINITY; 4],
            },
            Space::Discrete { n: 2 },
            Duration::from_millis(deadline_ms),
            desk.clone(),
        ))
    }

    #[tokio::test]
    async fn a_request_completes_when_every_state_is_labelled() {
        let desk = HumanDesk::new();
        let people = expert(&desk, 10_000);
        let asking = {
            let people = people.clone();
            tokio::spawn(async move {
                people
                    .label("run_1", vec![vec![0.0; 4], vec![1.0; 4], vec![2.0; 4]])
                    .await
            })
        };
        let mut pending = Vec::new();
        while pending.len() < 3 {
            tokio::task::yield_now().await;
            pending = desk.pending(10);
        }
        assert_eq!(pending[1].state, vec![1.0; 4]);
        assert_eq!((pending[2].index, pending[2].of), (2, 3));
        // A wrong action is refused and the item keeps waiting.
        let e = desk.label(pending[0].id, Action::Discrete(5), "alice");
        assert!(matches!(e, Err(ServiceError::InvalidArgument(_))), "{e:?}");
        for (item, action) in pending.iter().zip([1, 0, 1]) {
            desk.label(
                item.id,
                Action::Discrete(action),
                if action == 0 { "bob" } else { "alice" },
            )
            .unwrap();
        }
        // Labelled once only.
        assert!(matches!(
            desk.label(pending[0].id, Action::Discrete(0), "bob"),
            Err(ServiceError::NotFound(_))
        ));
        let actions = asking.await.unwrap().unwrap();
        assert_eq!(
            actions,
            vec![
                Action::Discrete(1),
                Action::Discrete(0),
                Action::Discrete(1)
            ]
        );
        let stats = desk.stats();
        assert_eq!(stats.queues[0].labelled, 3);
        assert_eq!(stats.queues[0].pending, 0);
        assert_eq!(stats.queues[0].expired_requests, 0);
        let labels: Vec<(String, u64, u64)> = stats
            .annotators
            .iter()
            .map(|a| (a.name.clone(), a.labels, a.labels_last_minute))
            .collect();
        assert_eq!(labels, vec![("alice".into(), 2, 2), ("bob".into(), 1, 1)]);
    }

    #[tokio::test]
    async fn a_request_past_its_deadline_leaves_the_queue_unanswered() {
        let desk = HumanDesk::new();
        let people = expert(&desk, 200);
        let asking = {
            let people = people.clone();
            tokio::spawn(async move { people.label("run_1", vec![vec![0.0; 4]; 2]).await })
        };
        let mut pending = Vec::new();
        while pending.len() < 2 {
            tokio::task::yield_now().await;
            pending = desk.pending(10);
        }
        desk.label(pending[0].id, Action::Discrete(1), "alice")
            .unwrap();
        let e = asking.await.unwrap().unwrap_err();
        assert!(matches!(e, ServiceError::Unavailable(_)), "{e:?}");
        assert!(desk.pending(10).is_empty());
        assert!(matches!(
            desk.label(pending[1].id, Action::Discrete(1), "alice"),
            Err(ServiceError::NotFound(_))
        ));
        let q = &desk.stats().queues[0];
        assert_eq!((q.expired_requests, q.pending, q.labelled), (1, 0, 1));
    }

    #[tokio::test]
    async fn a_caller_that_goes_away_takes_its_states_out_of_the_queue() {
        let desk = HumanDesk::new();
        let people = expert(&desk, 60_000);
        let asking = {
            let people = people.clone();
            tokio::spawn(async move { people.label("run_1", vec![vec![0.0; 4]]).await })
        };
        while desk.pending(10).is_empty() {
            tokio::task::yield_now().await;
        }
        asking.abort();
        let _ = asking.await;
        assert!(desk.pending(10).is_empty());
        assert_eq!(desk.stats().queues[0].expired_requests, 1);
    }
}
