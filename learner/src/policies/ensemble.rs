//! An ensemble of K models of one class, each fitted on its own resample of the aggregate, in
//! parallel across the machine's cores.
//!
//! - **Bootstrap** (Bootstrap-DAgger): each member sees every labelled state `c ~ Poisson(1)` times,
//!   with `c` drawn once per (member, state) from the run's seed. That is the online form of the
//!   bootstrap (Oza and Russell's online bagging): a member's resample has the aggregate's size on
//!   average, and it persists and grows as labels arrive, so warm refits keep each member on its
//!   own resample instead of a fresh one per refit (which would erase the members' differences).
//! - **Perturb** (MFTPL-P): each member sees the whole aggregate plus its own perturbation set of
//!   `Poisson(m)` states (or exactly `m`, as the Bootstrap-DAgger paper's code does) drawn with
//!   replacement from an explorative pool of labelled states. A new perturbation set is drawn at
//!   every from-scratch fit; warm refits keep the current one.
//!
//! Rollouts act with a uniformly drawn member at every step ([`Policy::sample`]); the ensemble's own
//! action ([`Policy::act`], used for evaluation and as the returned policy) is the members' mean
//! action (continuous) or majority vote (discrete, ties to the smaller action) for
//! [`Combine::Mean`], or a uniformly drawn member per step for [`Combine::Mixture`].

use std::sync::Arc;

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson};
use stagger_core::{Action, Dataset, FitError, FitReport, Model, Policy};

use super::bundle_models;
use crate::config::PerturbationDraw;
use crate::seeds::{derive_seed, stream};

/// How each member's training data is drawn from the aggregate.
#[derive(Clone)]
pub enum Resample {
    /// Poisson(1) counts per (member, state): the online bootstrap.
    Bootstrap,
    /// The aggregate plus `Poisson(m)` (or `m`) states of `pool` per member.
    Perturb {
        /// The explorative pool of labelled states.
        pool: Arc<Dataset>,
        /// Size of a perturbation set (its mean when drawn).
        m: f64,
        /// How the size is drawn.
        draw: PerturbationDraw,
    },
}

/// How the ensemble acts as one policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Combine {
    /// Mean action or majority vote (Bootstrap-DAgger's evaluation).
    Mean,
    /// A uniformly drawn member per step (MFTPL-P's mixture).
    Mixture,
}

/// K members, their resamples and how they combine.
pub struct Ensemble {
    members: Vec<Box<dyn Model>>,
    data: Vec<Dataset>,
    /// Aggregate states already given to the members' resamples.
    seen: usize,
    resample: Resample,
    combine: Combine,
    seed: u64,
    /// From-scratch fits so far (each draws new perturbation sets).
    full_fits: u64,
    threads: usize,
}

impl Ensemble {
    /// An ensemble of `members` (fresh models of one class, each with its own initialisation seed);
    /// `seed` fixes the resampling.
    pub fn new(
        members: Vec<Box<dyn Model>>,
        resample: Resample,
        combine: Combine,
        seed: u64,
    ) -> Result<Self, FitError> {
        if members.is_empty() {
            return Err(FitError::Config(
                "an ensemble needs at least one member".into(),
            ));
        }
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(members.len());
        Ok(Self {
            data: vec![Dataset::new(); members.len()],
            members,
            seen: 0,
            resample,
            combine,
            seed,
            full_fits: 0,
            threads,
        })
    }

