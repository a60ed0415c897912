//! Human experts: an annotate request on a human expert puts its states in the queue of the
//! [`HumanDesk`] and waits, up to the expert's deadline, until people have labelled every one of them
//! on the annotation page. Then the service charges the request as it charges any other (the label
//! is paid when it is given, at the expert's price) and the learner's call returns. A request whose
//! deadline passes, or whose caller goes away, leaves the queue and is charged nothing.
//!
//! People's time is what the desk protects ("bounded human work", docs/reliability.md):
//! - the service holds a request's price in the ledger before it is queued, so no person labels a
//!   request that cannot be paid for;
//! - one account has at most [`DeskLimits::requests_per_account`] requests and
//!   [`DeskLimits::states_per_account`] states waiting (more are refused as rate limited, with the
//!   time until its oldest request gives up as the delay), and a request on a human expert has at
//!   most `limits.max_human_batch` states (checked by the service);
//! - the page is served in turns across accounts (the oldest state of each account in the order of
//!   their oldest states, then the second of each, ...), so a flood from one account does not hide
//!   another's request;
//! - labels given to a request stay with it until it ends, and when it ends unanswered (deadline,
//!   caller gone) they are kept for a retry with the same idempotency key and payload for one more
//!   deadline: the retry asks people only about the states still unlabelled;
//! - every queue operation touches the items it concerns (ordered maps by id, per account and per
//!   expert), never the whole queue.
//!
//! The desk keeps what the dashboard shows: queue length and oldest wait per expert, labels given
//! and requests expired, the mean wait of a label, and per annotator the labels given in total and
//! in the last minute.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::sync::Arc;
use std::time::Duration;

use parking_lot::Mutex;
use serde::{Deserialize, Serialize};
use stagger_core::{Action, Space};
use tokio::sync::oneshot;

use crate::error::ServiceError;

/// Unix milliseconds (the server's clock, never before 1970 here).
fn now_ms() -> u64 {
    u64::try_from(crate::clock::now_ms()).unwrap_or(0)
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

/// How much human work one account may have waiting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct DeskLimits {
    /// Requests of one account waiting at once. Default 4.
    pub requests_per_account: usize,
    /// States of one account waiting at once. Default 64.
    pub states_per_account: usize,
}

impl Default for DeskLimits {
    fn default() -> Self {
        Self {
            requests_per_account: 4,
            states_per_account: 64,
        }
    }
}

/// Who may label what: an annotator's name and the human experts they answer for.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AnnotatorScope {
    /// The annotator's name.
    pub name: String,
    /// The experts they may see and label; `None`: every human expert.
    pub experts: Option<BTreeSet<String>>,
}

impl AnnotatorScope {
    /// An annotator of every human expert.
    pub fn everything(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            experts: None,
        }
    }

    /// Whether they answer for `expert`.
    pub fn allows(&self, expert: &str) -> bool {
        self.experts.as_ref().is_none_or(|e| e.contains(expert))
    }
}

/// The request a batch of states belongs to, as the desk needs it: who pays (the account's
/// bounds and turn), which run asks (shown to people), and the idempotency key and payload hash
/// under which given labels are kept for a retry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelRequest {
    /// The paying account.
    pub account: String,
    /// The run asking.
    pub run_id: String,
    /// The request's idempotency key.
    pub key: String,
    /// The hash of the request's payload.
    pub payload_hash: String,
}

struct Item {
    request: u64,
    index: usize,
    state: Vec<f32>,
    enqueued_ms: u64,
}

/// A request while it waits.
struct Request {
    expert: Arc<ExpertInfo>,
    ask: LabelRequest,
    deadline_ms: u64,
    /// One slot per state: given labels stay here until the request ends.
    answers: Vec<Option<Action>>,
    /// Ids of its items still waiting.
    waiting: BTreeSet<u64>,
    done: Option<oneshot::Sender<Vec<Action>>>,
}

/// What every item of an expert shares.
struct ExpertInfo {
    name: String,
    environment: Option<String>,
    observation_space: Space,
    action_space: Space,
    deadline: Duration,
}

