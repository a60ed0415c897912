//! The `/v1` JSON API: the operations of the gRPC `Annotation` and `Admin` services, over the same
//! [`crate::Service`] with the same semantics. Every handler authenticates, calls the service and
//! returns its result as JSON; errors map in `error.rs`.
//!
//! Idempotency: the key travels in the JSON body (`idempotency_key`), as in the gRPC messages, so a
//! request is self-contained and a retry resends the same body.

use axum::Json;
use axum::extract::State;

use super::error::ApiError;
use super::extract::{Auth, Body, Path};
use super::openapi::{Authenticated, JsonBody};
use super::schema::{AccountList, AnnotateBody, DemonstrateBody, ErrorBody, TopUpBody};
use crate::service::{
    AccountView, AnnotateParams, Annotation, CatalogView, CreatedAccount, DemonstrateParams,
    Demonstration, NewAccountParams, OpenRun, RunView, UsageView,
};
use crate::state::AppState;

/// Result of a JSON handler.
pub type ApiResult<T> = Result<Json<T>, ApiError>;

/// Lists the experts and environments, with their spaces and default prices.
#[utoipa::path(get, path = "/catalog", tag = "annotation",
    responses(
        Authenticated,
        (status = 200, description = "The catalogue", body = CatalogView),
    ),
    security(("bearer" = [])))]
pub async fn catalog(State(s): State<AppState>, Auth(_caller): Auth) -> ApiResult<CatalogView> {
    Ok(Json(s.service.catalog().await))
}

