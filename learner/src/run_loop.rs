//! The run loop every algorithm shares: buying labels within the budget, aggregating them, refitting,
//! evaluating every K annotations, and the learner's own tally of what it paid.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

use stagger_core::{Action, AnnotationKind, Dataset, Env, LabeledState, Model, Policy, Totals};

use crate::annotator::{Annotator, AnnotatorError, DemoMode, DemoTrajectory, RunInfo, Usage};
use crate::config::{Acting, EvalConfig, FullFit, RefitConfig};
use crate::error::LearnerError;
use stagger_core::EvalSummary;

use crate::evaluation::evaluate_policy;
use crate::policies::{Mixture, Sampling, erring};
use crate::progress::Progress;
use crate::purchases::{Purchase, Split};
use crate::seeds::{derive_seed, stream};

/// What the learner has bought and paid, counted on its side (checked against the seller's
/// [`Usage`] through [`Tally::totals`]; its own field names are those of the result files).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Tally {
    /// Offline states bought.
    pub offline: u64,
    /// Interactive states bought.
    pub interactive: u64,
    /// Credits paid for offline states.
    pub offline_cost: u64,
    /// Credits paid for interactive states.
    pub interactive_cost: u64,
}

impl Tally {
    /// Credits paid in total.
    pub fn cost(&self) -> u64 {
        self.offline_cost + self.interactive_cost
    }
    /// Annotations bought in total.
    pub fn annotations(&self) -> u64 {
        self.offline + self.interactive
    }
    /// The counts and costs by kind, in the seller's shape.
    pub fn totals(&self) -> Totals {
        Totals {
            offline_count: self.offline,
            interactive_count: self.interactive,
            offline_cost: self.offline_cost,
            interactive_cost: self.interactive_cost,
        }
    }
    /// True when the server's ledger agrees with this tally exactly.
    pub fn matches(&self, u: &Usage) -> bool {
        u.totals() == self.totals() && u.spent == self.cost()
    }
    /// This tally in the shape of a usage report (budget fields as given).
    pub fn as_usage(&self, budget: u64) -> Usage {
        Usage::from_totals(budget, budget.saturating_sub(self.cost()), self.totals())
    }
}

/// One point of a learning curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// Offline states bought so far.
    pub offline: u64,
    /// Interactive states bought so far.
    pub interactive: u64,
    /// Credits paid so far.
    pub cost: u64,
    /// Evaluation of the current policy.
    pub eval: EvalSummary,
}

/// Why a run stopped.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum StopReason {
    /// The remaining budget cannot pay for the algorithm's next request.
    BudgetSpent,
    /// The server refused a request for lack of budget (nothing of it was charged).
    BudgetExhausted {
        /// The server's message.
        message: String,
    },
    /// The algorithm finished on its own.
    Finished,
    /// The learner's environment failed (see [`LearnerError::Environment`]); the run ended with
    /// what it had learned so far.
    EnvironmentFailed {
        /// The fault.
        message: String,
    },
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::BudgetSpent => f.write_str("the budget cannot pay for another request"),
            StopReason::BudgetExhausted { message } => {
                write!(
                    f,
                    "the server refused a request for lack of budget ({message})"
                )
            }
            StopReason::Finished => f.write_str("the algorithm finished"),
            StopReason::EnvironmentFailed { message } => {
                write!(f, "the environment failed ({message})")
            }
        }
    }
}

/// What a finished session hands back.
pub struct SessionOutcome {
    /// The learning curve.
    pub curve: Vec<EvalPoint>,
    /// What the learner paid.
    pub tally: Tally,
    /// The returned policy.
    pub model: Box<dyn Model>,
    /// Evaluation of the returned policy.
    pub final_eval: EvalSummary,
    /// Why the run stopped.
    pub stop: StopReason,
    /// The aggregate the policy was trained on.
    pub data: Dataset,
    /// Returns of the expert episodes behind the bought demonstrations.
    pub demo_returns: Vec<f64>,
    /// Every bought state, in purchase order.
    pub purchases: Vec<Purchase>,
    /// Every policy update, timed.
    pub fits: Vec<FitTime>,
}

