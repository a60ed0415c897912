//! Forward Training's non-stationary policy: one model per time step, model `t` fitted only on the
//! labelled states of step `t` and acting only at step `t`.

use rand::RngCore;
use stagger_core::{Action, Dataset, FitError, FitReport, Model, Policy};

use super::bundle_models;

/// One model per time step `0..H`, all of one class.
pub struct PerStep {
    /// An unfitted model of the class: every step's model starts as a copy of it.
    template: Box<dyn Model>,
    steps: Vec<Option<Box<dyn Model>>>,
    /// Labelled states of each step at its last fit.
    fitted_on: Vec<usize>,
}

impl PerStep {
    /// `horizon` steps, each fitted from a copy of `template` when its first labels arrive.
    pub fn new(template: Box<dyn Model>, horizon: usize) -> Self {
        Self {
            template,
            steps: (0..horizon).map(|_| None).collect(),
            fitted_on: vec![0; horizon],
        }
    }

    /// Steps that have a fitted policy.
    pub fn fitted_steps(&self) -> Vec<usize> {
        (0..self.steps.len())
            .filter(|t| self.steps[*t].is_some())
            .collect()
    }

    /// The policy acting at step `t`: step `t`'s own, else (only outside training, when an
    /// evaluation runs before every step has its policy) the nearest fitted earlier step's, else the
    /// unfitted template.
    fn at(&self, t: usize) -> &dyn Model {
        let t = t.min(self.steps.len().saturating_sub(1));
        self.steps[..=t]
            .iter()
            .rev()
            .find_map(|m| m.as_deref())
            .unwrap_or(self.template.as_ref())
    }

    /// Fits the steps whose labels changed since their last fit (all of them when `all`); only
    /// those steps' labels are copied out of the aggregate.
    fn fit_steps(&mut self, data: &Dataset, all: bool) -> Result<FitReport, FitError> {
        let horizon = self.steps.len();
        let mut counts = vec![0usize; horizon];
        for item in &data.items {
            let t = item.t as usize;
            if t >= horizon {
                return Err(FitError::Mismatch(format!(
                    "a labelled state of step {t} beyond the horizon {horizon}"
                )));
            }
            counts[t] += 1;
        }
        let mut report = FitReport::default();
        for (t, &n) in counts.iter().enumerate() {
            if n == 0 || (!all && n == self.fitted_on[t]) {
                continue;
            }
            let d = Dataset {
                items: data
                    .items
                    .iter()
                    .filter(|i| i.t as usize == t)
                    .cloned()
                    .collect(),
            };
            let mut model = self.template.boxed_clone();
            let r = model.fit(&d)?;
            report.steps += r.steps;
            report.loss = r.loss;
            self.steps[t] = Some(model);
            self.fitted_on[t] = n;
        }
        Ok(report)
    }
}

impl Policy for PerStep {
    /// Outside an episode's time line, the policy of step 0.
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.at(0).act(obs, rng)
    }
    fn act_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.at(t).act(obs, rng)
    }
    fn sample_at(&self, t: usize, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.at(t).sample(obs, rng)
    }
}

impl Model for PerStep {
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.fit_steps(data, true)
    }
    /// Fits (from scratch: a step's labels are few) only the steps that got new labels.
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.fit_steps(data, false)
    }
    fn boxed_clone(&self) -> Box<dyn Model> {
        Box::new(PerStep {
            template: self.template.boxed_clone(),
            steps: self
                .steps
                .iter()
                .map(|m| m.as_ref().map(|m| m.boxed_clone()))
                .collect(),
            fitted_on: self.fitted_on.clone(),
        })
    }
    /// Every fitted step's model under `step.<t>`.
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        bundle_models(
            "stagger-per-step/v1",
            "step",
            self.steps
                .iter()
                .enumerate()
                .filter_map(|(t, m)| m.as_deref().map(|m| (t, m))),
        )
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use stagger_core::{AnnotationKind, LabeledState, Space, TabularConfig, TabularModel};

    use super::*;

    fn label(t: u32, action: usize) -> LabeledState {
        LabeledState {
            state: vec![0.0],
            action: Action::Discrete(action),
            kind: AnnotationKind::Interactive,
            t,
            episode: 0,
        }
    }

    #[test]
    fn the_policy_of_step_t_acts_at_step_t_only() {
        let space = Space::Discrete { n: 4 };
        let template = Box::new(
            TabularModel::new(TabularConfig::default(), &Space::Discrete { n: 1 }, &space).unwrap(),
        );
        let mut p = PerStep::new(template, 3);
        // The same state is labelled differently at each step.
        let mut d = Dataset::new();
        d.extend([label(0, 1), label(1, 2), label(2, 3)]);
        p.fit(&d).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let acts: Vec<Action> = (0..3).map(|t| p.act_at(t, &[0.0], &mut rng)).collect();
        assert_eq!(acts, [1, 2, 3].map(Action::Discrete));
        // A refit touches only the steps whose labels changed.
        d.push(label(1, 0));
        d.push(label(1, 0));
        p.refit(&d).unwrap();
        assert_eq!(p.act_at(1, &[0.0], &mut rng), Action::Discrete(0));
        assert_eq!(p.act_at(2, &[0.0], &mut rng), Action::Discrete(3));
        // A rollout uses the policy of each step at that step.
        assert_eq!(p.fitted_steps(), vec![0, 1, 2]);
        d.push(label(7, 0));
        assert!(matches!(p.fit(&d), Err(FitError::Mismatch(_))));
        assert!(p.to_safetensors().is_ok());
    }
}