    /// Trains the members on this many threads at most (default: the machine's cores).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.set_threads(threads);
        self
    }

    /// See [`Ensemble::with_threads`].
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.clamp(1, self.members.len());
    }

    /// The members.
    pub fn members(&self) -> &[Box<dyn Model>] {
        &self.members
    }

    /// The training data of each member (its resample, or the aggregate plus its perturbation).
    pub fn member_data(&self) -> &[Dataset] {
        &self.data
    }

    /// Poisson(1) count of aggregate state `index` in member `k`'s bootstrap resample.
    fn bootstrap_count(&self, k: usize, index: usize) -> usize {
        let s = derive_seed(self.seed, stream::ENSEMBLE, (k as u64) << 40 | index as u64);
        let one = Poisson::new(1.0).expect("a valid rate");
        one.sample(&mut ChaCha8Rng::seed_from_u64(s)) as usize
    }

    /// Gives the aggregate's states from `self.seen` on to every member's resample.
    fn extend(&mut self, aggregate: &Dataset) {
        for index in self.seen..aggregate.len() {
            let item = &aggregate.items[index];
            for k in 0..self.members.len() {
                let copies = match self.resample {
                    Resample::Bootstrap => self.bootstrap_count(k, index),
                    Resample::Perturb { .. } => 1,
                };
                for _ in 0..copies {
                    self.data[k].push(item.clone());
                }
            }
        }
        self.seen = aggregate.len();
    }

    /// Rebuilds every member's data from scratch (new perturbation sets).
    fn rebuild(&mut self, aggregate: &Dataset) -> Result<(), FitError> {
        self.seen = 0;
        for (k, data) in self.data.iter_mut().enumerate() {
            *data = Dataset::new();
            if let Resample::Perturb { pool, m, draw } = &self.resample {
                let s = derive_seed(self.seed, stream::ENSEMBLE, self.full_fits << 32 | k as u64);
                let mut rng = ChaCha8Rng::seed_from_u64(s);
                let size = match draw {
                    PerturbationDraw::Poisson => Poisson::new(*m)
                        .map_err(|e| FitError::Config(format!("perturbation size: {e}")))?
                        .sample(&mut rng) as usize,
                    PerturbationDraw::Fixed => m.round() as usize,
                };
                if !pool.is_empty() {
                    for _ in 0..size {
                        data.push(pool.items[rng.random_range(0..pool.len())].clone());
                    }
                }
            }
        }
        self.full_fits += 1;
        self.extend(aggregate);
        Ok(())
    }

    /// Runs `f` on every member with its data, `threads` members at a time; the first error wins.
    fn train(
        &mut self,
        f: impl Fn(&mut dyn Model, &Dataset) -> Result<FitReport, FitError> + Sync,
    ) -> Result<FitReport, FitError> {
        let threads = self.threads;
        let mut slots: Vec<Slot<'_>> = self.members.iter_mut().zip(self.data.iter()).collect();
        let reports: Vec<Result<FitReport, FitError>> = if threads <= 1 {
            slots.into_iter().map(|(m, d)| fit_one(&f, m, d)).collect()
        } else {
            // Member i goes to thread i % threads, so the work is balanced and each member's fit
            // depends only on its own data and seed (the result does not depend on `threads`).
            let mut groups: Vec<Vec<(usize, Slot<'_>)>> =
                (0..threads).map(|_| Vec::new()).collect();
            for (i, slot) in slots.drain(..).enumerate() {
                groups[i % threads].push((i, slot));
            }
            let f = &f;
            let mut out: Vec<(usize, Result<FitReport, FitError>)> = std::thread::scope(|scope| {
                let handles: Vec<_> = groups
                    .into_iter()
                    .map(|group| {
                        scope.spawn(move || {
                            group
                                .into_iter()
                                .map(|(i, (m, d))| (i, fit_one(f, m, d)))
                                .collect::<Vec<_>>()
                        })
                    })
                    .collect();
                handles
                    .into_iter()
                    .flat_map(|h| h.join().expect("an ensemble training thread panicked"))
                    .collect()
            });
            out.sort_by_key(|(i, _)| *i);
            out.into_iter().map(|(_, r)| r).collect()
        };
        let mut total = FitReport::default();
        let n = reports.len() as f64;
        for r in reports {
            let r = r?;
            total.steps += r.steps;
            total.loss += r.loss / n;
        }
        Ok(total)
    }
}

/// A member and its training data, as one training thread takes them.
type Slot<'a> = (&'a mut Box<dyn Model>, &'a Dataset);

fn fit_one(
    f: &(impl Fn(&mut dyn Model, &Dataset) -> Result<FitReport, FitError> + Sync),
    m: &mut Box<dyn Model>,
    d: &Dataset,
) -> Result<FitReport, FitError> {
    if d.is_empty() {
        // A member whose resample drew nothing yet keeps its current parameters.
        return Ok(FitReport::default());
    }
    f(m.as_mut(), d)
}

impl Clone for Ensemble {
    fn clone(&self) -> Self {
        Ensemble {
            members: self.members.iter().map(|m| m.boxed_clone()).collect(),
            data: self.data.clone(),
            seen: self.seen,
            resample: self.resample.clone(),
            combine: self.combine,
            seed: self.seed,
            full_fits: self.full_fits,
            threads: self.threads,
        }
    }
}