/// A learner whose error rate is set ([`crate::RunConfig::action_noise`]): with probability
/// `epsilon` each action of its rollouts and evaluations is another of its `actions` discrete
/// actions. The default errs never.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SetError {
    /// Probability of a wrong action at each step.
    pub epsilon: f64,
    /// Number of discrete actions (0 for a box: never errs).
    pub actions: usize,
    /// Whether the policy acts by its mean or by draws.
    pub acting: Acting,
}

/// One policy update of a run and how long it took (the learner's own compute, without the
/// environment or the network).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitTime {
    /// Annotations bought when it ran.
    pub annotations: u64,
    /// Labelled states in the aggregate it trained on.
    pub data: usize,
    /// Whether it was a fit from scratch (else warm refits).
    pub from_scratch: bool,
    /// Optimiser steps (gradient steps or table updates) of the update.
    #[serde(default)]
    pub steps: u64,
    /// Wall time of the update, in seconds.
    pub seconds: f64,
}

/// Makes a fresh instance of the learner's environment. A bridged environment's instance comes from
/// the bridge's pool of idle worker processes, so making one per rollout or evaluation is cheap.
pub type EnvMaker = Box<dyn Fn() -> Result<Box<dyn Env>, LearnerError> + Send>;

/// The fixed parts a session is built from.
pub struct SessionParts<'a> {
    /// The seller of labels, with its run already open.
    pub annotator: &'a mut dyn Annotator,
    /// The opened run.
    pub run: RunInfo,
    /// Makes an instance of the learner's environment.
    pub make_env: EnvMaker,
    /// Environments an evaluation steps in parallel (at least one).
    pub eval_workers: usize,
    /// Time limit H of an episode.
    pub horizon: usize,
    /// The policy being learned.
    pub model: Box<dyn Model>,
    /// Credits the run may spend.
    pub budget: u64,
    /// Seed of the run.
    pub seed: u64,
    /// Evaluation settings.
    pub eval: EvalConfig,
    /// Refit settings.
    pub refit: RefitConfig,
    /// Largest number of states in one request.
    pub max_batch: usize,
    /// Model selection: `Some(share)` holds out that share of the bought labels and returns the
    /// checkpoint with the smallest imitation loss on them; `None` returns the last policy.
    pub holdout: Option<f64>,
    /// Keep every iterate and evaluate and return their uniform mixture (one drawn per episode),
    /// Stagger's theoretical output.
    pub mixture_of_iterates: bool,
    /// The learner's set error rate in its rollouts and evaluations.
    pub set_error: SetError,
    /// Where progress is shown.
    pub progress: &'a mut dyn Progress,
}

/// Model selection on held-out labels: which bought labels are held out, and the best checkpoint.
struct Selector {
    share: f64,
    rng: ChaCha8Rng,
    held_out: Dataset,
    best: Option<(f64, Box<dyn Model>)>,
}

/// A learner run in progress: the state every algorithm works on.
pub struct Session<'a> {
    annotator: &'a mut dyn Annotator,
    run: RunInfo,
    make_env: EnvMaker,
    /// The training environment while an episode may be open; evaluations drop it (every algorithm
    /// starts a rollout with `reset_episode` and evaluates only between rollouts), so a bridged
    /// environment's worker serves the evaluation too instead of idling beside it.
    env: Option<Box<dyn Env>>,
    eval_workers: usize,
    horizon: usize,
    model: Box<dyn Model>,
    data: Dataset,
    rng: ChaCha8Rng,
    budget: u64,
    seed: u64,
    eval: EvalConfig,
    eval_seed: u64,
    refit: RefitConfig,
    max_batch: usize,
    progress: &'a mut dyn Progress,
    selection: Option<Selector>,
    iterates: Option<Vec<Arc<dyn Model>>>,
    tally: Tally,
    curve: Vec<EvalPoint>,
    fitted: bool,
    next_eval: u64,
    last_full_fit: u64,
    unrefitted: u64,
    episodes: u64,
    demo_requests: u64,
    stop: Option<StopReason>,
    demo_returns: Vec<f64>,
    purchases: Vec<Purchase>,
    /// Paid requests so far, and the idempotency key of the last.
    requests: u64,
    request_key: Option<String>,
    /// Policy updates so far ([`Session::learn`], [`Session::adopt`]).
    updates: u64,
    action_noise: f64,
    actions: usize,
    acting: Acting,
    fits: Vec<FitTime>,
}

