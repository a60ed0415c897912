//! The JSON types that exist only over HTTP: the error body, the request bodies whose run or account
//! comes from the URL path, and the list wrappers. Everything else is served as the service's own
//! types ([`crate::service`]), which carry their OpenAPI schemas.

use serde::{Deserialize, Serialize};
use stagger_core::DemoMode;
use utoipa::ToSchema;

use crate::service::{AccountSummary, AccountView, KeyView};

/// Error response.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

/// What went wrong.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable snake_case code: `invalid_argument`, `malformed_request`, `unauthenticated`,
    /// `permission_denied`, `not_found`, `budget_exhausted`, `idempotency_mismatch`, `in_flight`,
    /// `run_closed`, `payload_too_large`, `unavailable`, `internal`, ...
    pub code: String,
    /// Human-readable message.
    pub message: String,
}

/// Body of `POST /v1/runs/{run_id}/annotate`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AnnotateBody {
    /// Client-chosen idempotency key (not blank, at most 256 characters): a retry with the same
    /// key and states replays the stored labels without charging again; the same key with other
    /// states is refused with 422.
    #[schema(value_type = crate::service::RequiredText)]
    pub idempotency_key: String,
    /// States to label, each a vector of finite numbers in the run's expert's observation space
    /// (the document a server serves says how many it takes).
    #[schema(min_items = 1)]
    pub states: Vec<Vec<f32>>,
}

/// Body of `POST /v1/runs/{run_id}/demonstrate`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct DemonstrateBody {
    /// Client-chosen idempotency key (same rules as for annotate).
    #[schema(value_type = crate::service::RequiredText)]
    pub idempotency_key: String,
    /// Number of episodes the server rolls out (at most its `limits.max_demo_episodes`).
    #[schema(minimum = 1)]
    pub episodes: u32,
    /// Rollout seed; the same seed gives the same trajectories.
    #[schema(maximum = 18446744073709551615_u64)]
    pub seed: u64,
    /// Sampling mode (default `full`).
    #[serde(default)]
    pub mode: DemoMode,
}

/// Body of `POST /v1/admin/accounts/{account_id}/top-up`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TopUpBody {
    /// Credits to add (positive; the budget stays at most 2^63 - 1).
    #[schema(minimum = 1, maximum = 9223372036854775807_i64)]
    pub amount: u64,
    /// When given (at most 256 characters), the top-up is applied once however often it is
    /// retried.
    #[serde(default)]
    #[schema(value_type = crate::service::Text)]
    pub idempotency_key: String,
}

/// All accounts.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct AccountList {
    /// Accounts, oldest first.
    pub accounts: Vec<AccountView>,
}

/// Body of `POST /v1/admin/accounts/{account_id}/keys`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewKeyBody {
    /// Free text naming the key's holder or use (at most 256 characters; default empty).
    #[serde(default)]
    #[schema(value_type = crate::service::Text)]
    pub label: String,
}

/// An account's API keys.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct KeyList {
    /// Keys, live and revoked, oldest first.
    pub keys: Vec<KeyView>,
}

/// Dashboard: account summaries (the admin sees every account, an account only itself).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct AccountSummaries {
    /// Summaries, oldest account first.
    pub accounts: Vec<AccountSummary>,
}

#[cfg(test)]
mod tests {
    use serde_json::json;
    use stagger_core::{Action, AnnotationKind, Space};

    use super::*;
    use crate::service::{NewAccountParams, OpenRun};

    #[test]
    fn spaces_and_actions_have_their_json_shapes() {
        let s = Space::Box {
            low: vec![-1.5, f32::NEG_INFINITY],
            high: vec![1.5, f32::INFINITY],
        };
        assert_eq!(
            serde_json::to_value(&s).unwrap(),
            json!({"type": "box", "low": [-1.5, null], "high": [1.5, null]})
        );
        assert_eq!(
            serde_json::to_value(Space::Discrete { n: 3 }).unwrap(),
            json!({"type": "discrete", "n": 3})
        );
        assert_eq!(serde_json::to_value(Action::Discrete(2)).unwrap(), json!(2));
        assert_eq!(
            serde_json::to_value(Action::Continuous(vec![0.25, -1.0])).unwrap(),
            json!([0.25, -1.0])
        );
        assert_eq!(
            serde_json::to_value(AnnotationKind::Interactive).unwrap(),
            json!("interactive")
        );
    }

    #[test]
    fn request_bodies_refuse_unknown_fields() {
        let e = serde_json::from_str::<AnnotateBody>(
            r#"{"idempotency_key":"k","states":[[1.0]],"stats":[]}"#,
        );
        assert!(e.is_err());
        let b: DemonstrateBody =
            serde_json::from_str(r#"{"idempotency_key":"k","episodes":2,"seed":7}"#).unwrap();
        assert_eq!(b.mode, DemoMode::Full);
        assert!(serde_json::from_str::<TopUpBody>(r#"{"amount":1,"key":"k"}"#).is_err());
        let r: OpenRun = serde_json::from_str(r#"{"expert":"cartpole"}"#).unwrap();
        assert_eq!(r.expert, "cartpole");
        assert!(serde_json::from_str::<OpenRun>(r#"{"expert":"e","budget":5}"#).is_err());
        assert!(
            serde_json::from_str::<NewAccountParams>(r#"{"name":"a","budget":1,"price":2}"#)
                .is_err()
        );
    }
}
