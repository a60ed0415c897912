//! Read-only dashboard endpoints under `/v1/dashboard`, every number computed from the ledger's
//! charges (no counter kept on the side can drift from them). An account key sees its own account
//! and runs; the admin key sees all.

use axum::Json;
use axum::extract::State;
use serde::Deserialize;
use utoipa::IntoParams;

use super::api::ApiResult;
use super::error::ApiError;
use super::extract::{Auth, Path, Query};
use super::schema::{AccountSummaries, ErrorBody};
use crate::service::{
    AccountSummary, Caller, EntriesPage, EntryOrder, PageQuery, RunView, RunsPage, RunsQuery,
    SeriesQuery, SpendingSeries,
};
use crate::state::AppState;

/// Account summaries: every account for the admin key, the caller's own for an account key.
#[utoipa::path(get, path = "/dashboard/accounts", tag = "dashboard",
    responses(
        (status = 200, description = "Account summaries", body = AccountSummaries),
        (status = 401, description = "Missing or unknown key", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn accounts(
    State(s): State<AppState>,
    Auth(caller): Auth,
) -> ApiResult<AccountSummaries> {
    let ids = match &caller {
        Caller::Account(id) => vec![id.clone()],
        Caller::Admin => s
            .service
            .list_accounts(&caller)
            .await?
            .into_iter()
            .map(|a| a.account_id)
            .collect(),
    };
    let mut accounts = Vec::with_capacity(ids.len());
    for id in ids {
        accounts.push(s.service.account_summary(&caller, &id).await?);
    }
    Ok(Json(AccountSummaries { accounts }))
}

/// One account: budget, spent, remaining, counts and cost by kind, run counts.
#[utoipa::path(get, path = "/dashboard/accounts/{account_id}", tag = "dashboard",
    params(("account_id" = String, Path, description = "Account identifier")),
    responses(
        (status = 200, description = "The account summary", body = AccountSummary),
        (status = 401, description = "Missing or unknown key", body = ErrorBody),
        (status = 403, description = "Another account", body = ErrorBody),
        (status = 404, description = "Unknown account", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn account(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(account_id): Path<String>,
) -> ApiResult<AccountSummary> {
    Ok(Json(s.service.account_summary(&caller, &account_id).await?))
}

/// Query of the runs of an account.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct RunsParams {
    /// Page size, 1 to 1000 (default 100).
    pub limit: Option<u32>,
    /// Cursor: the `next_after` of the previous page (the runs after that run).
    pub after: Option<String>,
}

/// One page of the runs of an account with their usage, oldest first; follow `next_after` until
/// it is `null`.
#[utoipa::path(get, path = "/dashboard/accounts/{account_id}/runs", tag = "dashboard",
    params(("account_id" = String, Path, description = "Account identifier"), RunsParams),
    responses(
        (status = 200, description = "A page of the account's runs", body = RunsPage),
        (status = 400, description = "Bad limit or cursor", body = ErrorBody),
        (status = 401, description = "Missing or unknown key", body = ErrorBody),
        (status = 403, description = "Another account", body = ErrorBody),
        (status = 404, description = "Unknown account", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn account_runs(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(account_id): Path<String>,
    Query(q): Query<RunsParams>,
) -> ApiResult<RunsPage> {
    let page = RunsQuery {
        after: q.after,
        limit: q.limit,
    };
    Ok(Json(s.service.list_runs(&caller, &account_id, page).await?))
}

/// One run: expert, environment, prices, budget, spent, remaining, counts and cost by kind.
#[utoipa::path(get, path = "/dashboard/runs/{run_id}", tag = "dashboard",
    params(("run_id" = String, Path, description = "Run identifier")),
    responses(
        (status = 200, description = "The run summary", body = RunView),
        (status = 401, description = "Missing or unknown key", body = ErrorBody),
        (status = 403, description = "Another account's run", body = ErrorBody),
        (status = 404, description = "Unknown run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn run(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(run_id): Path<String>,
) -> ApiResult<RunView> {
    Ok(Json(s.service.run_summary(&caller, &run_id).await?))
}

/// Query of the ledger entries of a run.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct EntriesParams {
    /// Page size, 1 to 1000 (default 100).
    pub limit: Option<u32>,
    /// `oldest` (default) or `newest` first.
    pub order: Option<EntryOrder>,
    /// Oldest first: the `next_after` of the previous page (entries with a larger `entry_id`).
    pub after: Option<u64>,
    /// Newest first: the `next_before` of the previous page (entries with a smaller `entry_id`).
    pub before: Option<u64>,
}

/// One page of a run's ledger entries, oldest first (follow `next_after` until it is `null`) or,
/// with `order=newest`, newest first (follow `next_before`).
#[utoipa::path(get, path = "/dashboard/runs/{run_id}/entries", tag = "dashboard",
    params(("run_id" = String, Path, description = "Run identifier"), EntriesParams),
    responses(
        (status = 200, description = "A page of entries", body = EntriesPage),
        (status = 400, description = "Bad limit or cursor", body = ErrorBody),
        (status = 401, description = "Missing or unknown key", body = ErrorBody),
        (status = 403, description = "Another account's run", body = ErrorBody),
        (status = 404, description = "Unknown run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn run_entries(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(run_id): Path<String>,
    Query(q): Query<EntriesParams>,
) -> ApiResult<EntriesPage> {
    let page = PageQuery {
        after: q.after,
        before: q.before,
        limit: q.limit,
        order: q.order.unwrap_or_default(),
    };
    Ok(Json(
        s.service.ledger_entries(&caller, &run_id, page).await?,
    ))
}

/// Query of the spending time series.
#[derive(Debug, Clone, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct SeriesParams {
    /// Account (default: the caller's; the admin gives `account_id` or `run_id`).
    pub account_id: Option<String>,
    /// Restrict to one run.
    pub run_id: Option<String>,
    /// Bucket width: a number with a unit `ms`, `s`, `m`, `h` or `d` (`60s`, `5m`), or bare
    /// milliseconds. Default `60s`.
    pub bucket: Option<String>,
    /// Start, Unix milliseconds, inclusive.
    pub from_ms: Option<i64>,
    /// End, Unix milliseconds, exclusive.
    pub to_ms: Option<i64>,
}

/// Spending of an account or a run over time, in buckets (non-empty buckets only, oldest first).
#[utoipa::path(get, path = "/dashboard/series", tag = "dashboard",
    params(SeriesParams),
    responses(
        (status = 200, description = "The series", body = SpendingSeries),
        (status = 400, description = "Bad bucket or range", body = ErrorBody),
        (status = 401, description = "Missing or unknown key", body = ErrorBody),
        (status = 403, description = "Another account", body = ErrorBody),
        (status = 404, description = "Unknown run", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn series(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Query(q): Query<SeriesParams>,
) -> ApiResult<SpendingSeries> {
    let bucket_ms = q.bucket.as_deref().map(parse_bucket).transpose()?;
    let query = SeriesQuery {
        account_id: q.account_id,
        run_id: q.run_id,
        bucket_ms,
        from_ms: q.from_ms,
        to_ms: q.to_ms,
    };
    Ok(Json(s.service.spending_series(&caller, query).await?))
}

/// Parses a bucket width (`250ms`, `60s`, `5m`, `2h`, `1d`, or bare milliseconds) into milliseconds.
pub fn parse_bucket(text: &str) -> Result<i64, ApiError> {
    let t = text.trim();
    let split = t.find(|c: char| !c.is_ascii_digit()).unwrap_or(t.len());
    let (digits, unit) = t.split_at(split);
    let bad = || {
        ApiError::malformed(format!(
            "bucket {text:?} is not a positive duration like 500ms, 60s, 5m, 1h or 1d"
        ))
    };
    let n: i64 = digits.parse().map_err(|_| bad())?;
    let scale = match unit {
        "" | "ms" => 1,
        "s" => 1_000,
        "m" => 60_000,
        "h" => 3_600_000,
        "d" => 86_400_000,
        _ => return Err(bad()),
    };
    match n.checked_mul(scale) {
        Some(ms) if ms > 0 => Ok(ms),
        _ => Err(bad()),
    }
}

#[cfg(test)]
mod tests {
    use super::parse_bucket;

    #[test]
    fn bucket_widths() {
        assert_eq!(parse_bucket("60s").unwrap(), 60_000);
        assert_eq!(parse_bucket("250ms").unwrap(), 250);
        assert_eq!(parse_bucket("1500").unwrap(), 1_500);
        assert_eq!(parse_bucket("5m").unwrap(), 300_000);
        assert_eq!(parse_bucket("2h").unwrap(), 7_200_000);
        assert_eq!(parse_bucket("1d").unwrap(), 86_400_000);
        for bad in ["", "0s", "s", "-5s", "1.5s", "10y", "99999999999999999d"] {
            let e = parse_bucket(bad).unwrap_err();
            assert_eq!(e.status.as_u16(), 400, "{bad:?}");
        }
    }
}
