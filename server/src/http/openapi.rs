//! The OpenAPI document, generated from the handlers' `#[utoipa::path]` attributes and the
//! `ToSchema` wire types when the router is built (`utoipa-axum` collects both), completed with
//! the limits of the server that serves it ([`document`]), and served as `GET /openapi.json`.
//!
//! The document says what the server refuses: the bounds, lengths and patterns of every request
//! field it checks before looking anything up, and every status an operation can answer. The
//! statuses that come from the shared extractors rather than the handler are listed by two
//! response sets: [`Authenticated`] (the bearer key and the account's request rate) and
//! [`JsonBody`] (the JSON body). What depends on the server's data (a state outside the run's
//! observation space, an unknown run) is a documented status, not a schema.

use std::collections::BTreeMap;

use serde_json::{Value, json};
use utoipa::openapi::header::HeaderBuilder;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa::openapi::{ContentBuilder, Ref, RefOr, Response, ResponseBuilder, Type};
use utoipa::{IntoResponses, Modify, OpenApi};

use crate::config::Limits;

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
            reading every account). Charging requests carry `idempotency_key` in their JSON body. \
            Integers may be written with a zero fraction (`2.0`) up to 2^53."
    ),
    modifiers(&BearerScheme),
    components(schemas(crate::service::EntryOrder)),
    tags(
        (name = "annotation", description = "Runs, demonstrations, interactive annotation, usage"),
        (name = "admin", description = "Accounts and budgets (admin key)"),
        (name = "dashboard", description = "Read-only spending views computed from the ledger"),
        (name = "human", description = "The annotation page of the human experts (annotator keys)"),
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

/// An error response with the `{"error": {"code", "message"}}` body.
fn error(description: &str) -> ResponseBuilder {
    ResponseBuilder::new().description(description).content(
        "application/json",
        ContentBuilder::new()
            .schema(Some(Ref::from_schema_name("ErrorBody")))
            .build(),
    )
}

fn header(schema_type: Type, description: &str) -> utoipa::openapi::header::Header {
    HeaderBuilder::new()
        .schema(Some(
            utoipa::openapi::ObjectBuilder::new()
                .schema_type(schema_type)
                .build(),
        ))
        .description(Some(description))
        .build()
}

fn responses(list: Vec<(&str, Response)>) -> BTreeMap<String, RefOr<Response>> {
    list.into_iter()
        .map(|(status, r)| (status.to_owned(), RefOr::T(r)))
        .collect()
}

/// What every route authenticated by the `Authorization` header can answer besides its own
/// statuses: 401 for a missing, unknown or revoked key, 429 for an account over its request rate
/// (`limits.rate_per_sec`), 503 while the ledger does not answer (a key not cached yet is looked
/// up there; charging routes also answer it for an expert or environment that does not), 500 for
/// a fault.
pub struct Authenticated;

impl IntoResponses for Authenticated {
    fn responses() -> BTreeMap<String, RefOr<Response>> {
        responses(vec![
            (
                "401",
                error("Missing, unknown or revoked key")
                    .header(
                        "WWW-Authenticate",
                        header(Type::String, "`Bearer`: the scheme to authenticate with"),
                    )
                    .build(),
            ),
            (
                "429",
                error(
                    "Rate limited (`rate_limited`): the account is over its request rate, or has \
                     its demonstrations in progress already; nothing charged",
                )
                .header(
                    "Retry-After",
                    header(Type::Integer, "Seconds to wait before retrying"),
                )
                .build(),
            ),
            (
                "500",
                error("A fault of the server or of an expert (`internal`)").build(),
            ),
            (
                "503",
                error(
                    "Unavailable (`unavailable`): the ledger, or the expert or environment the \
                     request needs, does not answer; a charge retried with its idempotency key is \
                     made at most once",
                )
                .build(),
            ),
        ])
    }
}

/// What every route with a JSON body can answer besides its own statuses: 413 for a body over
/// `limits.max_message_bytes`, 415 for a body not sent as `application/json` (malformed JSON is
/// each route's 400).
pub struct JsonBody;

impl IntoResponses for JsonBody {
    fn responses() -> BTreeMap<String, RefOr<Response>> {
        responses(vec![
            (
                "413",
                error("The body is over the server's limit (`payload_too_large`)").build(),
            ),
            (
                "415",
                error(
                    "The body is not `Content-Type: application/json` (`unsupported_media_type`)",
                )
                .build(),
            ),
        ])
    }
}

/// The document a server with `limits` serves: the generated one with the bounds that depend on
/// the configuration filled in (the most states of an annotate request, the most episodes of a
/// demonstration).
pub fn document(doc: utoipa::openapi::OpenApi, limits: &Limits) -> Value {
    let mut doc = serde_json::to_value(doc).unwrap_or_else(|e| json!({ "error": e.to_string() }));
    number_formats(&mut doc);
    let schemas = &mut doc["components"]["schemas"];
    schemas["AnnotateBody"]["properties"]["states"]["maxItems"] = json!(limits.max_batch);
    schemas["AnnotateBody"]["properties"]["states"]["description"] = json!(format!(
        "States to label, 1 to {} (more: 413), each a vector of finite numbers in the run's \
         expert's observation space (the catalogue has it; outside it: 400).",
        limits.max_batch
    ));
    schemas["DemonstrateBody"]["properties"]["episodes"]["maximum"] =
        json!(limits.max_demo_episodes);
    doc["info"]["description"] = json!(format!(
        "{} Bodies are at most {} bytes.",
        doc["info"]["description"].as_str().unwrap_or_default(),
        limits.max_message_bytes
    ));
    doc
}

/// The largest magnitude of an `f32` field, as JSON writes it: `f32::MAX` printed shortest
/// (3.4028235e38, which as a decimal is a little above `f32::MAX` and reads back as it). Every
/// number up to it parses to a finite `f32`; a larger one is refused.
pub const F32_BOUND: f64 = 3.4028235e38;

/// Says what the number formats mean to this server: the unsigned integer formats are spelled as
/// the OpenAPI format registry does (`uint64`; utoipa writes its `UInt64` as `u-int64`), and every
/// `float` (an `f32` field) is bounded by [`F32_BOUND`] in magnitude, because a JSON number beyond
/// it does not fit and is refused 400 (`malformed_request`) however valid the rest of the body.
fn number_formats(v: &mut Value) {
    match v {
        Value::Object(fields) => {
            if fields.get("format").and_then(Value::as_str) == Some("float") {
                fields.entry("minimum").or_insert(json!(-F32_BOUND));
                fields.entry("maximum").or_insert(json!(F32_BOUND));
            }
            for (name, field) in fields.iter_mut() {
                match field {
                    Value::String(f) if name == "format" && f.starts_with("u-int") => {
                        *f = f.replacen("u-int", "uint", 1);
                    }
                    _ => number_formats(field),
                }
            }
        }
        Value::Array(items) => items.iter_mut().for_each(number_formats),
        _ => {}
    }
}