impl<'a> Session<'a> {
    /// Starts a session from its parts (nothing is bought yet).
    pub fn new(parts: SessionParts<'a>) -> Self {
        let every = parts.eval.every;
        Self {
            annotator: parts.annotator,
            run: parts.run,
            make_env: parts.make_env,
            env: None,
            eval_workers: parts.eval_workers.max(1),
            horizon: parts.horizon,
            model: parts.model,
            data: Dataset::new(),
            rng: ChaCha8Rng::seed_from_u64(derive_seed(parts.seed, stream::DECISIONS, 0)),
            budget: parts.budget,
            seed: parts.seed,
            eval_seed: parts.eval.episodes_seed(parts.seed),
            eval: parts.eval,
            refit: parts.refit,
            max_batch: parts.max_batch,
            progress: parts.progress,
            selection: parts.holdout.map(|share| Selector {
                share,
                rng: ChaCha8Rng::seed_from_u64(derive_seed(parts.seed, stream::HOLDOUT, 0)),
                held_out: Dataset::new(),
                best: None,
            }),
            iterates: parts.mixture_of_iterates.then(Vec::new),
            tally: Tally::default(),
            curve: Vec::new(),
            fitted: false,
            next_eval: every,
            last_full_fit: 0,
            unrefitted: 0,
            episodes: 0,
            demo_requests: 0,
            stop: None,
            demo_returns: Vec::new(),
            purchases: Vec::new(),
            requests: 0,
            request_key: None,
            updates: 0,
            action_noise: parts.set_error.epsilon,
            actions: parts.set_error.actions,
            acting: parts.set_error.acting,
            fits: Vec::new(),
        }
    }

    /// Time limit H.
    pub fn horizon(&self) -> usize {
        self.horizon
    }
    /// Prices of the run.
    pub fn prices(&self) -> crate::annotator::Prices {
        self.run.prices
    }
    /// Credits the run may spend in total.
    pub fn budget(&self) -> u64 {
        self.budget
    }
    /// Credits left to spend.
    pub fn remaining(&self) -> u64 {
        self.budget.saturating_sub(self.tally.cost())
    }
    /// What was bought so far.
    pub fn tally(&self) -> Tally {
        self.tally
    }
    /// The aggregate of labelled states (without the held-out ones, when the run selects on them).
    pub fn data(&self) -> &Dataset {
        &self.data
    }
    /// The policy being learned.
    pub fn model(&self) -> &dyn Model {
        self.model.as_ref()
    }
    /// Replaces the policy before anything was fitted (MFTPL-P's ensemble once its bought pool is
    /// known).
    pub fn replace_unfitted(&mut self, model: Box<dyn Model>) {
        debug_assert!(!self.fitted);
        self.model = model;
    }