/// Labels of a request that ended unanswered, kept for its retry.
struct Kept {
    key: String,
    payload_hash: String,
    answers: Vec<Option<Action>>,
    until_ms: u64,
}

#[derive(Default)]
struct AccountLoad {
    requests: usize,
    /// Waiting item ids of the account, oldest first (its turn on the page); one per waiting
    /// state, so their number is the account's waiting states.
    items: BTreeSet<u64>,
    kept: Vec<Kept>,
}

#[derive(Default)]
struct ExpertCounters {
    labelled: u64,
    expired_requests: u64,
    total_wait_ms: u64,
    /// Waiting item ids of the expert (its queue length and oldest wait).
    waiting: BTreeSet<u64>,
}

#[derive(Default)]
struct AnnotatorCounters {
    labels: u64,
    recent: VecDeque<u64>,
    last_label_ms: u64,
}

#[derive(Default)]
struct Desk {
    limits: DeskLimits,
    next_id: u64,
    next_request: u64,
    items: BTreeMap<u64, Item>,
    requests: HashMap<u64, Request>,
    accounts: HashMap<String, AccountLoad>,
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

/// Takes a request out of the queue when it ends, however it ends (all labelled, deadline, the
/// caller gone), keeping the labels of an unanswered one for its retry.
struct Leave<'a> {
    desk: &'a HumanDesk,
    request: u64,
    delivered: bool,
}

impl Drop for Leave<'_> {
    fn drop(&mut self) {
        let now = now_ms();
        let mut d = self.desk.desk.lock();
        let d = &mut *d;
        let Some(r) = d.requests.remove(&self.request) else {
            return;
        };
        let counters = d.experts.entry(r.expert.name.clone()).or_default();
        for id in &r.waiting {
            d.items.remove(id);
            counters.waiting.remove(id);
        }
        if !self.delivered {
            counters.expired_requests += 1;
        }
        let Some(load) = d.accounts.get_mut(&r.ask.account) else {
            return;
        };
        for id in &r.waiting {
            load.items.remove(id);
        }
        load.requests -= 1;
        if !self.delivered && r.answers.iter().any(Option::is_some) {
            // At most as many kept as the account may have waiting: the oldest goes first.
            load.kept.retain(|k| k.until_ms > now && k.key != r.ask.key);
            if load.kept.len() >= d.limits.requests_per_account.max(1) {
                load.kept.remove(0);
            }
            load.kept.push(Kept {
                key: r.ask.key.clone(),
                payload_hash: r.ask.payload_hash.clone(),
                answers: r.answers,
                until_ms: now + r.expert.deadline.as_millis() as u64,
            });
        }
        if load.requests == 0 && load.kept.is_empty() {
            d.accounts.remove(&r.ask.account);
        }
    }
}

impl HumanDesk {
    /// An empty desk with the default limits.
    pub fn new() -> Arc<Self> {
        Self::with_limits(DeskLimits::default())
    }

    /// An empty desk with these limits.
    pub fn with_limits(limits: DeskLimits) -> Arc<Self> {
        Arc::new(Self {
            desk: Mutex::new(Desk {
                limits,
                ..Desk::default()
            }),
        })
    }

    /// Registers a human expert, so its queue shows on the dashboard before its first request.
    pub fn register(&self, expert: &str) {
        self.desk
            .lock()
            .experts
            .entry(expert.to_owned())
            .or_default();
    }

