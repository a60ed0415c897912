//! Extractors whose rejections are [`ApiError`]s, so that every failure, including malformed JSON
//! and a missing key, has the same JSON error shape.

use axum::body::Bytes;
use axum::extract::rejection::{JsonRejection, MissingJsonContentType};
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::header::{AUTHORIZATION, CONTENT_TYPE};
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

/// A JSON body (`axum::Json` with [`ApiError`] rejections). An integer may be written with a zero
/// fraction (`2.0`), as JSON does not tell the two apart (JSON Schema's `integer` admits both),
/// up to 2^53 in magnitude, where every integer is still spelled exactly.
#[derive(Debug, Clone)]
pub struct Body<T>(pub T);

impl<S, T> FromRequest<S> for Body<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        // As `axum::Json`: the content type first, on the head alone, then the body within the
        // router's limit (413 over it).
        if !json_content_type(req.headers()) {
            return Err(JsonRejection::from(MissingJsonContentType::default()).into());
        }
        let bytes = Bytes::from_request(req, state)
            .await
            .map_err(JsonRejection::from)?;
        // Every body is an object: serde would also read a struct from an array of its fields.
        if bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'[') {
            return Err(ApiError::malformed("the body must be a JSON object"));
        }
        match axum::Json::<T>::from_bytes(&bytes) {
            Ok(axum::Json(v)) => Ok(Body(v)),
            // Only a body that parsed but did not fit may hold a whole float where an integer
            // belongs; read it again with those floats as integers.
            Err(JsonRejection::JsonDataError(e)) => match with_whole_floats_as_integers(&bytes) {
                Some(again) => serde_json::from_slice(&again)
                    .map(Body)
                    .map_err(|_| JsonRejection::JsonDataError(e).into()),
                None => Err(JsonRejection::JsonDataError(e).into()),
            },
            Err(e) => Err(e.into()),
        }
    }
}

/// Whether the `Content-Type` is JSON: `application/json` or `application/*+json` (axum's rule).
fn json_content_type(headers: &axum::http::HeaderMap) -> bool {
    headers
        .get(CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<mime::Mime>().ok())
        .is_some_and(|m| {
            m.type_() == "application"
                && (m.subtype() == "json" || m.suffix().is_some_and(|s| s == "json"))
        })
}

/// Largest magnitude up to which a float spells every integer exactly (2^53).
const EXACT_INTEGERS: u64 = 1 << 53;

/// The JSON document `bytes` (valid JSON) with every number written as a float whose value is
/// a whole number of magnitude at most 2^53 (`2.0`, `-3e2`, `1.5e1`) written as that integer;
/// `None` when there is none. The numbers are read from their digits, not through a float.
fn with_whole_floats_as_integers(bytes: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(bytes.len());
    let mut changed = false;
    let mut i = 0;
    while i < bytes.len() {
        let b = bytes[i];
        if b == b'"' {
            // A string, copied as it is (its escapes may hide a quote).
            let start = i;
            i += 1;
            while i < bytes.len() && bytes[i] != b'"' {
                i += if bytes[i] == b'\\' { 2 } else { 1 };
            }
            i = (i + 1).min(bytes.len());
            out.extend_from_slice(&bytes[start..i]);
        } else if b == b'-' || b.is_ascii_digit() {
            let start = i;
            while i < bytes.len()
                && matches!(bytes[i], b'0'..=b'9' | b'-' | b'+' | b'.' | b'e' | b'E')
            {
                i += 1;
            }
            let token = std::str::from_utf8(&bytes[start..i]).ok()?;
            match whole_number(token) {
                Some(n) => {
                    out.extend_from_slice(n.as_bytes());
                    changed = true;
                }
                None => out.extend_from_slice(token.as_bytes()),
            }
        } else {
            out.push(b);
            i += 1;
        }
    }
    changed.then_some(out)
}