    /// Replaces the policy with one the algorithm fitted itself (SMILe's mixture), then evaluates
    /// when a multiple of K annotations was crossed, as [`Session::learn`] does.
    pub fn adopt(&mut self, model: Box<dyn Model>) -> Result<(), LearnerError> {
        self.model = model;
        self.updates += 1;
        self.fitted = true;
        self.maybe_evaluate()
    }
    /// The learner's random decisions (time steps, mixture coins).
    pub fn rng(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }
    /// True once the run must stop.
    pub fn stopped(&self) -> bool {
        self.stop.is_some()
    }
    /// Ends the run with `reason` (the first reason given wins).
    pub fn stop(&mut self, reason: StopReason) {
        if self.stop.is_none() {
            self.stop = Some(reason);
        }
    }
    /// How many states of `kind` the remaining budget pays for.
    pub fn affordable(&self, kind: AnnotationKind) -> u64 {
        self.run.prices.affordable(kind, self.remaining())
    }

    /// A fresh episode of the learner's environment, with its seed drawn from the run seed.
    pub fn reset_episode(&mut self) -> Result<(u64, Vec<f32>), LearnerError> {
        let episode = self.episodes;
        self.episodes += 1;
        let env = match &mut self.env {
            Some(env) => env,
            none => none.insert((self.make_env)()?),
        };
        let obs = env.reset(derive_seed(self.seed, stream::TRAIN_EPISODES, episode))?;
        Ok((episode, obs))
    }

    /// A fresh episode rolled out with the current policy for `t` steps: the state at step `t`
    /// (0-based) with its episode, or `None` when the episode ends before it (nothing is bought).
    pub fn roll_to(&mut self, t: usize) -> Result<Option<(Vec<f32>, u64)>, LearnerError> {
        let (episode, mut obs) = self.reset_episode()?;
        for step in 0..t {
            let action = self.policy_act(step, &obs);
            let next = self.env_step(&action)?;
            if next.done() {
                return Ok(None);
            }
            obs = next.obs;
        }
        Ok(Some((obs, episode)))
    }

    /// The current policy's action at step `t` of an episode (its mean, or a draw when the run
    /// acts by draws).
    pub fn policy_act(&mut self, t: usize, obs: &[f32]) -> Action {
        let a = match self.acting {
            Acting::Mean => self.model.act_at(t, obs, &mut self.rng),
            Acting::Sample => self.model.sample_at(t, obs, &mut self.rng),
        };
        erring::err(a, self.actions, self.action_noise, &mut self.rng)
    }

    /// A sample of the current policy's action distribution (an ensemble acts with a uniformly drawn
    /// member).
    pub fn policy_sample(&mut self, obs: &[f32]) -> Action {
        let a = self.model.sample(obs, &mut self.rng);
        erring::err(a, self.actions, self.action_noise, &mut self.rng)
    }

    /// One step of the learner's environment.
    pub fn env_step(&mut self, action: &Action) -> Result<stagger_core::Step, LearnerError> {
        let env = self.env.as_mut().ok_or_else(|| {
            LearnerError::Setup(
                "a step outside an episode (after an evaluation, reset first)".into(),
            )
        })?;
        Ok(env.step(action)?)
    }

    /// The environments of an evaluation: the training environment is given back first (its
    /// episode ends), then `eval_workers` instances are made (the caller drops them after).
    fn eval_envs(&mut self) -> Result<Vec<Box<dyn Env>>, LearnerError> {
        self.env = None;
        (0..self.eval_workers).map(|_| (self.make_env)()).collect()
    }

    /// Buys `episodes` expert demonstrations and adds every delivered state to the aggregate as
    /// offline. `Ok(None)` means the budget ran out (nothing charged) and the run is stopped.
    pub fn demonstrate(
        &mut self,
        episodes: u32,
        mode: DemoMode,
    ) -> Result<Option<Vec<DemoTrajectory>>, LearnerError> {
        self.buy_demonstrations(episodes, mode, true)
    }