impl Policy for Ensemble {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        match self.combine {
            Combine::Mixture => self.sample(obs, rng),
            Combine::Mean => {
                let actions: Vec<Action> = self.members.iter().map(|m| m.act(obs, rng)).collect();
                combine_mean(&actions)
            }
        }
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        let k = rng.random_range(0..self.members.len());
        self.members[k].act(obs, rng)
    }
}

/// The mean of continuous actions, or the most frequent discrete action (ties to the smaller).
fn combine_mean(actions: &[Action]) -> Action {
    match &actions[0] {
        Action::Discrete(_) => {
            let n = actions.iter().map(Action::index).max().unwrap_or(0) + 1;
            let mut votes = vec![0usize; n];
            for a in actions {
                votes[a.index()] += 1;
            }
            let best = votes
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
                .map_or(0, |(i, _)| i);
            Action::Discrete(best)
        }
        Action::Continuous(first) => {
            let mut mean = vec![0.0f32; first.len()];
            for a in actions {
                if let Action::Continuous(v) = a {
                    for (m, x) in mean.iter_mut().zip(v) {
                        *m += x;
                    }
                }
            }
            let k = actions.len() as f32;
            Action::Continuous(mean.into_iter().map(|m| m / k).collect())
        }
    }
}

impl Model for Ensemble {
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.rebuild(data)?;
        self.train(|m, d| m.fit(d))
    }
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        if data.len() < self.seen {
            return self.fit(data);
        }
        self.extend(data);
        self.train(|m, d| m.refit(d))
    }
    fn boxed_clone(&self) -> Box<dyn Model> {
        Box::new(self.clone())
    }
    /// Every member under `member.<k>`.
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        let kind = match self.resample {
            Resample::Bootstrap => "bootstrap",
            Resample::Perturb { .. } => "perturb",
        };
        let format = format!(
            "stagger-ensemble/v1 resample={kind} combine={:?}",
            self.combine
        );
        bundle_models(
            &format,
            "member",
            self.members.iter().map(|m| m.as_ref()).enumerate(),
        )
    }
}

#[cfg(test)]
mod tests {
    use stagger_core::{AnnotationKind, LabeledState, MlpConfig, PolicyClass, Space};

    use super::*;

    fn data(n: usize) -> Dataset {
        let mut d = Dataset::new();
        for i in 0..n {
            let x = (i as f32 / n as f32) * 2.0 - 1.0;
            d.push(LabeledState {
                state: vec![x, -x],
                action: Action::Continuous(vec![x.sin()]),
                kind: AnnotationKind::Interactive,
                t: i as u32,
                episode: 0,
            });
        }
        d
    }

    fn members(k: usize) -> Vec<Box<dyn Model>> {
        let class = PolicyClass::Mlp(MlpConfig {
            hidden: vec![8],
            min_fit_steps: 50,
            fit_epochs: 5,
            refit_steps: 5,
            ..MlpConfig::default()
        });
        let obs = Space::uniform_box(2, -1.0, 1.0);
        let act = Space::uniform_box(1, -1.0, 1.0);
        (0..k)
            .map(|i| class.build(&obs, &act, 100 + i as u64).unwrap())
            .collect()
    }

    fn params(e: &Ensemble) -> Vec<Vec<u8>> {
        e.members()
            .iter()
            .map(|m| m.to_safetensors().unwrap())
            .collect()
    }

    #[test]
    fn bootstrap_resamples_differ_persist_and_average_the_aggregate_size() {
        let mut e = Ensemble::new(members(5), Resample::Bootstrap, Combine::Mean, 3).unwrap();
        let d = data(400);
        e.fit(&d).unwrap();
        let sizes: Vec<usize> = e.member_data().iter().map(Dataset::len).collect();
        let mean = sizes.iter().sum::<usize>() as f64 / 5.0;
        assert!((mean - 400.0).abs() < 40.0, "{sizes:?}");
        assert!(sizes.windows(2).any(|w| w[0] != w[1]), "{sizes:?}");
        assert_ne!(e.member_data()[0], e.member_data()[1]);
        // A warm refit after new labels keeps each resample and extends it with the new states'
        // own counts: the same as resampling the whole grown aggregate from scratch.
        let before = e.member_data()[0].clone();
        let grown = data(400);
        let mut grown_more = grown.clone();
        grown_more.extend(data(50).items);
        e.refit(&grown_more).unwrap();
        assert_eq!(&e.member_data()[0].items[..before.len()], &before.items[..]);
        let mut fresh = Ensemble::new(members(5), Resample::Bootstrap, Combine::Mean, 3).unwrap();
        fresh.fit(&grown_more).unwrap();
        assert_eq!(fresh.member_data(), e.member_data());
        // The members are different policies.
        let p = params(&e);
        assert!(p.windows(2).all(|w| w[0] != w[1]));
    }