/// The integer a JSON number written as a float (with a fraction or an exponent) stands for, if
/// it is whole and at most 2^53 in magnitude; `-0.0` is no integer (it keeps its sign as a float).
fn whole_number(token: &str) -> Option<String> {
    if !token.contains(['.', 'e', 'E']) {
        return None;
    }
    let (negative, unsigned) = match token.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, token),
    };
    let (mantissa, exponent) = match unsigned.split_once(['e', 'E']) {
        Some((m, e)) => (m, e.parse::<i64>().ok()?),
        None => (unsigned, 0),
    };
    let (int, frac) = mantissa.split_once('.').unwrap_or((mantissa, ""));
    // value = 0.digits x 10^point
    let digits = format!("{int}{frac}");
    let leading = digits.len() - digits.trim_start_matches('0').len();
    let digits = &digits[leading..];
    if digits.is_empty() {
        return (!negative).then(|| "0".to_owned());
    }
    let point = (int.len() as i64 - leading as i64).checked_add(exponent)?;
    // More than 16 digits before the point is past 2^53 already.
    if point <= 0 || point > 16 {
        return None;
    }
    let point = point as usize;
    let (whole, rest) = digits.split_at(point.min(digits.len()));
    if rest.bytes().any(|d| d != b'0') {
        return None;
    }
    let n: u64 = format!("{whole}{}", "0".repeat(point - whole.len()))
        .parse()
        .ok()?;
    (n <= EXACT_INTEGERS).then(|| {
        if negative {
            format!("-{n}")
        } else {
            n.to_string()
        }
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize, PartialEq)]
    struct Counts {
        n: u32,
        big: u64,
        signed: i64,
        states: Vec<f32>,
    }

    fn read(text: &str) -> Option<Counts> {
        let again = with_whole_floats_as_integers(text.as_bytes())?;
        serde_json::from_slice(&again).ok()
    }

    #[test]
    fn whole_floats_read_as_integers_up_to_two_to_the_53() {
        let c = read(
            r#"{"n": 2.0, "big": 9007199254740992.0, "signed": -3e2, "states": [1.5, -0.0, 2.0]}"#,
        )
        .unwrap();
        assert_eq!((c.n, c.big, c.signed), (2, 1 << 53, -300));
        assert_eq!(c.states[1].to_bits(), (-0.0f32).to_bits());
        assert_eq!(c.states[2], 2.0);
        // Read from the digits: this one is not exactly a float serde_json parses quickly.
        let c = read(r#"{"n": 0.0, "big": 3658098873212610.0, "signed": 1.5e1, "states": []}"#)
            .unwrap();
        assert_eq!((c.n, c.big, c.signed), (0, 3_658_098_873_212_610, 15));
        // Past 2^53 a float no longer says which integer it means; a fraction is no integer.
        assert!(
            read(r#"{"n": 1, "big": 9007199254740994.0, "signed": 0, "states": []}"#).is_none()
        );
        assert!(read(r#"{"n": 1.5, "big": 1, "signed": 0, "states": []}"#).is_none());
        // Strings are left alone, escaped quotes too.
        let again = with_whole_floats_as_integers(br#"{"k": "2.0 \" 3.0", "n": 4.0}"#).unwrap();
        assert_eq!(again, br#"{"k": "2.0 \" 3.0", "n": 4}"#);
        // A document without whole floats is not read again.
        assert!(with_whole_floats_as_integers(br#"{"n": 1, "x": [0.5, -0.0, 1e400]}"#).is_none());
    }

    #[test]
    fn whole_numbers_come_from_the_digits() {
        for (token, want) in [
            ("2.0", Some("2")),
            ("-2.50e1", Some("-25")),
            ("0.0", Some("0")),
            ("-0.0", None),
            ("0.000e5", Some("0")),
            ("12e-1", None),
            ("120e-1", Some("12")),
            ("0.5", None),
            ("1e16", None),
            ("9007199254740992.0", Some("9007199254740992")),
            ("9007199254740993.0", None),
            ("1e99999999999999999999", None),
            ("7", None),
        ] {
            assert_eq!(whole_number(token).as_deref(), want, "{token}");
        }
    }

    #[test]
    fn json_content_types_are_axums() {
        let with = |v: &str| {
            let mut h = axum::http::HeaderMap::new();
            h.insert(CONTENT_TYPE, v.parse().unwrap());
            json_content_type(&h)
        };
        assert!(with("application/json"));
        assert!(with("application/json; charset=utf-8"));
        assert!(with("application/vnd.api+json"));
        assert!(!with("text/plain"));
        assert!(!with("application/jsonx"));
        assert!(!json_content_type(&axum::http::HeaderMap::new()));
    }
}