    /// Buys `episodes` full expert demonstrations (charged offline like any other) that are not
    /// added to the aggregate: MFTPL-P's perturbation pool. `Ok(None)` as for
    /// [`Session::demonstrate`].
    pub fn demonstrate_pool(&mut self, episodes: u32) -> Result<Option<Dataset>, LearnerError> {
        let Some(trajectories) = self.buy_demonstrations(episodes, DemoMode::Full, false)? else {
            return Ok(None);
        };
        let mut pool = Dataset::new();
        let mut index = 0;
        for (episode, traj) in trajectories.iter().enumerate() {
            for s in &traj.steps {
                let item = LabeledState {
                    state: s.state.clone(),
                    action: s.action.clone(),
                    kind: AnnotationKind::Offline,
                    t: s.t,
                    episode: episode as u64,
                };
                self.record(&item, index, Split::Pool);
                index += 1;
                pool.push(item);
            }
        }
        Ok(Some(pool))
    }

    fn buy_demonstrations(
        &mut self,
        episodes: u32,
        mode: DemoMode,
        aggregate: bool,
    ) -> Result<Option<Vec<DemoTrajectory>>, LearnerError> {
        let seed = derive_seed(self.seed, stream::DEMOS, self.demo_requests);
        self.demo_requests += 1;
        let demo = match self.annotator.demonstrate(episodes, seed, mode) {
            Ok(d) => d,
            Err(AnnotatorError::BudgetExhausted(message)) => {
                self.stop(StopReason::BudgetExhausted { message });
                return Ok(None);
            }
            Err(e) => return Err(e.into()),
        };
        let states = demo.states();
        self.tally.offline += states;
        self.tally.offline_cost += demo.charged;
        self.requests += 1;
        self.request_key = demo.key.clone();
        let mut index = 0;
        for traj in demo.trajectories.iter().filter(|_| aggregate) {
            self.demo_returns.push(traj.episode_return);
            let episode = self.episodes;
            self.episodes += 1;
            for s in &traj.steps {
                self.add(
                    LabeledState {
                        state: s.state.clone(),
                        action: s.action.clone(),
                        kind: AnnotationKind::Offline,
                        t: s.t,
                        episode,
                    },
                    index,
                );
                index += 1;
            }
        }
        self.report_progress();
        Ok(Some(demo.trajectories))
    }

    /// Buys interactive labels of `states` (state, time step, episode), in requests of at most
    /// `max_batch`, adding each to the aggregate. Refuses without buying anything when the remaining
    /// budget cannot pay for all of them; `Ok(None)` means the run is stopped.
    pub fn annotate(
        &mut self,
        states: Vec<(Vec<f32>, u32, u64)>,
    ) -> Result<Option<Vec<Action>>, LearnerError> {
        if (states.len() as u64) > self.affordable(AnnotationKind::Interactive) {
            self.stop(StopReason::BudgetSpent);
            return Ok(None);
        }
        let mut actions = Vec::with_capacity(states.len());
        for chunk in states.chunks(self.max_batch) {
            let batch: Vec<Vec<f32>> = chunk.iter().map(|(s, _, _)| s.clone()).collect();
            let labels = match self.annotator.annotate(&batch) {
                Ok(l) => l,
                Err(AnnotatorError::BudgetExhausted(message)) => {
                    self.stop(StopReason::BudgetExhausted { message });
                    return Ok(None);
                }
                Err(e) => return Err(e.into()),
            };
            self.tally.interactive += chunk.len() as u64;
            self.tally.interactive_cost += labels.charged;
            self.requests += 1;
            self.request_key = labels.key;
            let labelled = chunk.iter().cloned().zip(labels.actions);
            for (index, ((state, t, episode), action)) in labelled.enumerate() {
                self.add(
                    LabeledState {
                        state,
                        action: action.clone(),
                        kind: AnnotationKind::Interactive,
                        t,
                        episode,
                    },
                    index as u32,
                );
                actions.push(action);
            }
        }
        self.report_progress();
        Ok(Some(actions))
    }

