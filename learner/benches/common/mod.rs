//! What the learner's benches share: expert-labelled cartpole states.

use stagger_core::registry;
use stagger_core::{Action, AnnotationKind, Dataset, LabeledState};

/// Expert-labelled cartpole states, from noisy expert rollouts (so states are varied).
pub fn dataset(n: usize) -> Dataset {
    let mut env = registry::make_env("cartpole").expect("cartpole");
    let expert = registry::make_expert("cartpole").expect("expert");
    let mut data = Dataset::new();
    let mut episode = 0u64;
    while data.len() < n {
        let mut obs = env.reset(episode).unwrap();
        for t in 0.. {
            let a = expert.act(&obs);
            data.push(LabeledState {
                state: obs.clone(),
                action: a.clone(),
                kind: AnnotationKind::Interactive,
                t,
                episode,
            });
            // Every 7th step acts wrongly so rollouts leave the expert's path.
            let act = if t % 7 == 3 {
                Action::Discrete(1 - a.index())
            } else {
                a
            };
            let step = env.step(&act).unwrap();
            if step.done() || data.len() >= n {
                break;
            }
            obs = step.obs;
        }
        episode += 1;
    }
    data
}