/// Opens a run of the calling account; its prices are fixed now.
#[utoipa::path(post, path = "/runs", tag = "annotation",
    request_body = OpenRun,
    responses(
        Authenticated, JsonBody,
        (status = 200, description = "The new run", body = RunView),
        (status = 400, description = "Malformed body or expert/environment mismatch", body = ErrorBody),
        (status = 403, description = "The admin key has no account", body = ErrorBody),
        (status = 404, description = "Unknown expert or environment", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn open_run(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Body(body): Body<OpenRun>,
) -> ApiResult<RunView> {
    Ok(Json(s.service.open_run(&caller, body).await?))
}

/// One run with its usage (an account reads its own, the admin any).
#[utoipa::path(get, path = "/runs/{run_id}", tag = "annotation",
    params(("run_id" = String, Path, description = "Run identifier")),
    responses(
        Authenticated,
        (status = 200, description = "The run", body = RunView),
        (status = 403, description = "Another account's run", body = ErrorBody),
        (status = 404, description = "Unknown run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn get_run(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(run_id): Path<String>,
) -> ApiResult<RunView> {
    Ok(Json(s.service.get_run(&caller, &run_id).await?))
}

/// Closes a run; later charges on it are refused (replays still work).
#[utoipa::path(post, path = "/runs/{run_id}/close", tag = "annotation",
    params(("run_id" = String, Path, description = "Run identifier")),
    responses(
        Authenticated,
        (status = 200, description = "The closed run", body = RunView),
        (status = 403, description = "Another account's run", body = ErrorBody),
        (status = 404, description = "Unknown run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn close_run(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(run_id): Path<String>,
) -> ApiResult<RunView> {
    Ok(Json(s.service.close_run(&caller, &run_id).await?))
}

/// Offline demonstrations: the server rolls the run's expert out for `episodes` seeded episodes,
/// charges every delivered state at the offline price, commits, and returns all trajectories.
#[utoipa::path(post, path = "/runs/{run_id}/demonstrate", tag = "annotation",
    params(("run_id" = String, Path, description = "Run identifier")),
    request_body = DemonstrateBody,
    responses(
        Authenticated, JsonBody,
        (status = 200, description = "The trajectories (charged, or replayed)", body = Demonstration),
        (status = 400, description = "Malformed body, or an expert that does not demonstrate (no environment, or answered by people or a worker)", body = ErrorBody),
        (status = 402, description = "Over budget; nothing charged", body = ErrorBody),
        (status = 403, description = "Another account's run", body = ErrorBody),
        (status = 404, description = "Unknown run", body = ErrorBody),
        (status = 409, description = "Same key in flight, or run closed", body = ErrorBody),
        (status = 422, description = "Key reused with another payload", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn demonstrate(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(run_id): Path<String>,
    Body(body): Body<DemonstrateBody>,
) -> ApiResult<Demonstration> {
    let params = DemonstrateParams {
        run_id,
        idempotency_key: body.idempotency_key,
        episodes: body.episodes,
        seed: body.seed,
        mode: body.mode,
    };
    Ok(Json(s.service.demonstrate(&caller, params).await?))
}

/// Interactive annotation: expert actions for a batch of states, each charged at the run's
/// interactive price, committed before the labels are sent.
#[utoipa::path(post, path = "/runs/{run_id}/annotate", tag = "annotation",
    params(("run_id" = String, Path, description = "Run identifier")),
    request_body = AnnotateBody,
    responses(
        Authenticated, JsonBody,
        (status = 200, description = "One action per state (charged, or replayed)", body = Annotation),
        (status = 400, description = "Malformed body, or a state outside the run's expert's observation space", body = ErrorBody),
        (status = 402, description = "Over budget; nothing charged", body = ErrorBody),
        (status = 403, description = "Another account's run", body = ErrorBody),
        (status = 404, description = "Unknown run", body = ErrorBody),
        (status = 409, description = "Same key in flight, or run closed", body = ErrorBody),
        (status = 413, description = "Batch over `limits.max_batch`, or body over the limit", body = ErrorBody),
        (status = 422, description = "Key reused with another payload", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn annotate(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(run_id): Path<String>,
    Body(body): Body<AnnotateBody>,
) -> ApiResult<Annotation> {
    let max = s.config.limits.max_batch;
    if body.states.len() > max {
        return Err(ApiError::too_large(format!(
            "batch of {} states exceeds the limit of {max}",
            body.states.len()
        )));
    }
    let params = AnnotateParams {
        run_id,
        idempotency_key: body.idempotency_key,
        states: body.states,
    };
    Ok(Json(s.service.annotate(&caller, params).await?))
}

/// Usage of one run.
#[utoipa::path(get, path = "/runs/{run_id}/usage", tag = "annotation",
    params(("run_id" = String, Path, description = "Run identifier")),
    responses(
        Authenticated,
        (status = 200, description = "Spending of the run", body = UsageView),
        (status = 403, description = "Another account's run", body = ErrorBody),
        (status = 404, description = "Unknown run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn run_usage(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(run_id): Path<String>,
) -> ApiResult<UsageView> {
    Ok(Json(s.service.usage(&caller, Some(&run_id)).await?))
}

/// Usage of the calling account.
#[utoipa::path(get, path = "/usage", tag = "annotation",
    responses(
        Authenticated,
        (status = 200, description = "Spending of the account", body = UsageView),
        (status = 403, description = "The admin key has no account", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn account_usage(State(s): State<AppState>, Auth(caller): Auth) -> ApiResult<UsageView> {
    Ok(Json(s.service.usage(&caller, None).await?))
}

/// Creates an account (admin key); its API key is returned once.
#[utoipa::path(post, path = "/admin/accounts", tag = "admin",
    request_body = NewAccountParams,
    responses(
        Authenticated, JsonBody,
        (status = 200, description = "The account and its key", body = CreatedAccount),
        (status = 400, description = "Malformed body", body = ErrorBody),
        (status = 403, description = "Not the admin key", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn create_account(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Body(body): Body<NewAccountParams>,
) -> ApiResult<CreatedAccount> {
    Ok(Json(s.service.create_account(&caller, body).await?))
}

/// Lists every account (admin key).
#[utoipa::path(get, path = "/admin/accounts", tag = "admin",
    responses(
        Authenticated,
        (status = 200, description = "All accounts", body = AccountList),
        (status = 403, description = "Not the admin key", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn list_accounts(
    State(s): State<AppState>,
    Auth(caller): Auth,
) -> ApiResult<AccountList> {
    let accounts = s.service.list_accounts(&caller).await?;
    Ok(Json(AccountList { accounts }))
}

/// Adds credits to an account (admin key); a non-empty idempotency key applies it once.
#[utoipa::path(post, path = "/admin/accounts/{account_id}/top-up", tag = "admin",
    params(("account_id" = String, Path, description = "Account identifier")),
    request_body = TopUpBody,
    responses(
        Authenticated, JsonBody,
        (status = 200, description = "The account after the top-up", body = AccountView),
        (status = 400, description = "Malformed body, or a budget that would pass 2^63 - 1", body = ErrorBody),
        (status = 403, description = "Not the admin key", body = ErrorBody),
        (status = 404, description = "Unknown account", body = ErrorBody),
        (status = 422, description = "Key used before with another amount", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn top_up(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(account_id): Path<String>,
    Body(body): Body<TopUpBody>,
) -> ApiResult<AccountView> {
    let a = s
        .service
        .top_up(&caller, &account_id, body.amount, &body.idempotency_key)
        .await?;
    Ok(Json(a))
}
