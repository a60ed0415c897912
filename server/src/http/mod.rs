//! The HTTP adapter: the JSON API, dashboards, `/metrics`, the OpenAPI document and health checks,
//! thin over [`crate::service::Service`].
//!
//! - `api`: `/v1` operations (catalogue, runs, demonstrate, annotate, usage, admin).
//! - `api_keys`: `/v1/admin/accounts/{account_id}/keys`, an account's API keys.
//! - `dashboard`: `/v1/dashboard` read-only views computed from the ledger.
//! - [`schema`]: the HTTP-only JSON types (error body, path-addressed request bodies, list wrappers);
//!   everything else is served as the service's own types.
//! - `extract`: the bearer-key, JSON, query and path extractors (rejections in the error shape).
//! - [`error`]: the one mapping of failures to statuses and `{"error": {"code", "message"}}`.
//! - `openapi`: the document's fixed part and the bearer security scheme.
//! - `human`: `/v1/human`, the annotation page's queue and labels (annotator keys), and
//!   `/v1/dashboard/human`, the human experts' counters.
//! - `page`: the dashboard page `/dashboard` and the annotation page `/annotate` (HTML, CSS,
//!   JavaScript inside the binary).
//!
//! Routes are registered with `utoipa-axum`, so the OpenAPI document lists exactly the served
//! routes. Request metrics are recorded by one middleware, labelled with the route template.

mod api;
mod api_keys;
mod dashboard;
pub mod error;
mod extract;
mod human;
mod openapi;
mod page;
pub mod schema;

use std::sync::Arc;
use std::time::Instant;

use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Router};
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub use dashboard::parse_bucket;
pub use error::ApiError;
pub use openapi::ApiDoc;

use schema::ErrorBody;

use crate::config::Limits;
use crate::state::AppState;

/// The HTTP router of a server.
pub fn router(state: AppState) -> Router {
    crate::metrics::init();
    let max_body = state.config.limits.max_message_bytes;
    let (router, doc) = api_router().split_for_parts();
    let doc = OpenApiJson(Arc::from(
        openapi::document(doc, &state.config.limits).to_string(),
    ));
    router
        .route_layer(middleware::from_fn(track))
        .fallback(error::no_route)
        .method_not_allowed_fallback(error::method_not_allowed)
        .layer(DefaultBodyLimit::max(max_body))
        .layer(Extension(doc))
        .with_state(state)
}

/// The OpenAPI document of [`router`] for a server with `limits` (the bounds of its annotate and
/// demonstrate bodies follow them).
pub fn openapi(limits: &Limits) -> serde_json::Value {
    openapi::document(api_router().split_for_parts().1, limits)
}

/// The rendered document a router serves.
#[derive(Debug, Clone)]
struct OpenApiJson(Arc<str>);

fn api_router() -> OpenApiRouter<AppState> {
    let v1 = OpenApiRouter::new()
        .routes(routes!(api::catalog))
        .routes(routes!(api::open_run))
        .routes(routes!(api::get_run))
        .routes(routes!(api::close_run))
        .routes(routes!(api::demonstrate))
        .routes(routes!(api::annotate))
        .routes(routes!(api::run_usage))
        .routes(routes!(api::account_usage))
        .routes(routes!(api::create_account, api::list_accounts))
        .routes(routes!(api::top_up))
        .routes(routes!(api_keys::create_key, api_keys::list_keys))
        .routes(routes!(api_keys::revoke_key))
        .routes(routes!(api_keys::rotate_key))
        .routes(routes!(dashboard::accounts))
        .routes(routes!(dashboard::account))
        .routes(routes!(dashboard::account_runs))
        .routes(routes!(dashboard::run))
        .routes(routes!(dashboard::run_entries))
        .routes(routes!(dashboard::series))
        .routes(routes!(human::stats))
        .routes(routes!(human::queue))
        .routes(routes!(human::label));
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .nest("/v1", v1)
        .routes(routes!(page::index))
        .routes(routes!(page::asset))
        .routes(routes!(page::annotate_index))
        .routes(routes!(page::annotate_asset))
        .routes(routes!(healthz))
        .routes(routes!(readyz))
        .routes(routes!(metrics_text))
        .routes(routes!(openapi_json))
}

