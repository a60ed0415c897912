//! The OpenAPI document, generated from the handlers' `#[utoipa::path]` attributes and the
//! `ToSchema` wire types when the router is built (`utoipa-axum` collects both), and served as
//! `GET /openapi.json`.

use utoipa::Modify;
use utoipa::OpenApi;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};

/// Name of the security scheme every authenticated route refers to.
pub const BEARER: &str = "bearer";

/// The document's fixed part: title, version, tags and the bearer security scheme.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "stagger annotation server",
        description = "Expert policies behind a metered API: every annotated state is charged at an \
            offline or interactive price against budgets, in a durable ledger. Send \
            `Authorization: Bearer <key>` (an account key, or the admin key for /v1/admin and for \
            reading every account). Charging requests carry `idempotency_key` in their JSON body."
    ),
    modifiers(&BearerScheme),
    tags(
        (name = "annotation", description = "Runs, demonstrations, interactive annotation, usage"),
        (name = "admin", description = "Accounts and budgets (admin key)"),
        (name = "dashboard", description = "Read-only spending views computed from the ledger"),
        (name = "operations", description = "Health, readiness, metrics, this document"),
    )
)]
pub struct ApiDoc;

/// Adds the bearer-token security scheme.
struct BearerScheme;

impl Modify for BearerScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        let mut http = Http::new(HttpAuthScheme::Bearer);
        http.description = Some("An account API key or the admin key".into());
        components.add_security_scheme(BEARER, SecurityScheme::Http(http));
    }
}
