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
use super::openapi::Authenticated;
use super::schema::{AccountSummaries, ErrorBody};
use crate::service::{
    AccountSummary, Caller, EntriesPage, EntryOrder, PageQuery, RunView, RunsPage, RunsQuery,
    SeriesQuery, SpendingSeries,
};
use crate::state::AppState;

/// Account summaries: every account for the admin key, the caller's own for an account key.
#[utoipa::path(get, path = "/dashboard/accounts", tag = "dashboard",
    responses(
        Authenticated,
        (status = 200, description = "Account summaries", body = AccountSummaries),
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
        Authenticated,
        (status = 200, description = "The account summary", body = AccountSummary),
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
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<u32>,
    /// Cursor: the `next_after` of the previous page (the runs after that run; a run that is not
    /// the account's: 404). Empty: absent.
    pub after: Option<String>,
}

/// One page of the runs of an account with their usage, oldest first; follow `next_after` until
/// it is `null`.
#[utoipa::path(get, path = "/dashboard/accounts/{account_id}/runs", tag = "dashboard",
    params(("account_id" = String, Path, description = "Account identifier"), RunsParams),
    responses(
        Authenticated,
        (status = 200, description = "A page of the account's runs", body = RunsPage),
        (status = 400, description = "Malformed query", body = ErrorBody),
        (status = 403, description = "Another account", body = ErrorBody),
        (status = 404, description = "Unknown account, or `after` is not a run of it", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn account_runs(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(account_id): Path<String>,
    Query(q): Query<RunsParams>,
) -> ApiResult<RunsPage> {
    let page = RunsQuery {
        after: given(q.after),
        limit: q.limit,
    };
    Ok(Json(s.service.list_runs(&caller, &account_id, page).await?))
}

/// One run: expert, environment, prices, budget, spent, remaining, counts and cost by kind.
#[utoipa::path(get, path = "/dashboard/runs/{run_id}", tag = "dashboard",
    params(("run_id" = String, Path, description = "Run identifier")),
    responses(
        Authenticated,
        (status = 200, description = "The run summary", body = RunView),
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
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<u32>,
    /// `oldest` (default) or `newest` first.
    pub order: Option<EntryOrder>,
    /// Only entries with a larger `entry_id`: oldest first, the `next_after` of the previous page
    /// (newest first, where the page ends).
    #[param(maximum = 18446744073709551615_u64)]
    pub after: Option<u64>,
    /// Only entries with a smaller `entry_id`: newest first, the `next_before` of the previous
    /// page (oldest first, where the page ends).
    #[param(maximum = 18446744073709551615_u64)]
    pub before: Option<u64>,
}

/// One page of a run's ledger entries, oldest first (follow `next_after` until it is `null`) or,
/// with `order=newest`, newest first (follow `next_before`).
#[utoipa::path(get, path = "/dashboard/runs/{run_id}/entries", tag = "dashboard",
    params(("run_id" = String, Path, description = "Run identifier"), EntriesParams),
    responses(
        Authenticated,
        (status = 200, description = "A page of entries", body = EntriesPage),
        (status = 400, description = "Malformed query", body = ErrorBody),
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
    /// Account (absent or empty: the caller's; the admin gives `account_id` or `run_id`).
    pub account_id: Option<String>,
    /// Restrict to one run (empty: absent).
    pub run_id: Option<String>,
    /// Bucket width: a positive whole number of at most 10 digits (leading zeros aside) with a
    /// unit `ms`, `s`, `m`, `h` or `d` (`60s`, `5m`), or bare milliseconds. Default `60s`.
    #[param(pattern = "^0*[1-9][0-9]{0,9}(ms|s|m|h|d)?$")]
    pub bucket: Option<String>,
    /// Start, Unix milliseconds, inclusive.
    pub from_ms: Option<i64>,
    /// End, Unix milliseconds, exclusive (at or before `from_ms`: no buckets).
    pub to_ms: Option<i64>,
}

/// Spending of an account or a run over time, in buckets (non-empty buckets only, oldest first).
#[utoipa::path(get, path = "/dashboard/series", tag = "dashboard",
    params(SeriesParams),
    responses(
        Authenticated,
        (status = 200, description = "The series", body = SpendingSeries),
        (status = 400, description = "Malformed query, the admin key without `account_id` or `run_id`, or a range of more than 100,000 buckets", body = ErrorBody),
        (status = 403, description = "Another account", body = ErrorBody),
        (status = 404, description = "Unknown run, or a run of another account than `account_id`", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn series(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Query(q): Query<SeriesParams>,
) -> ApiResult<SpendingSeries> {
    let bucket_ms = q.bucket.as_deref().map(parse_bucket).transpose()?;
    let query = SeriesQuery {
        account_id: given(q.account_id),
        run_id: given(q.run_id),
        bucket_ms,
        from_ms: q.from_ms,
        to_ms: q.to_ms,
    };
    Ok(Json(s.service.spending_series(&caller, query).await?))
}

/// An optional text parameter: empty is absent, as in the gRPC messages.
fn given(text: Option<String>) -> Option<String> {
    text.filter(|t| !t.is_empty())
}

/// Parses a bucket width (`250ms`, `60s`, `5m`, `2h`, `1d`, or bare milliseconds) into milliseconds:
/// what the pattern of the `bucket` parameter admits, a positive number of at most
/// [`BUCKET_DIGITS`] digits after its leading zeros (so that no width overflows).
pub fn parse_bucket(text: &str) -> Result<i64, ApiError> {
    let split = text
        .find(|c: char| !c.is_ascii_digit())
        .unwrap_or(text.len());
    let (digits, unit) = text.split_at(split);
    let bad = || {
        ApiError::malformed(format!(
            "bucket {text:?} is not a positive duration of at most {BUCKET_DIGITS} digits like \
             500ms, 60s, 5m, 1h or 1d"
        ))
    };
    let significant = digits.trim_start_matches('0');
    if significant.is_empty() || significant.len() > BUCKET_DIGITS {
        return Err(bad());
    }
    let n: i64 = significant.parse().map_err(|_| bad())?;
    let scale = match unit {
        "" | "ms" => 1,
        "s" => 1_000,
        "m" => 60_000,
        "h" => 3_600_000,
        "d" => 86_400_000,
        _ => return Err(bad()),
    };
    // 10 digits of days are under 2^63 milliseconds.
    Ok(n * scale)
}

/// Most significant digits of a bucket width.
const BUCKET_DIGITS: usize = 10;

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
        assert_eq!(parse_bucket("0005s").unwrap(), 5_000);
        assert_eq!(
            parse_bucket("9999999999d").unwrap(),
            9_999_999_999 * 86_400_000
        );
        for bad in [
            "",
            "0s",
            "000",
            "s",
            "-5s",
            "+5s",
            "1.5s",
            "10y",
            " 60s",
            "60s ",
            "10000000000ms",
            "99999999999999999d",
            "\u{661}s",
        ] {
            let e = parse_bucket(bad).unwrap_err();
            assert_eq!(e.status.as_u16(), 400, "{bad:?}");
        }
    }
}
