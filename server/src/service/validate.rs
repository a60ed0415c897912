//! Input checks shared by the operations, and the ids and clock that new records get.

use std::time::{SystemTime, UNIX_EPOCH};

use crate::error::ServiceError;

/// Longest accepted idempotency key, label or account name.
const MAX_TEXT: usize = 256;

/// Unix milliseconds now.
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// A fresh random id such as `run_<24 hex digits>`.
pub(super) fn new_id(prefix: &str) -> String {
    let mut b = [0u8; 12];
    rand::RngCore::fill_bytes(&mut rand::rng(), &mut b);
    format!("{prefix}{}", hex::encode(b))
}

/// Refuses text longer than [`MAX_TEXT`], and empty (or blank) text if `required`.
pub(super) fn check_text(what: &str, s: &str, required: bool) -> Result<(), ServiceError> {
    if required && s.trim().is_empty() {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} must not be empty"
        )));
    }
    if s.len() > MAX_TEXT {
        return Err(ServiceError::InvalidArgument(format!(
            "{what} is longer than {MAX_TEXT} bytes"
        )));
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