    /// Adds a bought label (the `index`-th state of the last paid request) to the aggregate, or to
    /// the held-out labels (with the run's share), and records the purchase.
    fn add(&mut self, item: LabeledState, index: u32) {
        let held_out = self
            .selection
            .as_mut()
            .is_some_and(|sel| sel.rng.random::<f64>() < sel.share);
        match &mut self.selection {
            Some(sel) if held_out => {
                sel.held_out.push(item.clone());
                self.record(&item, index, Split::HeldOut);
            }
            _ => {
                self.record(&item, index, Split::Train);
                self.data.push(item);
            }
        }
    }

    /// Records `item`, the `index`-th state of the last paid request, as bought.
    fn record(&mut self, item: &LabeledState, index: u32, split: Split) {
        let unit_cost = self.run.prices.of(item.kind);
        self.purchases.push(Purchase {
            run_id: self.run.run_id.clone(),
            request: self.requests,
            idempotency_key: self.request_key.clone(),
            index,
            kind: item.kind,
            unit_cost,
            t: item.t,
            episode: item.episode,
            round: self.updates,
            split,
            state: item.state.clone(),
            action: item.action.clone(),
        });
    }

    /// Updates the policy after `new` annotations were added: the first fit and the periodic full
    /// fits are from scratch, all others are warm-started refits (one per `refit_every` new
    /// annotations, each a bounded amount of work). Then evaluates when a multiple of K was crossed.
    pub fn learn(&mut self, new: u64) -> Result<(), LearnerError> {
        if self.data.is_empty() {
            return Ok(());
        }
        self.updates += 1;
        let n = self.tally.annotations();
        let full_due = match self.refit.full_fit {
            FullFit::Never => false,
            FullFit::Every { annotations } => n / annotations > self.last_full_fit / annotations,
            FullFit::Doubling => n >= 2 * self.last_full_fit,
        };
        let started = std::time::Instant::now();
        let from_scratch = !self.fitted || full_due;
        let mut steps = 0u64;
        if from_scratch {
            steps += self.model.fit(&self.data)?.steps as u64;
            self.fitted = true;
            self.last_full_fit = n;
            self.unrefitted = 0;
        } else {
            self.unrefitted += new;
            while self.unrefitted >= self.refit.refit_every {
                steps += self.model.refit(&self.data)?.steps as u64;
                self.unrefitted -= self.refit.refit_every;
            }
        }
        self.fits.push(FitTime {
            annotations: n,
            data: self.data.len(),
            from_scratch,
            steps,
            seconds: started.elapsed().as_secs_f64(),
        });
        if let Some(iterates) = &mut self.iterates {
            iterates.push(Arc::from(self.model.boxed_clone()));
        }
        self.maybe_evaluate()
    }

    fn maybe_evaluate(&mut self) -> Result<(), LearnerError> {
        let n = self.tally.annotations();
        if n >= self.next_eval {
            self.evaluate_now()?;
            self.next_eval = (n / self.eval.every + 1) * self.eval.every;
        }
        Ok(())
    }

    /// The mixture of the iterates so far, when the run returns it (`None`: the current policy).
    fn mixture(&self) -> Option<Mixture> {
        self.iterates
            .as_ref()
            .filter(|it| !it.is_empty())
            .map(|it| Mixture::uniform_per_episode(it.clone()))
    }

    /// With model selection, scores the policy the run would return now on the held-out labels and
    /// keeps a copy of it when it is the best so far (every evaluation point does this; DAgger also
    /// after every round). Without, does nothing.
    pub fn checkpoint(&mut self) -> Result<(), LearnerError> {
        if self.selection.is_none() || !self.fitted {
            return Ok(());
        }
        let mixture = self.mixture();
        let output: &dyn Model = match &mixture {
            Some(m) => m,
            None => self.model.as_ref(),
        };
        if let Some(sel) = &mut self.selection {
            let loss = held_out_loss(output, &sel.held_out)?;
            if sel.best.as_ref().is_none_or(|(b, _)| loss < *b) {
                sel.best = Some((loss, output.boxed_clone()));
            }
        }
        Ok(())
    }

