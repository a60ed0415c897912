//! Extractors whose rejections are [`ApiError`]s, so that every failure, including malformed JSON
//! and a missing key, has the same JSON error shape.

use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::header::AUTHORIZATION;
use axum::http::request::Parts;
use serde::de::DeserializeOwned;

use super::error::ApiError;
use crate::error::ServiceError;
use crate::service::Caller;
use crate::state::AppState;

/// The `Authorization` header's value, if any (it must be ASCII).
fn authorization(parts: &Parts) -> Result<Option<&str>, ServiceError> {
    parts
        .headers
        .get(AUTHORIZATION)
        .map(|v| {
            v.to_str().map_err(|_| {
                ServiceError::Unauthenticated("the authorization header is not ASCII".into())
            })
        })
        .transpose()
}

/// The authenticated caller of `Authorization: Bearer <key>` (an account key or the admin key).
#[derive(Debug, Clone)]
pub struct Auth(pub Caller);

impl FromRequestParts<AppState> for Auth {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        Ok(Auth(
            state.service.authenticate(authorization(parts)?).await?,
        ))
    }
}

/// The annotator of `Authorization: Bearer <key>` on the annotation page's endpoints (a key of
/// the configuration's `[annotators]`, or the admin key as `admin`).
#[derive(Debug, Clone)]
pub struct Annotator(pub crate::experts::AnnotatorScope);

impl FromRequestParts<AppState> for Annotator {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        Ok(Annotator(state.service.annotator(authorization(parts)?)?))
    }
}

/// A JSON body (`axum::Json` with [`ApiError`] rejections).
#[derive(Debug, Clone)]
pub struct Body<T>(pub T);

impl<S, T> FromRequest<S> for Body<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let axum::Json(v) = axum::Json::<T>::from_request(req, state).await?;
        Ok(Body(v))
    }
}

/// A query string (`axum::extract::Query` with [`ApiError`] rejections).
#[derive(Debug, Clone)]
pub struct Query<T>(pub T);

impl<S, T> FromRequestParts<S> for Query<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        let axum::extract::Query(v) =
            axum::extract::Query::<T>::from_request_parts(parts, state).await?;
        Ok(Query(v))
    }
}

/// A path parameter (`axum::extract::Path` with [`ApiError`] rejections).
#[derive(Debug, Clone)]
pub struct Path<T>(pub T);

impl<S, T> FromRequestParts<S> for Path<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        let axum::extract::Path(v) =
            axum::extract::Path::<T>::from_request_parts(parts, state).await?;
        Ok(Path(v))
    }
}