    /// At most `limit` waiting states that `scope` may label, in turns across accounts: the
    /// oldest state of each account (accounts in the order of their oldest state), then the
    /// second of each, and so on.
    pub fn pending(&self, limit: usize, scope: &AnnotatorScope) -> Vec<PendingItem> {
        let now = now_ms();
        let d = self.desk.lock();
        let allowed = |id: &&u64| {
            d.items
                .get(*id)
                .and_then(|i| d.requests.get(&i.request))
                .is_some_and(|r| scope.allows(&r.expert.name))
        };
        let mut turns: Vec<_> = d
            .accounts
            .values()
            .map(|a| a.items.iter().filter(allowed).peekable())
            .collect();
        turns.retain_mut(|t| t.peek().is_some());
        turns.sort_by_key(|t| t.clone().next().copied());
        let mut out = Vec::with_capacity(limit.min(d.items.len()));
        while out.len() < limit && !turns.is_empty() {
            turns.retain_mut(|t| {
                if out.len() >= limit {
                    return true;
                }
                match t.next() {
                    Some(&id) => {
                        out.push(id);
                        t.peek().is_some()
                    }
                    None => false,
                }
            });
        }
        out.into_iter()
            .filter_map(|id| {
                let item = d.items.get(&id)?;
                let r = d.requests.get(&item.request)?;
                Some(PendingItem {
                    id,
                    expert: r.expert.name.clone(),
                    environment: r.expert.environment.clone(),
                    run_id: r.ask.run_id.clone(),
                    index: item.index,
                    of: r.answers.len(),
                    state: item.state.clone(),
                    observation_space: r.expert.observation_space.clone(),
                    action_space: r.expert.action_space.clone(),
                    waiting_ms: now.saturating_sub(item.enqueued_ms),
                    expires_in_ms: r.deadline_ms.saturating_sub(now),
                })
            })
            .collect()
    }

