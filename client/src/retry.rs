//! The same request again after a transient failure. The caller builds every attempt from the same
//! request, so a retry carries the same idempotency key and the server replays instead of charging
//! twice.

use std::future::Future;
use std::time::Duration;

use crate::error::ClientError;

/// How hard to try.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RetryPolicy {
    /// Retries after a transient failure (default 6).
    pub max_retries: u32,
    /// First backoff delay, doubled after each retry (default 50 ms).
    pub backoff_initial: Duration,
    /// Longest backoff delay (default 2 s).
    pub backoff_max: Duration,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        Self {
            max_retries: 6,
            backoff_initial: Duration::from_millis(50),
            backoff_max: Duration::from_secs(2),
        }
    }
}

/// Calls `attempt` again after each transient failure ([`ClientError::is_transient`]: a lost
/// connection, UNAVAILABLE, ABORTED, a missed deadline, and a rate limit after the delay it asks
/// for), with exponential backoff, up to `policy.max_retries` times. Returns the result and the
/// retries made; when the retries run out, the last failure with
/// [`ClientError::gave_up_after`] set to the attempts made.
pub async fn retry<T, F, Fut>(policy: &RetryPolicy, mut attempt: F) -> (Result<T, ClientError>, u64)
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, ClientError>>,
{
    let mut delay = policy.backoff_initial;
    let mut retries = 0u64;
    loop {
        match attempt().await {
            Ok(v) => return (Ok(v), retries),
            Err(mut e) if e.is_transient() => {
                if retries >= u64::from(policy.max_retries) {
                    e.gave_up_after = Some(retries as u32 + 1);
                    return (Err(e), retries);
                }
                retries += 1;
                // A rate-limited refusal says how long until a request passes: no sooner.
                let wait = e.retry_after.map_or(delay, |asked| asked.max(delay));
                tokio::time::sleep(wait).await;
                delay = (delay * 2).min(policy.backoff_max);
            }
            Err(e) => return (Err(e), retries),
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use tonic::Code;

    use super::*;

    fn fast() -> RetryPolicy {
        RetryPolicy {
            backoff_initial: Duration::from_millis(1),
            backoff_max: Duration::from_millis(4),
            max_retries: 3,
        }
    }

    /// Fails with each status of `script` in turn, then succeeds; records the key of every attempt.
    fn scripted(
        script: Vec<Code>,
        keys: Arc<Mutex<Vec<String>>>,
    ) -> impl FnMut() -> std::future::Ready<Result<u64, ClientError>> {
        let key = "r:7".to_owned();
        let mut n = 0;
        move || {
            keys.lock().unwrap().push(key.clone());
            n += 1;
            std::future::ready(match script.get(n - 1) {
                Some(code) => Err(ClientError::grpc(&tonic::Status::new(*code, "scripted"))),
                None => Ok(42),
            })
        }
    }

    /// Runs `f` on a runtime whose clock is paused: sleeps end at once and the clock jumps by
    /// their length, so the waits are measured exactly and take no time.
    fn block<T>(f: impl Future<Output = T>) -> T {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .start_paused(true)
            .build()
            .unwrap()
            .block_on(f)
    }

    #[test]
    fn transient_errors_are_retried_with_the_same_idempotency_key() {
        let keys = Arc::new(Mutex::new(Vec::new()));
        let script = vec![
            Code::Unavailable,
            Code::DeadlineExceeded,
            Code::Aborted,
            Code::Cancelled,
            Code::Unknown,
        ];
        let policy = RetryPolicy {
            max_retries: 5,
            ..fast()
        };
        let (r, retries) = block(retry(&policy, scripted(script, keys.clone())));
        assert_eq!(r.unwrap(), 42);
        assert_eq!(retries, 5);
        assert_eq!(*keys.lock().unwrap(), vec!["r:7"; 6]);
    }

    #[test]
    fn retries_give_up_after_the_limit() {
        let keys = Arc::new(Mutex::new(Vec::new()));
        let (r, retries) = block(retry(
            &fast(),
            scripted(vec![Code::Unavailable; 9], keys.clone()),
        ));
        let e = r.unwrap_err();
        assert_eq!(e.gave_up_after, Some(4), "{e:?}");
        assert_eq!(e.status, crate::Status::Grpc(Code::Unavailable));
        assert_eq!(retries, 3);
        assert_eq!(keys.lock().unwrap().len(), 4);
    }

    #[test]
    fn refusals_are_not_retried() {
        for code in [
            Code::ResourceExhausted,
            Code::Unauthenticated,
            Code::InvalidArgument,
        ] {
            let keys = Arc::new(Mutex::new(Vec::new()));
            let (r, retries) = block(retry(&fast(), scripted(vec![code], keys.clone())));
            let e = r.unwrap_err();
            assert_eq!(
                (e.status, e.gave_up_after, retries),
                (crate::Status::Grpc(code), None, 0)
            );
            assert_eq!(keys.lock().unwrap().len(), 1);
        }
    }

    #[test]
    fn a_rate_limited_call_is_retried_after_the_delay_it_asks_for() {
        let mut limited = tonic::Status::resource_exhausted("rate limited");
        limited
            .metadata_mut()
            .insert("x-stagger-error", "rate_limited".parse().unwrap());
        limited
            .metadata_mut()
            .insert("x-stagger-retry-after-ms", "30".parse().unwrap());
        let mut calls = 0;
        let policy = fast();
        let ((r, retries), waited) = block(async {
            let start = tokio::time::Instant::now();
            let out = retry(&policy, || {
                calls += 1;
                std::future::ready(if calls == 1 {
                    Err(ClientError::grpc(&limited))
                } else {
                    Ok(7)
                })
            })
            .await;
            (out, start.elapsed())
        });
        assert_eq!((r.unwrap(), retries), (7, 1));
        // Exactly the asked 30 ms (more than the 1 ms backoff), on the runtime's paused clock.
        assert_eq!(waited, Duration::from_millis(30));
    }
}
