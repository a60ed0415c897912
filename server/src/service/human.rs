//! The annotation page's operations: who an annotator is, the waiting states, a person's label,
//! and the human experts' counters for the dashboard. Annotators sign in with a key of the
//! configuration's `[annotators]` (or the admin key, as `admin`), each seeing and labelling only
//! the human experts listed for them; account keys cannot answer for the expert they pay.

use stagger_core::Action;

use super::Service;
use super::types::Caller;
use crate::auth;
use crate::error::ServiceError;
use crate::experts::human::{AnnotatorScope, HumanStats, LabelReceipt, PendingItem};

/// Most waiting states one queue read returns.
pub const MAX_QUEUE_PAGE: usize = 100;

impl Service {
    /// The annotator of an `Authorization: Bearer` header and the experts they answer for: a
    /// configured annotator, or `admin` (every expert) for the admin key. Anything else is
    /// unauthenticated.
    pub fn annotator(&self, authorization: Option<&str>) -> Result<AnnotatorScope, ServiceError> {
        let key = auth::parse_bearer(authorization)?;
        let hash = auth::hash_key(key);
        if auth::same_secret(&hash, &self.admin_key_hash) {
            return Ok(AnnotatorScope::everything("admin"));
        }
        self.config
            .annotators
            .iter()
            .find(|(_, a)| auth::same_secret(&hash, &a.key_sha256))
            .map(|(name, a)| AnnotatorScope {
                name: name.clone(),
                experts: a.experts.as_ref().map(|e| e.iter().cloned().collect()),
            })
            .ok_or_else(|| {
                ServiceError::Unauthenticated(
                    "not an annotator's key (annotators are listed in the server's \
                     [annotators] configuration)"
                        .into(),
                )
            })
    }

    /// At most `limit` (and [`MAX_QUEUE_PAGE`]) states waiting for people that `annotator`
    /// answers for, in turns across the accounts that asked.
    pub fn human_queue(&self, annotator: &AnnotatorScope, limit: usize) -> Vec<PendingItem> {
        self.catalog
            .human_desk()
            .pending(limit.clamp(1, MAX_QUEUE_PAGE), annotator)
    }

    /// A person's action for a waiting state.
    pub fn give_label(
        &self,
        annotator: &AnnotatorScope,
        id: u64,
        action: Action,
    ) -> Result<LabelReceipt, ServiceError> {
        let receipt = self.catalog.human_desk().label(id, action, annotator)?;
        metrics::counter!("stagger_human_labels_total").increment(1);
        Ok(receipt)
    }

    /// The human experts' queues and the annotators' counters (admin only: they are the
    /// server's, not an account's).
    pub fn human_stats(&self, caller: &Caller) -> Result<HumanStats, ServiceError> {
        Self::require_admin(caller)?;
        Ok(self.catalog.human_desk().stats())
    }
}