    #[test]
    fn training_in_parallel_gives_the_members_of_training_in_sequence() {
        let d = data(200);
        let mut one = Ensemble::new(members(4), Resample::Bootstrap, Combine::Mean, 9)
            .unwrap()
            .with_threads(1);
        let mut two = Ensemble::new(members(4), Resample::Bootstrap, Combine::Mean, 9)
            .unwrap()
            .with_threads(2);
        one.fit(&d).unwrap();
        two.fit(&d).unwrap();
        one.refit(&d).unwrap();
        two.refit(&d).unwrap();
        assert_eq!(params(&one), params(&two));
    }

    #[test]
    fn perturbation_sets_come_from_the_pool_and_are_redrawn_at_full_fits() {
        let mut pool = data(30);
        for item in &mut pool.items {
            item.kind = AnnotationKind::Offline;
        }
        let resample = Resample::Perturb {
            pool: Arc::new(pool.clone()),
            m: 20.0,
            draw: PerturbationDraw::Poisson,
        };
        let mut e = Ensemble::new(members(3), resample, Combine::Mixture, 4).unwrap();
        let d = data(100);
        e.fit(&d).unwrap();
        let first: Vec<Dataset> = e.member_data().to_vec();
        for m in &first {
            let offline = m.count(AnnotationKind::Offline);
            assert!(offline > 0 && offline < 60, "{offline}");
            assert_eq!(m.count(AnnotationKind::Interactive), 100);
        }
        assert_ne!(first[0], first[1]);
        e.refit(&d).unwrap();
        assert_eq!(
            e.member_data(),
            &first[..],
            "a warm refit keeps the perturbation"
        );
        e.fit(&d).unwrap();
        assert_ne!(
            e.member_data(),
            &first[..],
            "a full fit draws new perturbations"
        );
    }

    #[test]
    fn a_fixed_perturbation_set_has_exactly_m_pool_states_per_member() {
        let mut pool = data(30);
        for item in &mut pool.items {
            item.kind = AnnotationKind::Offline;
        }
        let resample = Resample::Perturb {
            pool: Arc::new(pool),
            m: 13.4,
            draw: PerturbationDraw::Fixed,
        };
        let mut e = Ensemble::new(members(4), resample, Combine::Mixture, 4).unwrap();
        let d = data(50);
        for _ in 0..3 {
            e.fit(&d).unwrap();
            for m in e.member_data() {
                assert_eq!(m.count(AnnotationKind::Offline), 13);
                assert_eq!(m.count(AnnotationKind::Interactive), 50);
            }
        }
        assert_ne!(
            e.member_data()[0],
            e.member_data()[1],
            "each member draws its own"
        );
    }

    #[test]
    fn the_ensemble_acts_by_mean_or_vote_and_samples_a_member() {
        assert_eq!(
            combine_mean(&[
                Action::Continuous(vec![1.0, 0.0]),
                Action::Continuous(vec![3.0, 2.0])
            ]),
            Action::Continuous(vec![2.0, 1.0])
        );
        let votes = [2, 1, 2, 0, 1].map(Action::Discrete);
        assert_eq!(combine_mean(&votes), Action::Discrete(1));
        assert_eq!(
            combine_mean(&[2, 2, 0].map(Action::Discrete)),
            Action::Discrete(2)
        );
        let mut e = Ensemble::new(members(3), Resample::Bootstrap, Combine::Mean, 1).unwrap();
        e.fit(&data(100)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let obs = [0.3, -0.3];
        let each: Vec<Action> = e.members().iter().map(|m| m.act(&obs, &mut rng)).collect();
        assert_eq!(e.act(&obs, &mut rng), combine_mean(&each));
        let sampled: std::collections::BTreeSet<String> = (0..60)
            .map(|_| format!("{:?}", e.sample(&obs, &mut rng)))
            .collect();
        assert_eq!(sampled.len(), 3, "every member gets drawn: {sampled:?}");
        assert!(e.to_safetensors().is_ok());
    }
}
