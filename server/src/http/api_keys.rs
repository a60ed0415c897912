//! `/v1/admin/accounts/{account_id}/keys`: an account's API keys (admin key), the HTTP form of the
//! `Admin` service's `CreateApiKey`, `ListApiKeys`, `RevokeApiKey` and `RotateApiKey`. Revoking
//! and rotating are `POST` actions on a key, like closing a run.

use axum::Json;
use axum::extract::State;

use super::api::ApiResult;
use super::extract::{Auth, Body, Path};
use super::openapi::{Authenticated, JsonBody};
use super::schema::{ErrorBody, KeyList, NewKeyBody};
use crate::service::{CreatedKey, KeyView, RotatedKey};
use crate::state::AppState;

/// Creates another API key of an account (admin key); the key is returned once. The account's
/// other keys keep working, so clients can move to the new one before the old is revoked.
#[utoipa::path(post, path = "/admin/accounts/{account_id}/keys", tag = "admin",
    params(("account_id" = String, Path, description = "Account identifier")),
    request_body = NewKeyBody,
    responses(
        Authenticated, JsonBody,
        (status = 200, description = "The new key, shown once", body = CreatedKey),
        (status = 400, description = "Malformed body or label too long", body = ErrorBody),
        (status = 403, description = "Not the admin key", body = ErrorBody),
        (status = 404, description = "Unknown account", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn create_key(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(account_id): Path<String>,
    Body(body): Body<NewKeyBody>,
) -> ApiResult<CreatedKey> {
    Ok(Json(
        s.service
            .create_key(&caller, &account_id, &body.label)
            .await?,
    ))
}

/// Lists an account's API keys, live and revoked, oldest first (admin key); never the keys.
#[utoipa::path(get, path = "/admin/accounts/{account_id}/keys", tag = "admin",
    params(("account_id" = String, Path, description = "Account identifier")),
    responses(
        Authenticated,
        (status = 200, description = "The account's keys", body = KeyList),
        (status = 403, description = "Not the admin key", body = ErrorBody),
        (status = 404, description = "Unknown account", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn list_keys(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path(account_id): Path<String>,
) -> ApiResult<KeyList> {
    let keys = s.service.list_keys(&caller, &account_id).await?;
    Ok(Json(KeyList { keys }))
}

/// Revokes an API key (admin key): it is refused with 401 from now on. Revoking a revoked key
/// changes nothing and returns it.
#[utoipa::path(post, path = "/admin/accounts/{account_id}/keys/{key_id}/revoke", tag = "admin",
    params(
        ("account_id" = String, Path, description = "Account identifier"),
        ("key_id" = String, Path, description = "Key identifier"),
    ),
    responses(
        Authenticated,
        (status = 200, description = "The revoked key", body = KeyView),
        (status = 403, description = "Not the admin key", body = ErrorBody),
        (status = 404, description = "Unknown account, or no such key of it", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn revoke_key(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path((account_id, key_id)): Path<(String, String)>,
) -> ApiResult<KeyView> {
    Ok(Json(
        s.service.revoke_key(&caller, &account_id, &key_id).await?,
    ))
}

/// Replaces a live API key (admin key): a new key with the same label is created and the old one
/// revoked in one step; the new key is returned once.
#[utoipa::path(post, path = "/admin/accounts/{account_id}/keys/{key_id}/rotate", tag = "admin",
    params(
        ("account_id" = String, Path, description = "Account identifier"),
        ("key_id" = String, Path, description = "Key identifier"),
    ),
    responses(
        Authenticated,
        (status = 200, description = "The new key, shown once, and the revoked one", body = RotatedKey),
        (status = 400, description = "The key is revoked already", body = ErrorBody),
        (status = 403, description = "Not the admin key", body = ErrorBody),
        (status = 404, description = "Unknown account, or no such key of it", body = ErrorBody),
    ),
    security(("bearer" = [])))]
pub async fn rotate_key(
    State(s): State<AppState>,
    Auth(caller): Auth,
    Path((account_id, key_id)): Path<(String, String)>,
) -> ApiResult<RotatedKey> {
    Ok(Json(
        s.service.rotate_key(&caller, &account_id, &key_id).await?,
    ))
}