/// Records the request counter, the latency histogram and the error counter of every routed request.
async fn track(req: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = match req.extensions().get::<MatchedPath>() {
        Some(p) => format!("{} {}", req.method(), p.as_str()),
        None => format!("{} unmatched", req.method()),
    };
    let response = next.run(req).await;
    let code = match response.extensions().get::<error::ErrorCode>() {
        Some(c) => c.0,
        None if response.status().is_success() => "ok",
        None => "other",
    };
    crate::metrics::record_request("http", method, code, start.elapsed().as_secs_f64());
    response
}

/// Liveness: the process serves HTTP.
#[utoipa::path(get, path = "/healthz", tag = "operations",
    responses((status = 200, description = "Alive", body = String, content_type = "text/plain")))]
async fn healthz() -> &'static str {
    "ok"
}

/// Readiness: 200 while the server accepts work and its ledger answers; 503 `draining` once
/// shutdown began, 503 `ledger unavailable` while the ledger (a PostgreSQL database) does not
/// answer, so a load balancer sends the work to another replica.
#[utoipa::path(get, path = "/readyz", tag = "operations",
    responses(
        (status = 200, description = "Ready", body = String, content_type = "text/plain"),
        (status = 503, description = "Draining, or the ledger does not answer", body = String,
            content_type = "text/plain"),
    ))]
async fn readyz(State(state): State<AppState>) -> (StatusCode, &'static str) {
    if !state.is_ready() {
        return (StatusCode::SERVICE_UNAVAILABLE, "draining");
    }
    match state.service.ledger().ping().await {
        Ok(()) => (StatusCode::OK, "ready"),
        Err(e) => {
            tracing::warn!(error = %e, "not ready: the ledger does not answer");
            (StatusCode::SERVICE_UNAVAILABLE, "ledger unavailable")
        }
    }
}

/// Prometheus metrics in the text exposition format. Open to anyone who reaches the port unless
/// the server is configured with `public_metrics = false`; then only with the admin key (and the
/// statuses of an authenticated route).
#[utoipa::path(get, path = "/metrics", tag = "operations",
    responses(
        openapi::Authenticated,
        (status = 200, description = "Metrics", body = String,
            content_type = "text/plain; version=0.0.4"),
        (status = 401, description = "Restricted and no admin key", body = ErrorBody),
        (status = 403, description = "Restricted and an account key", body = ErrorBody),
    ))]
async fn metrics_text(
    State(state): State<AppState>,
    headers: axum::http::HeaderMap,
) -> Result<impl IntoResponse, ApiError> {
    if !state.service.config().public_metrics {
        let authorization = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok());
        let caller = state.service.authenticate(authorization).await?;
        if caller != crate::service::Caller::Admin {
            return Err(crate::error::ServiceError::PermissionDenied(
                "the metrics need the admin key".into(),
            )
            .into());
        }
    }
    Ok((
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        crate::metrics::render(),
    ))
}

/// This OpenAPI document.
#[utoipa::path(get, path = "/openapi.json", tag = "operations",
    responses((status = 200, description = "The OpenAPI document", body = Object)))]
