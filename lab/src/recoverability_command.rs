//! The `recoverability` command: the expert's `mu` estimated in process
//! (`stagger_core::recoverability`), printed as text or JSON.

use anyhow::{Context, Result};
use stagger_core::recoverability::{RecoverabilityConfig, estimate};
use stagger_core::registry;

use crate::cli::RecoverabilityArgs;

/// Runs `stagger-learner recoverability`.
pub fn run_recoverability(args: RecoverabilityArgs) -> Result<()> {
    let expert_name = args.expert.clone().unwrap_or_else(|| args.env.clone());
    let mut env =
        registry::make_env(&args.env).with_context(|| format!("environment {}", args.env))?;
    let expert =
        registry::make_expert(&expert_name).with_context(|| format!("expert {expert_name}"))?;
    let config = RecoverabilityConfig {
        states: args.states,
        box_actions: args.box_actions,
        seed: args.seed,
        ..RecoverabilityConfig::default()
    };
    let r = estimate(env.as_mut(), expert.as_ref(), &config)
        .with_context(|| format!("estimating {expert_name}'s recoverability in {}", args.env))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "recoverability of {expert_name} in {}: mu-hat (largest gap) {:.3} [{:.3}, {:.3}], \
             95th percentile {:.3} [{:.3}, {:.3}], mean {:.3}; {} states, {} deviation episodes, \
             seed {} (95 % bootstrap intervals over the states; the largest gap of a sample is a \
             lower estimate of mu)",
            args.env,
            r.max.value,
            r.max.lo,
            r.max.hi,
            r.p95.value,
            r.p95.lo,
            r.p95.hi,
            r.mean,
            r.states,
            r.deviations,
            args.seed
        );
    }
    Ok(())
}