    /// Return of the policy the run would return now on the run's evaluation episodes
    /// (environment reward only).
    fn evaluate_output(&mut self) -> Result<EvalSummary, LearnerError> {
        let mut envs = self.eval_envs()?;
        let mixture = self.mixture();
        let output: &dyn Policy = match &mixture {
            Some(m) => m,
            None => self.model.as_ref(),
        };
        let drawn = Sampling { inner: output };
        let output: &dyn Policy = match self.acting {
            Acting::Mean => output,
            Acting::Sample => &drawn,
        };
        if self.action_noise > 0.0 {
            let erring = erring::Erring {
                inner: output,
                actions: self.actions,
                epsilon: self.action_noise,
            };
            return evaluate_policy(&mut envs, &erring, self.eval.episodes, self.eval_seed);
        }
        evaluate_policy(&mut envs, output, self.eval.episodes, self.eval_seed)
    }

    fn evaluate_now(&mut self) -> Result<(), LearnerError> {
        self.checkpoint()?;
        let eval = self.evaluate_output()?;
        self.progress.evaluated(eval.mean);
        self.curve.push(EvalPoint {
            offline: self.tally.offline,
            interactive: self.tally.interactive,
            cost: self.tally.cost(),
            eval,
        });
        Ok(())
    }

    fn report_progress(&mut self) {
        self.progress.spent(self.tally.cost(), self.budget);
    }

    /// Draws `t` uniformly in `1..=H`.
    pub fn draw_step(&mut self) -> usize {
        self.rng.random_range(1..=self.horizon)
    }

    /// Ends the session: the last curve point (if the last annotations were not evaluated yet) and
    /// the evaluation of the returned policy.
    pub fn finish(mut self) -> Result<SessionOutcome, LearnerError> {
        if let Some(StopReason::EnvironmentFailed { .. }) = &self.stop {
            // The environment is what failed: no more episodes; the last evaluation stands.
            let final_eval = self
                .curve
                .last()
                .map_or_else(EvalSummary::none, |p| p.eval.clone());
            return Ok(self.into_outcome(final_eval));
        }
        if !self.fitted && !self.data.is_empty() {
            self.model.fit(&self.data)?;
            self.fitted = true;
        }
        let n = self.tally.annotations();
        let last = self.curve.last().map(|p| p.offline + p.interactive);
        if last != Some(n) && n > 0 {
            self.evaluate_now()?;
        }
        // The returned policy: the best checkpoint, else the mixture of the iterates, else the last.
        if let Some(mixture) = self.mixture() {
            self.model = Box::new(mixture);
            self.iterates = None;
        }
        if let Some((_, best)) = self.selection.as_mut().and_then(|s| s.best.take()) {
            self.model = best;
        }
        let final_eval = self.evaluate_output()?;
        Ok(self.into_outcome(final_eval))
    }

    fn into_outcome(self, final_eval: EvalSummary) -> SessionOutcome {
        SessionOutcome {
            curve: self.curve,
            tally: self.tally,
            model: self.model,
            final_eval,
            stop: self.stop.unwrap_or(StopReason::Finished),
            data: self.data,
            demo_returns: self.demo_returns,
            purchases: self.purchases,
            fits: self.fits,
        }
    }
}

/// The imitation loss of `policy` on held-out labels: the 0-1 loss for discrete actions, the mean
/// squared error for continuous ones (infinite with no held-out label, so any later checkpoint
/// with labels wins).
fn held_out_loss(policy: &dyn Policy, held_out: &Dataset) -> Result<f64, LearnerError> {
    let Some(first) = held_out.items.first() else {
        return Ok(f64::INFINITY);
    };
    Ok(match first.action {
        Action::Discrete(_) => stagger_core::zero_one_loss(policy, held_out),
        Action::Continuous(_) => stagger_core::squared_error(policy, held_out)
            .map_err(|e| LearnerError::Setup(format!("held-out loss: {e}")))?,
    })
}