async fn openapi_json(Extension(doc): Extension<OpenApiJson>) -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "application/json")],
        doc.0.to_string(),
    )
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;

    #[test]
    fn the_document_lists_every_route_with_the_bearer_scheme() {
        let doc = openapi(&Limits::default());
        let paths = doc["paths"].as_object().unwrap();
        for p in [
            "/v1/catalog",
            "/v1/runs",
            "/v1/runs/{run_id}",
            "/v1/runs/{run_id}/annotate",
            "/v1/runs/{run_id}/demonstrate",
            "/v1/runs/{run_id}/close",
            "/v1/runs/{run_id}/usage",
            "/v1/usage",
            "/v1/admin/accounts",
            "/v1/admin/accounts/{account_id}/top-up",
            "/v1/admin/accounts/{account_id}/keys",
            "/v1/admin/accounts/{account_id}/keys/{key_id}/revoke",
            "/v1/admin/accounts/{account_id}/keys/{key_id}/rotate",
            "/v1/dashboard/accounts",
            "/v1/dashboard/accounts/{account_id}",
            "/v1/dashboard/accounts/{account_id}/runs",
            "/v1/dashboard/runs/{run_id}",
            "/v1/dashboard/runs/{run_id}/entries",
            "/v1/dashboard/series",
            "/healthz",
            "/readyz",
            "/metrics",
            "/openapi.json",
            "/dashboard",
            "/dashboard/assets/{file}",
        ] {
            assert!(paths.contains_key(p), "missing {p}: {:?}", paths.keys());
        }
        assert!(paths["/v1/admin/accounts"]["get"].is_object());
        assert!(paths["/v1/admin/accounts"]["post"].is_object());
        assert!(paths["/v1/admin/accounts/{account_id}/keys"]["get"].is_object());
        assert!(paths["/v1/admin/accounts/{account_id}/keys"]["post"].is_object());
        let schemes = &doc["components"]["securitySchemes"];
        assert_eq!(schemes["bearer"]["scheme"], "bearer");
        let schemas = doc["components"]["schemas"].as_object().unwrap();
        for s in [
            "AnnotateBody",
            "Annotation",
            "ErrorBody",
            "Space",
            "RunView",
            "Usage",
            "DemoTrajectory",
            "LedgerEntry",
            "AnnotationKind",
            "KeyView",
            "CreatedKey",
            "RotatedKey",
        ] {
            assert!(schemas.contains_key(s), "missing schema {s}");
        }
    }

    /// Every `$ref` of `v`.
    fn refs(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(m) => {
                for (k, x) in m {
                    match x {
                        serde_json::Value::String(r) if k == "$ref" => out.push(r.clone()),
                        _ => refs(x, out),
                    }
                }
            }
            serde_json::Value::Array(items) => items.iter().for_each(|x| refs(x, out)),
            _ => {}
        }
    }

    #[test]
    fn the_document_says_every_status_and_bound() {
        let limits = Limits {
            max_batch: 77,
            max_demo_episodes: 5,
            ..Limits::default()
        };
        let doc = openapi(&limits);
        let text = doc.to_string();
        // Every reference resolves (a query parameter's enum once pointed at nothing).
        let mut all = Vec::new();
        refs(&doc, &mut all);
        for r in all {
            let name = r.strip_prefix("#/components/schemas/").expect(&r);
            assert!(doc["components"]["schemas"][name].is_object(), "{r}");
        }
        assert!(
            !text.contains("u-int"),
            "utoipa's spelling of uint64 is left"
        );
        // The bounds that follow the configuration.
        let schemas = &doc["components"]["schemas"];
        assert_eq!(
            schemas["AnnotateBody"]["properties"]["states"]["maxItems"],
            77
        );
        assert_eq!(
            schemas["AnnotateBody"]["properties"]["states"]["minItems"],
            1
        );
        let episodes = &schemas["DemonstrateBody"]["properties"]["episodes"];
        assert_eq!(
            (&episodes["minimum"], &episodes["maximum"]),
            (&json!(1), &json!(5))
        );
        let seed = &schemas["DemonstrateBody"]["properties"]["seed"];
        assert_eq!(
            (&seed["format"], &seed["maximum"]),
            (&json!("uint64"), &json!(u64::MAX))
        );
        // A state's numbers and a box action's are f32: beyond f32::MAX they do not parse.
        for point in [
            &schemas["AnnotateBody"]["properties"]["states"]["items"]["items"],
            &schemas["Action"]["oneOf"][1]["items"],
        ] {
            assert_eq!(point["format"], "float", "{point}");
            assert_eq!(point["maximum"], json!(openapi::F32_BOUND), "{point}");
            assert_eq!(point["minimum"], json!(-openapi::F32_BOUND), "{point}");
        }
        // The bound is what the server writes for f32::MAX (so its answers keep to it) and
        // what it reads back as f32::MAX; the next number above it is refused.
        assert_eq!(serde_json::to_string(&f32::MAX).unwrap(), "3.4028235e+38");
        let at_bounds = json!({
            "idempotency_key": "k",
            "states": [[openapi::F32_BOUND, -openapi::F32_BOUND]]
        });
        let parsed: Result<schema::AnnotateBody, _> = serde_json::from_str(&at_bounds.to_string());
        assert_eq!(parsed.unwrap().states, vec![vec![f32::MAX, f32::MIN]]);
        let beyond: Result<schema::AnnotateBody, _> =
            serde_json::from_str(r#"{"idempotency_key": "k", "states": [[3.4028236e38]]}"#);
        assert!(beyond.is_err());
        assert_eq!(schemas["TopUpBody"]["properties"]["amount"]["minimum"], 1);
        assert_eq!(
            schemas["TopUpBody"]["properties"]["amount"]["maximum"],
            i64::MAX
        );
        assert_eq!(
            schemas["RequiredText"]["maxLength"],
            crate::service::MAX_TEXT
        );
        for (body, field, text) in [
            ("AnnotateBody", "idempotency_key", "RequiredText"),
            ("DemonstrateBody", "idempotency_key", "RequiredText"),
            ("NewAccountParams", "name", "RequiredText"),
            ("TopUpBody", "idempotency_key", "Text"),
            ("OpenRun", "label", "Text"),
            ("NewKeyBody", "label", "Text"),
        ] {
            assert_eq!(
                schemas[body]["properties"][field]["$ref"],
                format!("#/components/schemas/{text}"),
                "{body}.{field}"
            );
        }
        // Every route with a JSON body answers 413 and 415; every route behind the bearer key,
        // 401, 429, 500 and 503 (the annotation page's routes take annotator keys: 401 alone).
        let mut bodies = 0;
        for (path, item) in doc["paths"].as_object().unwrap() {
            for (method, op) in item.as_object().unwrap() {
                let has = |status: &str| op["responses"][status].is_object();
                if op["requestBody"].is_object() {
                    bodies += 1;
                    for status in ["400", "413", "415"] {
                        assert!(has(status), "{method} {path}: {status}");
                    }
                }
                if op["security"].is_array() {
                    let statuses: &[&str] = if path.starts_with("/v1/human/") {
                        &["401"]
                    } else {
                        &["401", "429", "500", "503"]
                    };
                    for status in statuses {
                        assert!(has(status), "{method} {path}: {status}");
                    }
                }
            }
        }
        assert_eq!(bodies, 7);
        let queue = &doc["paths"]["/v1/dashboard/runs/{run_id}/entries"]["get"]["parameters"];
        let limit = queue
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == "limit")
            .unwrap();
        assert_eq!(
            (&limit["schema"]["minimum"], &limit["schema"]["maximum"]),
            (&json!(1), &json!(1000))
        );
    }

    #[test]
    fn the_schemas_say_what_the_json_holds() {
        let doc = openapi(&Limits::default());
        let schemas = &doc["components"]["schemas"];
        // serde_json writes an infinite f32 as null, so an unbounded box dimension is null.
        let boxed = schemas["Space"]["oneOf"]
            .as_array()
            .unwrap()
            .iter()
            .find(|v| v["properties"]["type"]["enum"][0] == "box")
            .expect("a box variant");
        for bound in ["low", "high"] {
            let types = &boxed["properties"][bound]["items"]["type"];
            assert!(
                types
                    .as_array()
                    .unwrap()
                    .contains(&serde_json::json!("null")),
                "{bound}: {types}"
            );
        }
        for request in [
            "AnnotateBody",
            "DemonstrateBody",
            "TopUpBody",
            "OpenRun",
            "NewAccountParams",
            "NewKeyBody",
        ] {
            assert_eq!(
                schemas[request]["additionalProperties"],
                serde_json::json!(false),
                "{request}"
            );
        }
    }
}
