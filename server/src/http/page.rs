//! The budget dashboard page: `GET /dashboard` and its assets under `/dashboard/assets/`, plain
//! HTML, CSS and JavaScript shipped inside the binary (no build step), drawing its numbers from
//! the JSON dashboard API with the key the person signs in with. The chart library, uPlot, is
//! vendored with its licence under `server/assets/dashboard/vendor/uplot/`.
//!
//! The page needs no key to load: it holds no data. Every response carries a strict content
//! security policy (scripts and styles from this server only, no inline script, fetches to this
//! server only, no framing), `nosniff` and `no-referrer`.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::extract::Path;

/// One file of the page.
struct Asset {
    name: &'static str,
    content_type: &'static str,
    body: &'static [u8],
}

macro_rules! asset {
    ($name:literal, $type:literal, $path:literal) => {
        Asset {
            name: $name,
            content_type: $type,
            body: include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/", $path)),
        }
    };
}

const INDEX: Asset = asset!(
    "index.html",
    "text/html; charset=utf-8",
    "dashboard/index.html"
);

/// The files under `/dashboard/assets/`.
const ASSETS: &[Asset] = &[
    asset!(
        "app.js",
        "text/javascript; charset=utf-8",
        "dashboard/app.js"
    ),
    asset!("api.js", "text/javascript; charset=utf-8", "common/api.js"),
    asset!("app.css", "text/css; charset=utf-8", "dashboard/app.css"),
    asset!(
        "uPlot.iife.min.js",
        "text/javascript; charset=utf-8",
        "dashboard/vendor/uplot/uPlot.iife.min.js"
    ),
    asset!(
        "uPlot.min.css",
        "text/css; charset=utf-8",
        "dashboard/vendor/uplot/uPlot.min.css"
    ),
    asset!(
        "uPlot.LICENSE",
        "text/plain; charset=utf-8",
        "dashboard/vendor/uplot/LICENSE"
    ),
];

const ANNOTATE_INDEX: Asset = asset!(
    "index.html",
    "text/html; charset=utf-8",
    "annotate/index.html"
);

/// The files under `/annotate/assets/`.
const ANNOTATE_ASSETS: &[Asset] = &[
    asset!(
        "annotate.js",
        "text/javascript; charset=utf-8",
        "annotate/annotate.js"
    ),
    asset!("api.js", "text/javascript; charset=utf-8", "common/api.js"),
    asset!(
        "draw.js",
        "text/javascript; charset=utf-8",
        "annotate/draw.js"
    ),
    asset!("app.css", "text/css; charset=utf-8", "dashboard/app.css"),
];

/// What the page may load and where it may connect: this server only.
const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
    style-src 'self'; connect-src 'self'; img-src 'self' data:; base-uri 'none'; \
    form-action 'none'; frame-ancestors 'none'";

fn serve(asset: &Asset) -> Response {
    let mut response = (StatusCode::OK, asset.body).into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static(asset.content_type),
    );
    // Small files that change with the binary: always revalidate, never serve a stale page.
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CONTENT_SECURITY_POLICY),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    headers.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    response
}

/// The dashboard page: sign in with an API key, then accounts, spending over time, runs and the
/// latest ledger entries, refreshed every two seconds.
#[utoipa::path(get, path = "/dashboard", tag = "dashboard",
    responses((status = 200, description = "The dashboard page", body = String,
        content_type = "text/html")))]
pub async fn index() -> Response {
    serve(&INDEX)
}

/// A file of the dashboard page (script, style sheet, the chart library and its licence).
#[utoipa::path(get, path = "/dashboard/assets/{file}", tag = "dashboard",
    params(("file" = String, Path, description = "File name")),
    responses(
        (status = 200, description = "The file", content(
            (String = "text/javascript"), (String = "text/css"), (String = "text/plain"))),
        (status = 404, description = "No such file", body = super::schema::ErrorBody),
    ))]
pub async fn asset(Path(file): Path<String>) -> Result<Response, ApiError> {
    find(ASSETS, &file, "dashboard")
}

/// The annotation page of the human experts: sign in with an annotator's key, then the waiting
/// states one at a time (their numbers, a drawing for the classic-control tasks) and a control
/// for the action.
#[utoipa::path(get, path = "/annotate", tag = "human",
    responses((status = 200, description = "The annotation page", body = String,
        content_type = "text/html")))]
pub async fn annotate_index() -> Response {
    serve(&ANNOTATE_INDEX)
}

/// A file of the annotation page.
#[utoipa::path(get, path = "/annotate/assets/{file}", tag = "human",
    params(("file" = String, Path, description = "File name")),
    responses(
        (status = 200, description = "The file", content(
            (String = "text/javascript"), (String = "text/css"))),
        (status = 404, description = "No such file", body = super::schema::ErrorBody),
    ))]
pub async fn annotate_asset(Path(file): Path<String>) -> Result<Response, ApiError> {
    find(ANNOTATE_ASSETS, &file, "annotation page")
}

fn find(assets: &[Asset], file: &str, page: &str) -> Result<Response, ApiError> {
    assets
        .iter()
        .find(|a| a.name == file)
        .map(serve)
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                super::error::NO_ROUTE,
                format!("the {page} has no file {file:?}"),
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pages_name_only_files_they_serve() {
        for (index, assets, prefix, files) in [
            (&INDEX, ASSETS, "/dashboard/assets/", 5),
            (&ANNOTATE_INDEX, ANNOTATE_ASSETS, "/annotate/assets/", 4),
        ] {
            let html = std::str::from_utf8(index.body).unwrap();
            let mut named = 0;
            for part in html.split(prefix).skip(1) {
                let name = &part[..part.find('"').unwrap()];
                assert!(
                    assets.iter().any(|a| a.name == name),
                    "{prefix}: the page names {name}, which is not served"
                );
                named += 1;
            }
            assert_eq!(named, files, "{prefix}: scripts and style sheets");
            // No inline script: the content security policy would block it.
            assert!(!html.contains("<script>"), "inline script in {prefix}");
            for (at, _) in html.match_indices(" on") {
                let rest = &html[at + 3..];
                let word = rest.len()
                    - rest
                        .trim_start_matches(|c: char| c.is_ascii_lowercase())
                        .len();
                assert!(
                    !rest[word..].starts_with('='),
                    "inline event handler in {prefix}: {}",
                    &html[at..at + 3 + word]
                );
            }
        }
    }

    #[test]
    fn the_key_stays_out_of_urls() {
        let shared = std::str::from_utf8(ASSETS[1].body).unwrap();
        assert_eq!(ASSETS[1].name, "api.js");
        assert!(shared.contains("Authorization: \"Bearer \" + key"));
        assert!(shared.contains("credentials: \"omit\""));
        for script in [ASSETS[0].body, ANNOTATE_ASSETS[0].body] {
            let js = std::str::from_utf8(script).unwrap();
            assert!(js.contains("sessionStorage"));
            assert!(js.contains("StaggerApi.request(state.key, path"));
            assert!(
                !js.contains("localStorage"),
                "the key must not outlive the tab"
            );
            assert!(!js.contains("?key="), "the key must not go into a URL");
            assert!(!js.contains("fetch("), "every call goes through api.js");
        }
    }
}
