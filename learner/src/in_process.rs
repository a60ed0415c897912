//! An in-process seller of labels: a core expert and its environment with the server's accounting
//! (whole requests charged or refused, hard budget), for unit tests of the algorithms.

use std::sync::Arc;

use stagger_core::{AnnotationKind, Env, Expert};

use crate::annotator::{
    Annotator, AnnotatorError, DemoMode, Demonstration, Labels, Prices, RunInfo, RunSpec, Usage,
};

/// Labels from an expert held in this process, charged like the annotation server would.
pub struct InProcessAnnotator {
    env: Box<dyn Env>,
    expert: Arc<dyn Expert>,
    prices: Prices,
    budget: u64,
    usage: Usage,
    run: Option<RunInfo>,
    runs_opened: u64,
    requests: u64,
    /// The expert's reference return, computed at the first run.
    reference: Option<Option<f64>>,
}

impl InProcessAnnotator {
    /// A seller rolling `expert` out in `env` (time-limited), with `budget` credits at `prices`.
    pub fn new(env: Box<dyn Env>, expert: Arc<dyn Expert>, prices: Prices, budget: u64) -> Self {
        Self {
            env,
            expert,
            prices,
            budget,
            usage: Usage::default(),
            run: None,
            runs_opened: 0,
            requests: 0,
            reference: None,
        }
    }

    /// Number of charging requests served so far (refused ones included).
    pub fn requests(&self) -> u64 {
        self.requests
    }

    fn limit(&self) -> u64 {
        match self.run.as_ref().and_then(|r| r.budget_cap) {
            Some(cap) => cap.min(self.budget),
            None => self.budget,
        }
    }

    fn charge(&mut self, offline: u64, interactive: u64) -> Result<u64, AnnotatorError> {
        let cost = self.prices.cost_of(offline, interactive);
        let limit = self.limit();
        if self.usage.spent + cost > limit {
            return Err(AnnotatorError::BudgetExhausted(format!(
                "request costs {cost} credits, {} remaining",
                limit - self.usage.spent
            )));
        }
        self.usage.spent += cost;
        self.usage.offline_count += offline;
        self.usage.interactive_count += interactive;
        self.usage.offline_cost += self.prices.cost(AnnotationKind::Offline, offline);
        self.usage.interactive_cost += self.prices.cost(AnnotationKind::Interactive, interactive);
        Ok(cost)
    }
}

impl Annotator for InProcessAnnotator {
    fn open_run(&mut self, spec: &RunSpec) -> Result<RunInfo, AnnotatorError> {
        self.runs_opened += 1;
        // As the server publishes it: the expert's mean return over its reference episodes.
        let reference_return = *self.reference.get_or_insert_with(|| {
            stagger_core::expert_reference(self.env.as_mut(), self.expert.as_ref())
                .ok()
                .map(|s| s.mean)
        });
        let info = RunInfo {
            run_id: format!("in-process-{}", self.runs_opened),
            prices: self.prices,
            budget_cap: spec.budget_cap,
            reference_return,
        };
        self.run = Some(info.clone());
        self.usage = Usage::default();
        Ok(info)
    }

    fn demonstrate(
        &mut self,
        episodes: u32,
        seed: u64,
        mode: DemoMode,
    ) -> Result<Demonstration, AnnotatorError> {
        if self.run.is_none() {
            return Err(AnnotatorError::NoRun);
        }
        self.requests += 1;
        // Roll out first, then charge the whole request, as the server does, with the server's
        // own rollout, seeds and sampling (the environment is time-limited), stopping as the
        // server does once the demonstration delivers more than the budget pays for.
        let price = self.prices.offline;
        let affordable = (price > 0).then(|| self.limit().saturating_sub(self.usage.spent) / price);
        let trajectories = stagger_core::roll_out_demonstration(
            self.env.as_mut(),
            self.expert.as_ref(),
            stagger_core::DemoSpec {
                episodes,
                seed,
                mode,
            },
            price,
            usize::MAX,
            affordable,
        )
        .map_err(|e| match e {
            stagger_core::DemoError::Unaffordable { affordable } => {
                AnnotatorError::BudgetExhausted(format!(
                    "the demonstration delivers more than the {affordable} states the budget pays for"
                ))
            }
            e => AnnotatorError::Malformed(e.to_string()),
        })?;
        let states: u64 = trajectories.iter().map(|t| t.steps.len() as u64).sum();
        let charged = self.charge(states, 0)?;
        Ok(Demonstration {
            trajectories,
            charged,
            key: None,
        })
    }

    fn annotate(&mut self, states: &[Vec<f32>]) -> Result<Labels, AnnotatorError> {
        if self.run.is_none() {
            return Err(AnnotatorError::NoRun);
        }
        self.requests += 1;
        let space = self.expert.observation_space();
        for (i, s) in states.iter().enumerate() {
            space.check(s).map_err(|e| AnnotatorError::Refused {
                code: "InvalidArgument".into(),
                message: format!("state {i}: {e}"),
            })?;
        }
        let charged = self.charge(0, states.len() as u64)?;
        Ok(Labels {
            actions: self.expert.act_batch(states),
            charged,
            key: None,
        })
    }

    fn usage(&mut self) -> Result<Usage, AnnotatorError> {
        let limit = self.limit();
        Ok(Usage {
            budget: limit,
            remaining: limit - self.usage.spent,
            ..self.usage
        })
    }

    fn close_run(&mut self) -> Result<(), AnnotatorError> {
        self.run.take().map(|_| ()).ok_or(AnnotatorError::NoRun)
    }
}
