//! The annotation page's JSON endpoints under `/v1/human` (signed in with an annotator's key) and
//! the human experts' counters under `/v1/dashboard/human` (admin key).

use axum::Json;
use axum::extract::State;
use serde::{Deserialize, Serialize};
use stagger_core::Action;
use utoipa::{IntoParams, ToSchema};

use super::api::ApiResult;
use super::extract::{Annotator, Auth, Body, Path, Query};
use super::openapi::{Authenticated, JsonBody};
use super::schema::ErrorBody;
use crate::experts::human::{HumanStats, LabelReceipt, PendingItem};
use crate::state::AppState;

/// Query of the waiting states.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct QueueParams {
    /// Most states to return, in turns across accounts (1 to 100, default 20; others are taken
    /// as the nearest of those).
    #[param(maximum = 18446744073709551615_usize)]
    pub limit: Option<usize>,
}

/// The waiting states, and who is asking.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
pub struct HumanQueue {
    /// The signed-in annotator.
    pub annotator: String,
    /// Waiting states of the experts the annotator answers for, in turns across the accounts
    /// that asked (each account's oldest first).
    pub items: Vec<PendingItem>,
}

/// A person's answer.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GiveLabel {
    /// The action: an integer for a discrete action space, a list of numbers for a box.
    pub action: Action,
}

/// The states waiting for a person, in turns across accounts.
#[utoipa::path(get, path = "/human/queue", tag = "human",
    params(QueueParams),
    responses(
        (status = 200, description = "The waiting states", body = HumanQueue),
        (status = 400, description = "Malformed query", body = ErrorBody),
        (status = 401, description = "Not an annotator's key", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn queue(
    State(s): State<AppState>,
    Annotator(annotator): Annotator,
    Query(q): Query<QueueParams>,
) -> ApiResult<HumanQueue> {
    Ok(Json(HumanQueue {
        items: s.service.human_queue(&annotator, q.limit.unwrap_or(20)),
        annotator: annotator.name,
    }))
}

/// Labels one waiting state. Its request is charged when its last state is labelled.
#[utoipa::path(post, path = "/human/items/{id}/label", tag = "human",
    params(("id" = u64, Path, description = "The waiting state's id",
        maximum = 18446744073709551615_u64)),
    request_body = GiveLabel,
    responses(
        JsonBody,
        (status = 200, description = "Labelled", body = LabelReceipt),
        (status = 400, description = "Malformed body or id, or the action is not in the action space", body = ErrorBody),
        (status = 401, description = "Not an annotator's key", body = ErrorBody),
        (status = 404, description = "Not waiting (labelled already, or expired)", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn label(
    State(s): State<AppState>,
    Annotator(annotator): Annotator,
    Path(id): Path<u64>,
    Body(body): Body<GiveLabel>,
) -> ApiResult<LabelReceipt> {
    Ok(Json(s.service.give_label(&annotator, id, body.action)?))
}

/// The human experts' queues (length, oldest wait, labels, expired requests, mean wait) and each
/// annotator's labels in total and in the last minute.
#[utoipa::path(get, path = "/dashboard/human", tag = "dashboard",
    responses(
        Authenticated,
        (status = 200, description = "Queues and annotators", body = HumanStats),
        (status = 403, description = "Not the admin key", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn stats(State(s): State<AppState>, Auth(caller): Auth) -> ApiResult<HumanStats> {
    Ok(Json(s.service.human_stats(&caller)?))
}
