//! Input checks shared by the operations, and the ids and clock that new records get.
use utoipa::openapi::{ObjectBuilder, RefOr, Schema, Type};

use crate::error::ServiceError;

/// Longest accepted idempotency key, label or account name, in characters (Unicode scalar
/// values, which is what JSON Schema's `maxLength` counts).
pub const MAX_TEXT: usize = 256;

/// The characters `str::trim` removes (Unicode `White_Space`), as inclusive ranges: a required
/// text must hold one character outside them.
const WHITE_SPACE: &[(char, char)] = &[
    ('\t', '\r'),
    (' ', ' '),
    ('\u{85}', '\u{85}'),
    ('\u{a0}', '\u{a0}'),
    ('\u{1680}', '\u{1680}'),
    ('\u{2000}', '\u{200a}'),
    ('\u{2028}', '\u{2029}'),
    ('\u{202f}', '\u{202f}'),
    ('\u{205f}', '\u{205f}'),
    ('\u{3000}', '\u{3000}'),
];

/// [`WHITE_SPACE`] as the inside of a regular expression's character class, spelled with
/// `\uXXXX` escapes (ECMA-262 and Python regular expressions read them alike, and disagree on
/// `\s`).
fn white_space_class() -> String {
    WHITE_SPACE
        .iter()
        .map(|&(a, b)| {
            if a == b {
                escape(a)
            } else {
                format!("{}-{}", escape(a), escape(b))
            }
        })
        .collect()
}

fn escape(c: char) -> String {
    format!("\\u{:04X}", u32::from(c))
}

/// The JSON Schema pattern of a text without NUL (U+0000).
fn no_nul_pattern() -> String {
    "^[^\\u0000]*$".into()
}

/// The JSON Schema pattern of a text without NUL that is not blank: one character outside
/// [`WHITE_SPACE`].
fn not_blank_pattern() -> String {
    format!("^[^\\u0000]*[^\\u0000{}][^\\u0000]*$", white_space_class())
}

/// The OpenAPI schema `RequiredText`: a text [`check_text`] accepts when it is required, at most
/// [`MAX_TEXT`] characters, not blank, without NUL (names, idempotency keys of charges).
pub struct RequiredText;

impl utoipa::PartialSchema for RequiredText {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new()
            .schema_type(Type::String)
            .max_length(Some(MAX_TEXT))
            .pattern(Some(not_blank_pattern()))
            .description(Some(format!(
                "Text of at most {MAX_TEXT} characters, not blank (not only white space), without \
                 NUL (U+0000)"
            )))
            .into()
    }
}

impl utoipa::ToSchema for RequiredText {}

/// The OpenAPI schema `Text`: a text [`check_text`] accepts when it is optional, at most
/// [`MAX_TEXT`] characters without NUL (labels).
pub struct Text;

impl utoipa::PartialSchema for Text {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new()
            .schema_type(Type::String)
            .max_length(Some(MAX_TEXT))
            .pattern(Some(no_nul_pattern()))
            .description(Some(format!(
                "Text of at most {MAX_TEXT} characters, without NUL (U+0000)"
            )))
            .into()
    }
}

impl utoipa::ToSchema for Text {}

pub use crate::clock::now_ms;

/// A fresh random id such as `run_<24 hex digits>`.
pub(super) fn new_id(prefix: &str) -> String {
    let mut b = [0u8; 12];
    rand::RngCore::fill_bytes(&mut rand::rng(), &mut b);
    format!("{prefix}{}", hex::encode(b))
}

/// Refuses text longer than [`MAX_TEXT`] characters or holding a NUL (U+0000, which a
/// PostgreSQL ledger cannot store), and empty (or blank) text if `required`.
pub(super) fn check_text(what: &str, s: &str, required: bool) -> Result<(), ServiceError> {
    if required && s.trim().is_empty() {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} must not be empty"
        )));
    }
    if s.contains('\0') {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} must not contain NUL (U+0000)"
        )));
    }
    // At most 4 bytes a character: the length in bytes answers for most texts.
    if s.len() > MAX_TEXT && s.chars().count() > MAX_TEXT {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} is longer than {MAX_TEXT} characters"
        )));
    }
    Ok(())
}

/// Refuses an identifier no record can have before it reaches the ledger: ids are generated
/// (`run_<hex>`), and one holding a NUL (U+0000), which a PostgreSQL ledger cannot even compare,
/// names nothing.
pub(super) fn check_id(what: &str, id: &str) -> Result<(), ServiceError> {
    if id.contains('\0') {
        return Err(ServiceError::NotFound(format!("{what} {id:?}")));
    }
    Ok(())
}

/// Credits are stored as SQL integers: anything above `i64::MAX` is refused up front.
pub(super) fn check_credits(what: &str, v: u64) -> Result<(), ServiceError> {
    if v > i64::MAX as u64 {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} {v} is larger than {}",
            i64::MAX
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ranges of [`white_space_class`], read back from it (`\uXXXX\uXXXX-\uXXXX...`).
    fn ranges_of_the_class() -> Vec<(u32, u32)> {
        let class = white_space_class();
        let mut ranges = Vec::new();
        let mut open = None;
        for token in class.split("\\u").skip(1) {
            let (digits, dash) = match token.strip_suffix('-') {
                Some(d) => (d, true),
                None => (token, false),
            };
            let c = u32::from_str_radix(digits, 16).unwrap();
            match (open.take(), dash) {
                (None, true) => open = Some(c),
                (None, false) => ranges.push((c, c)),
                (Some(a), false) => ranges.push((a, c)),
                (Some(_), true) => panic!("a range inside a range: {class}"),
            }
        }
        ranges
    }

    #[test]
    fn the_white_space_of_the_patterns_is_what_trim_removes() {
        let ranges = ranges_of_the_class();
        assert_eq!(ranges.len(), WHITE_SPACE.len());
        for c in (0..=0x10FFFF).filter_map(char::from_u32) {
            let listed = ranges.iter().any(|&(a, b)| (a..=b).contains(&u32::from(c)));
            assert_eq!(listed, c.is_whitespace(), "U+{:04X}", u32::from(c));
        }
        assert_eq!(
            not_blank_pattern(),
            format!("^[^\\u0000]*[^\\u0000{}][^\\u0000]*$", white_space_class())
        );
    }

    #[test]
    fn texts_are_measured_in_characters() {
        let e = "é".repeat(MAX_TEXT);
        assert!(e.len() > MAX_TEXT);
        assert!(check_text("name", &e, true).is_ok());
        assert!(check_text("name", &format!("{e}x"), true).is_err());
        assert!(check_text("name", " \u{3000}\t", true).is_err());
        assert!(check_text("name", " \u{3000}\t", false).is_ok());
        assert!(check_text("name", "\u{1c}", true).is_ok());
        assert!(check_text("name", "a\0b", true).is_err());
        assert!(check_text("label", "\0", false).is_err());
        assert!(check_id("run", "run_\0").is_err_and(|e| e.category().as_str() == "not_found"));
        assert!(check_id("run", "run_1").is_ok());
    }
}
