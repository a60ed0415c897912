//! Conversions between protobuf messages and the service's own types. The core values inside them
//! (spaces, actions, prices, usage, demonstrations) convert with the impls of `stagger_proto::convert`.

use stagger_proto::v1 as pb;
use tonic::Status;

use crate::service::types::*;

/// The catalogue as a message.
pub fn catalog(c: CatalogView) -> pb::Catalog {
    pb::Catalog {
        experts: c
            .experts
            .into_iter()
            .map(|e| pb::ExpertInfo {
                name: e.name,
                environment: e.environment.unwrap_or_default(),
                description: e.description,
                observation_space: Some((&e.observation_space).into()),
                action_space: Some((&e.action_space).into()),
                default_prices: Some(e.default_prices.into()),
                reference_return: e.reference_return,
            })
            .collect(),
        environments: c
            .environments
            .into_iter()
            .map(|e| pb::EnvironmentInfo {
                name: e.name,
                description: e.description,
                observation_space: Some((&e.observation_space).into()),
                action_space: Some((&e.action_space).into()),
                horizon: e.horizon,
            })
            .collect(),
    }
}

/// A run as a message.
pub fn run(r: RunView) -> pb::Run {
    pb::Run {
        run_id: r.run_id,
        account_id: r.account_id,
        expert: r.expert,
        environment: r.environment,
        prices: Some(r.prices.into()),
        budget_cap: r.budget_cap,
        closed: r.closed,
        label: r.label,
        created_at_ms: r.created_at_ms,
        usage: Some(r.usage.into()),
    }
}

/// An account as a message.
pub fn account(a: AccountView) -> pb::Account {
    pb::Account {
        account_id: a.account_id,
        name: a.name,
        budget: a.budget,
        spent: a.spent,
        offline_price: a.offline_price,
        interactive_price: a.interactive_price,
        created_at_ms: a.created_at_ms,
    }
}

/// An open-run request.
pub fn open_run(r: pb::OpenRunRequest) -> OpenRun {
    OpenRun {
        expert: r.expert,
        environment: Some(r.environment).filter(|s| !s.is_empty()),
        budget_cap: r.budget_cap,
        label: r.label,
    }
}

/// An annotate request.
pub fn annotate(r: pb::AnnotateRequest) -> AnnotateParams {
    AnnotateParams {
        run_id: r.run_id,
        idempotency_key: r.idempotency_key,
        states: r.states.into_iter().map(|s| s.values).collect(),
    }
}

/// An annotate response.
pub fn annotation(a: Annotation) -> pb::AnnotateResponse {
    pb::AnnotateResponse {
        idempotency_key: a.idempotency_key,
        actions: a.actions.into_iter().map(Into::into).collect(),
        charged: a.charged,
        replayed: a.replayed,
    }
}

/// A demonstrate request; an unknown mode number is refused.
pub fn demonstrate(r: pb::DemonstrateRequest) -> Result<DemonstrateParams, Status> {
    let mode = stagger_proto::convert::demo_mode(r.mode, r.every).map_err(|e| {
        super::to_status(&crate::error::ServiceError::InvalidArgument(e.to_string()))
    })?;
    Ok(DemonstrateParams {
        run_id: r.run_id,
        idempotency_key: r.idempotency_key,
        episodes: r.episodes,
        seed: r.seed,
        mode,
    })
}

/// An API key (without the key) as a message.
pub fn api_key(k: KeyView) -> pb::ApiKey {
    pb::ApiKey {
        key_id: k.key_id,
        account_id: k.account_id,
        label: k.label,
        created_at_ms: k.created_at_ms,
        revoked_at_ms: k.revoked_at_ms,
    }
}