    /// A person's answer to item `id`. The action must be in the expert's action space; an item
    /// that is gone (labelled by someone else, or its request expired), or of an expert the
    /// annotator does not answer for, is NotFound.
    pub fn label(
        &self,
        id: u64,
        action: Action,
        scope: &AnnotatorScope,
    ) -> Result<LabelReceipt, ServiceError> {
        let now = now_ms();
        let mut d = self.desk.lock();
        let d = &mut *d;
        let gone = || {
            ServiceError::NotFound(format!(
                "item {id} is not waiting (labelled already, or its request expired)"
            ))
        };
        let request_id = d.items.get(&id).ok_or_else(gone)?.request;
        let r = d.requests.get_mut(&request_id).ok_or_else(gone)?;
        if !scope.allows(&r.expert.name) {
            // Said as for an item that is not there: an annotator learns nothing of experts
            // they do not answer for.
            return Err(gone());
        }
        r.expert.action_space.check_action(&action).map_err(|e| {
            ServiceError::InvalidArgument(format!("the action is not in the action space: {e}"))
        })?;
        let item = d.items.remove(&id).expect("looked up above");
        r.waiting.remove(&id);
        r.answers[item.index] = Some(action);
        let request_pending = r.waiting.len();
        if request_pending == 0
            && let Some(done) = r.done.take()
        {
            let answers = r.answers.iter().flatten().cloned().collect();
            // A receiver already gone is a request ending now: its guard cleans up.
            let _ = done.send(answers);
        }
        let wait = now.saturating_sub(item.enqueued_ms);
        if let Some(load) = d.accounts.get_mut(&r.ask.account) {
            load.items.remove(&id);
        }
        let e = d.experts.entry(r.expert.name.clone()).or_default();
        e.waiting.remove(&id);
        e.labelled += 1;
        e.total_wait_ms += wait;
        let a = d.annotators.entry(scope.name.clone()).or_default();
        a.labels += 1;
        a.last_label_ms = now;
        a.recent.push_back(now);
        while a.recent.front().is_some_and(|t| now - t > RATE_WINDOW_MS) {
            a.recent.pop_front();
        }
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
            .map(|(name, c)| QueueStats {
                expert: name.clone(),
                pending: c.waiting.len(),
                oldest_waiting_ms: c
                    .waiting
                    .first()
                    .and_then(|id| d.items.get(id))
                    .map_or(0, |i| now.saturating_sub(i.enqueued_ms)),
                labelled: c.labelled,
                expired_requests: c.expired_requests,
                mean_wait_ms: if c.labelled == 0 {
                    0.0
                } else {
                    c.total_wait_ms as f64 / c.labelled as f64
                },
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

    /// Queues a request's states (those without a kept label) and returns its id, the receiver of
    /// its answers, or the answers themselves when kept labels cover every state.
    fn enter(
        &self,
        expert: &Arc<ExpertInfo>,
        ask: &LabelRequest,
        states: Vec<Vec<f32>>,
    ) -> Result<Entered, ServiceError> {
        let now = now_ms();
        let mut d = self.desk.lock();
        let d = &mut *d;
        let limits = d.limits;
        let of = states.len();
        let load = d.accounts.entry(ask.account.clone()).or_default();
        load.kept.retain(|k| k.until_ms > now);
        let mut answers = vec![None; of];
        if let Some(at) = load
            .kept
            .iter()
            .position(|k| k.key == ask.key && k.payload_hash == ask.payload_hash)
        {
            let kept = load.kept.remove(at);
            if kept.answers.len() == of {
                answers = kept.answers;
            }
        }
        let missing: Vec<usize> = (0..of).filter(|&i| answers[i].is_none()).collect();
        if missing.is_empty() {
            return Ok(Entered::Answered(answers.into_iter().flatten().collect()));
        }
        if load.requests + 1 > limits.requests_per_account
            || load.items.len() + missing.len() > limits.states_per_account
        {
            let retry_after_ms = load
                .items
                .first()
                .and_then(|id| d.items.get(id))
                .and_then(|i| d.requests.get(&i.request))
                .map_or(1_000, |r| r.deadline_ms.saturating_sub(now).max(1));
            let what = format!(
                "the account has {} requests and {} states waiting for people (at most {} and \
                 {}); this request adds {} states",
                load.requests,
                load.items.len(),
                limits.requests_per_account,
                limits.states_per_account,
                missing.len()
            );
            if load.requests == 0 && load.kept.is_empty() {
                d.accounts.remove(&ask.account);
            }
            return Err(ServiceError::RateLimited {
                what,
                retry_after_ms,
            });
        }
        d.next_request += 1;
        let request = d.next_request;
        let (tx, rx) = oneshot::channel();
        let mut waiting = BTreeSet::new();
        let counters = d.experts.entry(expert.name.clone()).or_default();
        let mut states: Vec<Option<Vec<f32>>> = states.into_iter().map(Some).collect();
        for index in missing {
            d.next_id += 1;
            let id = d.next_id;
            let state = states[index].take().expect("each state once");
            d.items.insert(
                id,
                Item {
                    request,
                    index,
                    state,
                    enqueued_ms: now,
                },
            );
            waiting.insert(id);
            counters.waiting.insert(id);
            load.items.insert(id);
        }
        load.requests += 1;
        d.requests.insert(
            request,
            Request {
                expert: expert.clone(),
                ask: ask.clone(),
                deadline_ms: now + expert.deadline.as_millis() as u64,
                answers,
                waiting,
                done: Some(tx),
            },
        );
        Ok(Entered::Queued(request, rx))
    }
}

/// How a request entered the desk.
enum Entered {
    /// Kept labels of an earlier attempt answer every state.
    Answered(Vec<Action>),
    /// Queued: its id and the receiver of its answers.
    Queued(u64, oneshot::Receiver<Vec<Action>>),
}

/// An expert whose labels come from people.
pub struct HumanExpert {
    info: Arc<ExpertInfo>,
    desk: Arc<HumanDesk>,
}

impl std::fmt::Debug for HumanExpert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HumanExpert")
            .field("name", &self.info.name)
            .finish_non_exhaustive()
    }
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
            info: Arc::new(ExpertInfo {
                name: name.to_owned(),
                environment,
                observation_space,
                action_space,
                deadline,
            }),
            desk,
        }
    }

    /// How long a request waits for its labels.
    pub fn deadline(&self) -> Duration {
        self.info.deadline
    }

    /// Queues the states and waits for every label, or for the deadline.
    pub async fn label(
        &self,
        ask: &LabelRequest,
        states: Vec<Vec<f32>>,
    ) -> Result<Vec<Action>, ServiceError> {
        let of = states.len();
        let (request, answers) = match self.desk.enter(&self.info, ask, states)? {
            Entered::Answered(actions) => return Ok(actions),
            Entered::Queued(request, rx) => (request, rx),
        };
        let mut leave = Leave {
            desk: &self.desk,
            request,
            delivered: false,
        };
        let actions = tokio::time::timeout(self.info.deadline, answers)
            .await
            .map_err(|_| {
                ServiceError::Unavailable(format!(
                    "no annotator labelled all {of} states for human expert {} within {} s; \
                     nothing was charged (the labels given are kept for a retry with the same \
                     idempotency key)",
                    self.info.name,
                    self.info.deadline.as_secs_f64()
                ))
            })?
            .map_err(|_| ServiceError::Internal("a queued request lost its answers".into()))?;
        leave.delivered = true;
        Ok(actions)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expert_on(desk: &Arc<HumanDesk>, name: &str, deadline_ms: u64) -> Arc<HumanExpert> {
        Arc::new(HumanExpert::new(
            name,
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

    fn expert(desk: &Arc<HumanDesk>, deadline_ms: u64) -> Arc<HumanExpert> {
        expert_on(desk, "people", deadline_ms)
    }

    fn ask(account: &str, key: &str) -> LabelRequest {
        LabelRequest {
            account: account.into(),
            run_id: format!("run_{account}"),
            key: key.into(),
            payload_hash: format!("hash of {key}"),
        }
    }

    fn anyone() -> AnnotatorScope {
        AnnotatorScope::everything("alice")
    }

    /// Starts a request in the background and waits until `n` states wait in all.
    async fn asking(
        desk: &Arc<HumanDesk>,
        people: &Arc<HumanExpert>,
        ask: LabelRequest,
        states: Vec<Vec<f32>>,
        n: usize,
    ) -> tokio::task::JoinHandle<Result<Vec<Action>, ServiceError>> {
        let people = people.clone();
        let task = tokio::spawn(async move { people.label(&ask, states).await });
        while desk.pending(usize::MAX, &anyone()).len() < n {
            tokio::task::yield_now().await;
        }
        task
    }

    #[tokio::test]
    async fn a_request_completes_when_every_state_is_labelled() {
        let desk = HumanDesk::new();
        let people = expert(&desk, 10_000);
        let states = vec![vec![0.0; 4], vec![1.0; 4], vec![2.0; 4]];
        let asking = asking(&desk, &people, ask("a", "k"), states, 3).await;
        let pending = desk.pending(10, &anyone());
        assert_eq!(pending[1].state, vec![1.0; 4]);
        assert_eq!((pending[2].index, pending[2].of), (2, 3));
        assert_eq!(pending[0].run_id, "run_a");
        // A wrong action is refused and the item keeps waiting.
        let e = desk.label(pending[0].id, Action::Discrete(5), &anyone());
        assert!(matches!(e, Err(ServiceError::InvalidArgument(_))), "{e:?}");
        for (item, action) in pending.iter().zip([1, 0, 1]) {
            let who = AnnotatorScope::everything(if action == 0 { "bob" } else { "alice" });
            desk.label(item.id, Action::Discrete(action), &who).unwrap();
        }
        // Labelled once only.
        assert!(matches!(
            desk.label(pending[0].id, Action::Discrete(0), &anyone()),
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
        assert!(desk.desk.lock().accounts.is_empty());
    }

    #[tokio::test]
    async fn a_request_past_its_deadline_leaves_the_queue_and_a_retry_keeps_its_labels() {
        let desk = HumanDesk::new();
        let people = expert(&desk, 400);
        let states = vec![vec![0.0; 4], vec![1.0; 4]];
        let first = asking(&desk, &people, ask("a", "k"), states.clone(), 2).await;
        let pending = desk.pending(10, &anyone());
        desk.label(pending[0].id, Action::Discrete(1), &anyone())
            .unwrap();
        let e = first.await.unwrap().unwrap_err();
        assert!(matches!(e, ServiceError::Unavailable(_)), "{e:?}");
        assert!(desk.pending(10, &anyone()).is_empty());
        assert!(matches!(
            desk.label(pending[1].id, Action::Discrete(1), &anyone()),
            Err(ServiceError::NotFound(_))
        ));
        let q = &desk.stats().queues[0];
        assert_eq!((q.expired_requests, q.pending, q.labelled), (1, 0, 1));

        // Another payload under the key does not get the kept label.
        let mut other = ask("a", "k");
        other.payload_hash = "another".into();
        let task = asking(&desk, &people, other, states.clone(), 2).await;
        assert_eq!(desk.pending(10, &anyone()).len(), 2);
        task.abort();
        let _ = task.await;
        // The retry with the same key and payload asks only about the state left.
        let retry = asking(&desk, &people, ask("a", "k"), states, 1).await;
        let left = desk.pending(10, &anyone());
        assert_eq!((left.len(), left[0].index, left[0].state[0]), (1, 1, 1.0));
        desk.label(left[0].id, Action::Discrete(0), &anyone())
            .unwrap();
        let actions = retry.await.unwrap().unwrap();
        assert_eq!(actions, vec![Action::Discrete(1), Action::Discrete(0)]);
    }

    #[tokio::test]
    async fn a_caller_that_goes_away_takes_its_states_out_of_the_queue() {
        let desk = HumanDesk::new();
        let people = expert(&desk, 60_000);
        let task = asking(&desk, &people, ask("a", "k"), vec![vec![0.0; 4]], 1).await;
        task.abort();
        let _ = task.await;
        assert!(desk.pending(10, &anyone()).is_empty());
        assert_eq!(desk.stats().queues[0].expired_requests, 1);
        assert!(desk.desk.lock().items.is_empty());
    }

    #[tokio::test]
    async fn an_account_is_bounded_and_accounts_take_turns() {
        let desk = HumanDesk::with_limits(DeskLimits {
            requests_per_account: 2,
            states_per_account: 5,
        });
        let people = expert(&desk, 60_000);
        let big = asking(&desk, &people, ask("flood", "1"), vec![vec![0.0; 4]; 4], 4).await;
        // Over the states bound, then over the requests bound: refused at once.
        let e = people
            .label(&ask("flood", "2"), vec![vec![0.0; 4]; 2])
            .await
            .unwrap_err();
        assert!(
            matches!(&e, ServiceError::RateLimited { what, retry_after_ms }
                if what.contains("4 states waiting") && *retry_after_ms > 50_000),
            "{e:?}"
        );
        let small = asking(&desk, &people, ask("flood", "3"), vec![vec![0.0; 4]], 5).await;
        let e = people
            .label(&ask("flood", "4"), vec![vec![0.0; 4]])
            .await
            .unwrap_err();
        assert!(matches!(e, ServiceError::RateLimited { .. }), "{e:?}");
        // A second account's state comes second on the page, not sixth.
        let other = asking(&desk, &people, ask("b", "1"), vec![vec![9.0; 4]], 6).await;
        let page = desk.pending(3, &anyone());
        let runs: Vec<&str> = page.iter().map(|p| p.run_id.as_str()).collect();
        assert_eq!(runs, ["run_flood", "run_b", "run_flood"]);
        desk.label(page[1].id, Action::Discrete(1), &anyone())
            .unwrap();
        assert_eq!(other.await.unwrap().unwrap(), vec![Action::Discrete(1)]);
        for t in [big, small] {
            t.abort();
            let _ = t.await;
        }
        let d = desk.desk.lock();
        assert!(d.items.is_empty() && d.requests.is_empty() && d.accounts.is_empty());
    }

    #[tokio::test]
    async fn an_annotator_sees_and_labels_only_their_experts() {
        let desk = HumanDesk::new();
        let mine = expert_on(&desk, "mine", 60_000);
        let theirs = expert_on(&desk, "theirs", 60_000);
        let a = asking(&desk, &theirs, ask("a", "1"), vec![vec![0.0; 4]], 1).await;
        let b = asking(&desk, &mine, ask("a", "2"), vec![vec![1.0; 4]], 2).await;
        let scoped = AnnotatorScope {
            name: "carol".into(),
            experts: Some(["mine".to_owned()].into()),
        };
        let seen = desk.pending(10, &scoped);
        assert_eq!(seen.len(), 1);
        assert_eq!(seen[0].expert, "mine");
        let hidden = desk.pending(10, &anyone());
        let theirs_id = hidden.iter().find(|p| p.expert == "theirs").unwrap().id;
        assert!(matches!(
            desk.label(theirs_id, Action::Discrete(0), &scoped),
            Err(ServiceError::NotFound(_))
        ));
        desk.label(seen[0].id, Action::Discrete(0), &scoped)
            .unwrap();
        assert_eq!(b.await.unwrap().unwrap(), vec![Action::Discrete(0)]);
        a.abort();
        let _ = a.await;
    }
}
