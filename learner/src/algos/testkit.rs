//! A tiny world for the algorithms' unit tests: a corridor whose expert never fails, where a wrong
//! action ends the episode at once (so early-ending episodes happen), and a memorising model.

use std::collections::HashMap;
use std::sync::Arc;

use rand::{Rng, RngCore};
use stagger_core::{
    Action, Dataset, Env, EnvFault, Expert, FitError, FitReport, Model, Policy, Space, Step,
};

use crate::annotator::{Annotator, Prices, RunSpec};
use crate::config::{EvalConfig, RefitConfig};
use crate::in_process::InProcessAnnotator;
use crate::progress::NoProgress;
use crate::run_loop::{Session, SessionOutcome, SessionParts};

/// Corridor length (states) and time limit.
pub const N: usize = 12;
pub const H: usize = 8;

/// The correct action in state `s`.
pub fn correct(s: usize) -> usize {
    (s * 7 + 3) % 3
}

pub struct Corridor {
    obs_space: Space,
    act_space: Space,
    s: usize,
    t: usize,
}

impl Corridor {
    pub fn new() -> Self {
        Self {
            obs_space: Space::Discrete { n: N },
            act_space: Space::Discrete { n: 3 },
            s: 0,
            t: 0,
        }
    }
}

impl Env for Corridor {
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.s = (seed % 4) as usize;
        self.t = 0;
        Ok(vec![self.s as f32])
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        self.t += 1;
        let ok = action.index() == correct(self.s);
        if ok {
            self.s = (self.s + 1) % N;
        }
        Ok(Step {
            obs: vec![self.s as f32],
            reward: if ok { 1.0 } else { 0.0 },
            terminated: !ok,
            truncated: ok && self.t >= H,
        })
    }
}

pub struct CorridorExpert {
    obs_space: Space,
    act_space: Space,
}

impl Expert for CorridorExpert {
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn act(&self, obs: &[f32]) -> Action {
        Action::Discrete(correct(obs[0] as usize))
    }
}

/// Memorises labels; unseen states act uniformly at random. `bias` makes members of an ensemble
/// distinguishable: an unseen state acts `bias` when it is set.
#[derive(Clone, Default)]
pub struct Memo {
    pub bias: Option<usize>,
    pub table: HashMap<usize, usize>,
    pub fits: usize,
    pub refits: usize,
}

impl Policy for Memo {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        match (self.table.get(&(obs[0] as usize)), self.bias) {
            (Some(&a), _) => Action::Discrete(a),
            (None, Some(b)) => Action::Discrete(b),
            (None, None) => Action::Discrete(rng.random_range(0..3)),
        }
    }
}

impl Model for Memo {
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.fits += 1;
        self.table = data
            .items
            .iter()
            .map(|i| (i.state[0] as usize, i.action.index()))
            .collect();
        Ok(FitReport::default())
    }
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.refits += 1;
        let fits = self.fits;
        self.fit(data)?;
        self.fits = fits;
        Ok(FitReport::default())
    }
    fn boxed_clone(&self) -> Box<dyn Model> {
        Box::new(self.clone())
    }
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        Ok(Vec::new())
    }
}

/// The seller for the corridor.
pub fn annotator(prices: Prices, budget: u64) -> InProcessAnnotator {
    InProcessAnnotator::new(
        Box::new(Corridor::new()),
        Arc::new(CorridorExpert {
            obs_space: Space::Discrete { n: N },
            act_space: Space::Discrete { n: 3 },
        }),
        prices,
        budget,
    )
}

/// How a test session differs from the plain one: its model, model selection, the mixture of
/// iterates.
pub struct Options {
    pub model: Box<dyn Model>,
    pub holdout: Option<f64>,
    pub mixture_of_iterates: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            model: Box::new(Memo::default()),
            holdout: None,
            mixture_of_iterates: false,
        }
    }
}

impl Options {
    /// The defaults with this model.
    pub fn model(model: Box<dyn Model>) -> Self {
        Self {
            model,
            ..Self::default()
        }
    }
}

/// Opens a run on `annotator` and runs `algo` in a fresh session with a [`Memo`] model.
pub fn run_with(
    annotator: &mut InProcessAnnotator,
    budget: u64,
    seed: u64,
    algo: impl FnOnce(&mut Session<'_>) -> Result<(), crate::error::LearnerError>,
) -> Result<SessionOutcome, crate::error::LearnerError> {
    run_with_options(annotator, budget, seed, Options::default(), algo)
}

/// [`run_with`] with these options.
pub fn run_with_options(
    annotator: &mut InProcessAnnotator,
    budget: u64,
    seed: u64,
    options: Options,
    algo: impl FnOnce(&mut Session<'_>) -> Result<(), crate::error::LearnerError>,
) -> Result<SessionOutcome, crate::error::LearnerError> {
    let run = annotator.open_run(&RunSpec {
        expert: "corridor".into(),
        environment: String::new(),
        budget_cap: Some(budget),
        label: String::new(),
    })?;
    let mut progress = NoProgress;
    let mut s = Session::new(SessionParts {
        annotator,
        run,
        make_env: Box::new(|| Ok(Box::new(Corridor::new()))),
        eval_workers: 1,
        horizon: H,
        model: options.model,
        budget,
        seed,
        eval: EvalConfig {
            every: 5,
            episodes: 4,
            seed: Some(99),
        },
        refit: RefitConfig::default(),
        max_batch: 4,
        holdout: options.holdout,
        mixture_of_iterates: options.mixture_of_iterates,
        set_error: Default::default(),
        progress: &mut progress,
    });
    algo(&mut s)?;
    s.finish()
}

pub const UNIT: Prices = Prices {
    offline: 1,
    interactive: 1,
};

/// The labelled time steps of each episode of `data`, in order.
pub fn steps_per_episode(data: &Dataset) -> std::collections::BTreeMap<u64, Vec<u32>> {
    let mut m: std::collections::BTreeMap<u64, Vec<u32>> = Default::default();
    for i in &data.items {
        m.entry(i.episode).or_default().push(i.t);
    }
    m
}
