//! The decision-tree policy class: CART trees grown by `smartcore`.
//!
//! - Discrete actions: one classification tree (Gini impurity) whose leaves hold an action index.
//! - Continuous actions of dimension `d`: `d` regression trees (squared error), one per action
//!   dimension (`smartcore` has no multi-output tree); the prediction is clipped to the action
//!   space's bounds (infinite bounds clip nothing).
//! - Observations are the features as they are: a box state's values, or a discrete state's index as
//!   one feature.
//!
//! Trees cannot be warm-started: [`Model::fit`] grows them from scratch on the whole dataset, and so
//! does a [`Model::refit`] that refits at all. Because the learner refits once per new annotation, a
//! refit keeps the current trees until the dataset has grown by the factor `1 + refit_growth` since
//! the last fit (see [`TreeConfig::refit_growth`]), which makes the amortised cost of a refit per
//! annotation a constant number of fits' worth of work per item instead of a full fit each time.
//!
//! Before the first fit the policy acts with a fixed fallback: uniformly at random (with the `rng`
//! given to `act`) on discrete actions, the centre of the box on continuous ones (0 on an unbounded
//! dimension, clipped to a half-bounded one). A state of the wrong length gets the same fallback.
//!
//! Fitting is deterministic: the trees consider every feature at every split (no random feature
//! subsets). The classification tree takes the features in index order; the regression trees take
//! them in an order shuffled by a generator seeded with the model's seed, which only decides between
//! equally good splits. The same data and seed give the same trees.
//!
//! Cost: the regression trees sort once and grow in about `O(n d log n)`; `smartcore`'s
//! classification tree rescans all `n` states at every node, about `O(n d nodes)` (measured here:
//! 4 ms for 2 000 four-dimensional states, 0.14 s for 20 000, 1.7 s for 100 000; acting is ~0.1 µs).

use std::collections::BTreeMap;
use std::sync::Arc;

use rand::{Rng, RngCore};
use serde::{Deserialize, Serialize};
use smartcore::linalg::basic::matrix::DenseMatrix;
use smartcore::tree::decision_tree_classifier::{
    DecisionTreeClassifier, DecisionTreeClassifierParameters, SplitCriterion,
};
use smartcore::tree::decision_tree_regressor::{
    DecisionTreeRegressor, DecisionTreeRegressorParameters,
};

use crate::dataset::{Dataset, LabeledState};
use crate::policy::{FitError, FitReport, Model, Policy};
use crate::space::{Action, Space};

/// Hyper-parameters of the tree class.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TreeConfig {
    /// Maximum depth of a tree (the root is depth 1 in `smartcore`'s count); `None` grows until the
    /// leaves are pure or too small to split. Default `Some(12)`; 0 is refused.
    pub max_depth: Option<u16>,
    /// Minimum number of training states in a leaf (default 1; 0 is refused).
    pub min_samples_leaf: usize,
    /// Minimum number of training states in a node for it to be split (default 2; below 2 is
    /// refused: a node of one state cannot be split).
    pub min_samples_split: usize,
    /// Relative growth of the dataset since the last fit at which [`Model::refit`] grows new trees
    /// (default 1/8: a refit on `n` states refits only once there are at least `n * 9/8`; 0 refits
    /// on every call). A refit on a dataset that was not grown by appending (it shrank or its items
    /// changed) always refits. Must be finite and non-negative.
    pub refit_growth: f64,
}

impl Default for TreeConfig {
    fn default() -> Self {
        Self {
            max_depth: Some(12),
            min_samples_leaf: 1,
            min_samples_split: 2,
            refit_growth: 0.125,
        }
    }
}

impl TreeConfig {
    /// Refuses values that make no sense (a depth of 0, empty leaves, splitting single states, a
    /// negative or non-finite growth factor).
    pub fn validate(&self) -> Result<(), FitError> {
        if self.max_depth == Some(0) {
            return Err(FitError::Config(
                "tree max_depth must be at least 1 (or none for unlimited)".into(),
            ));
        }
        if self.min_samples_leaf == 0 {
            return Err(FitError::Config(
                "tree min_samples_leaf must be at least 1".into(),
            ));
        }
        if self.min_samples_split < 2 {
            return Err(FitError::Config(format!(
                "tree min_samples_split must be at least 2, got {}",
                self.min_samples_split
            )));
        }
        if !self.refit_growth.is_finite() || self.refit_growth < 0.0 {
            return Err(FitError::Config(format!(
                "tree refit_growth must be finite and non-negative, got {}",
                self.refit_growth
            )));
        }
        Ok(())
    }

    fn classifier_parameters(&self, seed: u64) -> DecisionTreeClassifierParameters {
        DecisionTreeClassifierParameters {
            criterion: SplitCriterion::Gini,
            max_depth: self.max_depth,
            min_samples_leaf: self.min_samples_leaf,
            min_samples_split: self.min_samples_split,
            seed: Some(seed),
        }
    }

    fn regressor_parameters(&self, seed: u64) -> DecisionTreeRegressorParameters {
        DecisionTreeRegressorParameters {
            max_depth: self.max_depth,
            min_samples_leaf: self.min_samples_leaf,
            min_samples_split: self.min_samples_split,
            seed: Some(seed),
        }
    }
}

type Matrix = DenseMatrix<f64>;
type Classifier = DecisionTreeClassifier<f64, u32, Matrix, Vec<u32>>;
type Regressor = DecisionTreeRegressor<f64, f64, Matrix, Vec<f64>>;

/// The fitted trees, as `to_safetensors` writes them (`kind` tags the variant).
#[derive(Debug, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum Fitted {
    /// Not fitted yet: the fallback action.
    Unfitted,
    /// Every label of the data was this action (a classification tree needs two classes).
    Constant {
        /// The action.
        action: usize,
    },
    /// A classification tree over the action indices.
    Classifier {
        /// `smartcore`'s tree.
        tree: Classifier,
    },
    /// One regression tree per action dimension.
    Regressors {
        /// `smartcore`'s trees, in dimension order.
        trees: Vec<Regressor>,
    },
}

/// A decision-tree policy and its fitting oracle. Clones share the fitted trees (they are never
/// changed in place: a fit replaces them).
#[derive(Debug, Clone)]
pub struct TreeModel {
    config: TreeConfig,
    obs_space: Space,
    action_space: Space,
    seed: u64,
    fitted: Arc<Fitted>,
    /// Number of items of the last fit, and the last of them, to tell an appended dataset from a
    /// changed one.
    fitted_len: usize,
    last_fitted: Option<LabeledState>,
}

impl TreeModel {
    /// An unfitted tree model for these spaces; `seed` orders the features the trees consider.
    pub fn new(
        config: TreeConfig,
        obs_space: &Space,
        action_space: &Space,
        seed: u64,
    ) -> Result<Self, FitError> {
        config.validate()?;
        if obs_space.dim() == 0 {
            return Err(FitError::Config(
                "the tree class needs an observation space of dimension at least 1".into(),
            ));
        }
        match action_space {
            Space::Discrete { n } if *n == 0 => {
                return Err(FitError::Config("the action space is empty".into()));
            }
            Space::Discrete { n } if u32::try_from(*n).is_err() => {
                return Err(FitError::Config(format!(
                    "the tree class supports at most {} discrete actions, got {n}",
                    u32::MAX
                )));
            }
            Space::Box { low, high } if low.is_empty() || low.len() != high.len() => {
                return Err(FitError::Config(format!(
                    "the tree class needs a box action space of dimension at least 1 with as many \
                     upper as lower bounds, got {} and {}",
                    low.len(),
                    high.len()
                )));
            }
            _ => {}
        }
        Ok(Self {
            config,
            obs_space: obs_space.clone(),
            action_space: action_space.clone(),
            seed,
            fitted: Arc::new(Fitted::Unfitted),
            fitted_len: 0,
            last_fitted: None,
        })
    }

    /// True once a fit has grown trees (or found a single label).
    pub fn is_fitted(&self) -> bool {
        !matches!(*self.fitted, Fitted::Unfitted)
    }

    /// Number of dataset items the current trees were grown on (0 before the first fit).
    pub fn fitted_len(&self) -> usize {
        self.fitted_len
    }

    /// The action before the first fit (see the module documentation).
    fn fallback(&self, rng: &mut dyn RngCore) -> Action {
        match &self.action_space {
            Space::Discrete { n } => Action::Discrete(rng.random_range(0..*n)),
            Space::Box { low, high } => Action::Continuous(
                low.iter()
                    .zip(high)
                    .map(|(&lo, &hi)| {
                        if lo.is_finite() && hi.is_finite() {
                            lo + (hi - lo) / 2.0
                        } else {
                            clip(0.0, lo, hi)
                        }
                    })
                    .collect(),
            ),
        }
    }

    /// Checks that an item fits the spaces: the state is an element of the observation space (a
    /// valid index for a discrete one), the action an index of the discrete action space or a finite
    /// vector of the box's dimension (out-of-bounds labels are allowed; predictions are clipped).
    fn check_item(&self, index: usize, item: &LabeledState) -> Result<(), FitError> {
        self.obs_space.check(&item.state).map_err(|e| {
            FitError::Mismatch(format!("item {index}: state {:?}: {e}", item.state))
        })?;
        let fits = match (&self.action_space, &item.action) {
            (Space::Discrete { n }, Action::Discrete(a)) => a < n,
            (Space::Box { low, .. }, Action::Continuous(v)) => {
                v.len() == low.len() && v.iter().all(|x| x.is_finite())
            }
            _ => false,
        };
        if fits {
            Ok(())
        } else {
            Err(FitError::Mismatch(format!(
                "item {index}: action {:?} is not an action of {:?}",
                item.action, self.action_space
            )))
        }
    }

    /// The states as a row-major matrix.
    fn features(&self, items: &[LabeledState]) -> Result<Matrix, FitError> {
        let d = self.obs_space.dim();
        let values: Vec<f64> = items
            .iter()
            .flat_map(|it| it.state.iter().map(|&x| x as f64))
            .collect();
        DenseMatrix::new(items.len(), d, values, false)
            .map_err(|e| FitError::Backend(e.to_string()))
    }

    /// Grows the trees for `data` (whose items are all checked first, so an error leaves the model
    /// as it was).
    fn grow(&self, data: &Dataset) -> Result<Fitted, FitError> {
        let x = self.features(&data.items)?;
        Ok(match &self.action_space {
            Space::Discrete { .. } => {
                let y: Vec<u32> = data
                    .items
                    .iter()
                    .map(|it| it.action.index() as u32)
                    .collect();
                if y.iter().all(|&a| a == y[0]) {
                    Fitted::Constant {
                        action: y[0] as usize,
                    }
                } else {
                    let tree =
                        Classifier::fit(&x, &y, self.config.classifier_parameters(self.seed))
                            .map_err(|e| FitError::Backend(e.to_string()))?;
                    Fitted::Classifier { tree }
                }
            }
            Space::Box { low, .. } => {
                let trees = (0..low.len())
                    .map(|j| {
                        let y: Vec<f64> = data
                            .items
                            .iter()
                            .map(|it| it.action.values()[j] as f64)
                            .collect();
                        Regressor::fit(&x, &y, self.config.regressor_parameters(self.seed))
                            .map_err(|e| FitError::Backend(e.to_string()))
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                Fitted::Regressors { trees }
            }
        })
    }

    /// The fitted action on a state of the right length; `None` before the first fit.
    fn predict(&self, obs: &[f32]) -> Option<Action> {
        let row =
            || DenseMatrix::new(1, obs.len(), obs.iter().map(|&x| x as f64).collect(), false).ok();
        match &*self.fitted {
            Fitted::Unfitted => None,
            Fitted::Constant { action } => Some(Action::Discrete(*action)),
            Fitted::Classifier { tree } => {
                let a = *tree.predict(&row()?).ok()?.first()?;
                Some(Action::Discrete(a as usize))
            }
            Fitted::Regressors { trees } => {
                let x = row()?;
                let Space::Box { low, high } = &self.action_space else {
                    return None;
                };
                let values = trees
                    .iter()
                    .zip(low.iter().zip(high))
                    .map(|(tree, (&lo, &hi))| {
                        let v = *tree.predict(&x).ok()?.first()?;
                        Some(clip(v as f32, lo, hi))
                    })
                    .collect::<Option<Vec<f32>>>()?;
                Some(Action::Continuous(values))
            }
        }
    }

    /// The training loss on `items`: the 0-1 loss for discrete actions, the mean squared distance
    /// for continuous ones (0 for no items).
    fn loss(&self, items: &[LabeledState]) -> f64 {
        if items.is_empty() {
            return 0.0;
        }
        let total: f64 = items
            .iter()
            .map(|it| match (self.predict(&it.state), &it.action) {
                (Some(Action::Discrete(a)), Action::Discrete(y)) => f64::from(a != *y),
                (Some(Action::Continuous(a)), Action::Continuous(y)) => a
                    .iter()
                    .zip(y)
                    .map(|(a, y)| (*a as f64 - *y as f64).powi(2))
                    .sum(),
                _ => f64::NAN,
            })
            .sum();
        total / items.len() as f64
    }

    /// True when `data` extends the data of the last fit by appending items.
    fn appended(&self, data: &Dataset) -> bool {
        data.len() >= self.fitted_len
            && (self.fitted_len == 0
                || data.items.get(self.fitted_len - 1) == self.last_fitted.as_ref())
    }
}

/// Clips `v` to `[lo, hi]` without panicking on inverted or NaN bounds (`f32::clamp` would).
fn clip(v: f32, lo: f32, hi: f32) -> f32 {
    v.max(lo).min(hi)
}

impl Policy for TreeModel {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        if obs.len() == self.obs_space.dim()
            && let Some(a) = self.predict(obs)
        {
            return a;
        }
        self.fallback(rng)
    }
}

impl Model for TreeModel {
    /// Grows new trees on the whole of `data`. An empty dataset, or an item that does not fit the
    /// spaces, is an error and leaves the model as it was. The report's `steps` is the number of
    /// states the trees were grown on; its `loss` the training loss (0-1 or mean squared error).
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        if data.is_empty() {
            return Err(FitError::Mismatch("cannot fit on an empty dataset".into()));
        }
        for (i, item) in data.items.iter().enumerate() {
            self.check_item(i, item)?;
        }
        self.fitted = Arc::new(self.grow(data)?);
        self.fitted_len = data.len();
        self.last_fitted = data.items.last().cloned();
        Ok(FitReport {
            steps: data.len(),
            loss: self.loss(&data.items),
        })
    }

    /// Trees cannot be warm-started, so this is [`Model::fit`] on the whole dataset, except that it
    /// keeps the current trees while `data` only appends to the last fit's data and has fewer than
    /// `ceil(fitted_len * (1 + refit_growth))` items. That cheap path checks the appended items (a
    /// mismatch is still an error) and reports 0 steps and the current trees' loss on the appended
    /// items.
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        let threshold = (self.fitted_len as f64 * (1.0 + self.config.refit_growth)).ceil();
        if !self.is_fitted() || !self.appended(data) || data.len() as f64 >= threshold {
            return self.fit(data);
        }
        let new = &data.items[self.fitted_len..];
        for (i, item) in new.iter().enumerate() {
            self.check_item(self.fitted_len + i, item)?;
        }
        Ok(FitReport {
            steps: 0,
            loss: self.loss(new),
        })
    }

    fn boxed_clone(&self) -> Box<dyn Model> {
        Box::new(self.clone())
    }

    /// One U8 tensor `tree.json` (shape `[bytes]`): a UTF-8 JSON document with `format`
    /// (`stagger-tree/v1`), `obs_dim`, `action_space`, `config`, `seed`, `fitted_len` and `policy`,
    /// the fitted trees as `smartcore` 0.7 serialises them, tagged by `kind`: `unfitted`,
    /// `constant` (`action`), `classifier` (`tree`) or `regressors` (`trees`, one per action
    /// dimension). A tree is a list of `nodes` from the root (index 0): a node with a `true_child`
    /// sends a state whose feature `split_feature` is `<= split_value` there and the others to
    /// `false_child`; a leaf's `output` is the index into `classes` (classifier) or the predicted
    /// value (regressor). The header's metadata repeats `format`, `kind` and the spaces' sizes.
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        #[derive(Serialize)]
        struct File<'a> {
            format: &'a str,
            obs_dim: usize,
            action_space: &'a Space,
            config: &'a TreeConfig,
            seed: u64,
            fitted_len: usize,
            policy: &'a Fitted,
        }
        let json = serde_json::to_vec(&File {
            format: FORMAT,
            obs_dim: self.obs_space.dim(),
            action_space: &self.action_space,
            config: &self.config,
            seed: self.seed,
            fitted_len: self.fitted_len,
            policy: &self.fitted,
        })
        .map_err(|e| FitError::Backend(e.to_string()))?;
        let kind = match &*self.fitted {
            Fitted::Unfitted => "unfitted",
            Fitted::Constant { .. } => "constant",
            Fitted::Classifier { .. } => "classifier",
            Fitted::Regressors { .. } => "regressors",
        };
        let mut meta = BTreeMap::new();
        meta.insert("format", FORMAT.to_string());
        meta.insert("kind", kind.to_string());
        meta.insert("obs_dim", self.obs_space.dim().to_string());
        match &self.action_space {
            Space::Discrete { n } => {
                meta.insert("action_space", "discrete".into());
                meta.insert("num_actions", n.to_string());
            }
            Space::Box { low, .. } => {
                meta.insert("action_space", "box".into());
                meta.insert("act_dim", low.len().to_string());
            }
        }
        u8_safetensors("tree.json", &json, &meta)
    }
}

/// The `format` of [`TreeModel::to_safetensors`]'s document and metadata.
const FORMAT: &str = "stagger-tree/v1";

/// A safetensors file of one U8 tensor and string metadata, canonical (see [`crate::tensor_file`]).
fn u8_safetensors(
    name: &str,
    bytes: &[u8],
    meta: &BTreeMap<&str, String>,
) -> Result<Vec<u8>, FitError> {
    let tensor = crate::tensor_file::RawTensor {
        name: name.to_string(),
        dtype: "U8",
        shape: vec![bytes.len()],
        data: bytes.into(),
    };
    let meta = meta
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    crate::tensor_file::canonical_safetensors(&[tensor], &meta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::AnnotationKind;
    use crate::evaluate::{squared_error, zero_one_loss};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn item(state: Vec<f32>, action: Action) -> LabeledState {
        LabeledState {
            state,
            action,
            kind: AnnotationKind::Offline,
            t: 0,
            episode: 0,
        }
    }

    fn model(obs: &Space, act: &Space) -> TreeModel {
        TreeModel::new(TreeConfig::default(), obs, act, 7).unwrap()
    }

    /// `n` uniform states of `[-1, 1]^2` labelled by `label`.
    fn square(n: usize, seed: u64, mut label: impl FnMut(f32, f32) -> Action) -> Dataset {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let items = (0..n)
            .map(|_| {
                let (x, y) = (
                    rng.random_range(-1.0f32..1.0),
                    rng.random_range(-1.0f32..1.0),
                );
                item(vec![x, y], label(x, y))
            })
            .collect();
        Dataset { items }
    }

    fn xor(x: f32, y: f32) -> Action {
        Action::Discrete(usize::from((x > 0.0) != (y > 0.0)))
    }

    #[test]
    fn learns_an_xor_rule_exactly() {
        let data = square(400, 1, xor);
        let mut m = model(&Space::uniform_box(2, -1.0, 1.0), &Space::Discrete { n: 2 });
        let r = m.fit(&data).unwrap();
        assert_eq!(r.steps, 400);
        assert_eq!(r.loss, 0.0);
        assert_eq!(zero_one_loss(&m, &data), 0.0);
        // And generalises away from the boundaries.
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for (x, y) in [(0.5, 0.5), (-0.5, 0.5), (0.5, -0.5), (-0.5, -0.5)] {
            assert_eq!(m.act(&[x, y], &mut rng), xor(x, y), "({x}, {y})");
        }
    }

    #[test]
    fn learns_a_rule_on_discrete_observations() {
        let items = (0..60)
            .map(|i| item(vec![(i % 10) as f32], Action::Discrete((i % 10) % 3)))
            .collect();
        let data = Dataset { items };
        let mut m = model(&Space::Discrete { n: 10 }, &Space::Discrete { n: 3 });
        assert_eq!(m.fit(&data).unwrap().loss, 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for s in 0..10 {
            assert_eq!(m.act(&[s as f32], &mut rng), Action::Discrete(s % 3));
        }
    }

    #[test]
    fn a_single_label_is_a_constant_policy() {
        let data = square(20, 2, |_, _| Action::Discrete(2));
        let mut m = model(&Space::uniform_box(2, -1.0, 1.0), &Space::Discrete { n: 4 });
        assert_eq!(m.fit(&data).unwrap().loss, 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for _ in 0..20 {
            assert_eq!(m.act(&[0.3, -0.9], &mut rng), Action::Discrete(2));
        }
    }

    #[test]
    fn regresses_one_and_two_dimensional_targets() {
        // 1-D: a sine on a line.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let items = (0..500)
            .map(|_| {
                let x = rng.random_range(-3.0f32..3.0);
                item(vec![x], Action::Continuous(vec![x.sin()]))
            })
            .collect();
        let data = Dataset { items };
        let mut m = model(
            &Space::uniform_box(1, -3.0, 3.0),
            &Space::uniform_box(1, -2.0, 2.0),
        );
        let r = m.fit(&data).unwrap();
        assert!(r.loss < 1e-4, "training loss {}", r.loss);
        let grid = Dataset {
            items: (0..=60)
                .map(|i| {
                    let x = -2.9 + i as f32 * 0.0966;
                    item(vec![x], Action::Continuous(vec![x.sin()]))
                })
                .collect(),
        };
        let held_out = squared_error(&m, &grid).unwrap();
        assert!(held_out < 1e-3, "held-out squared error {held_out}");

        // 2-D: two targets of two features, one tree each.
        let target = |x: f32, y: f32| Action::Continuous(vec![x * y, x + y]);
        let data = square(1500, 4, target);
        let act = Space::Box {
            low: vec![-1.0, -2.0],
            high: vec![1.0, 2.0],
        };
        let mut m = model(&Space::uniform_box(2, -1.0, 1.0), &act);
        let r = m.fit(&data).unwrap();
        assert!(r.loss < 1e-3, "training loss {}", r.loss);
        let held_out = squared_error(&m, &square(300, 5, target)).unwrap();
        assert!(held_out < 0.02, "held-out squared error {held_out}");
    }

    #[test]
    fn continuous_predictions_are_clipped_to_the_bounds() {
        let data = Dataset {
            items: vec![
                item(vec![-1.0], Action::Continuous(vec![-5.0, 0.0])),
                item(vec![1.0], Action::Continuous(vec![5.0, 9.0])),
            ],
        };
        let act = Space::Box {
            low: vec![-1.0, f32::NEG_INFINITY],
            high: vec![1.0, f32::INFINITY],
        };
        let mut m = model(&Space::uniform_box(1, -1.0, 1.0), &act);
        m.fit(&data).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert_eq!(
            m.act(&[-1.0], &mut rng),
            Action::Continuous(vec![-1.0, 0.0])
        );
        assert_eq!(m.act(&[1.0], &mut rng), Action::Continuous(vec![1.0, 9.0]));
    }

    #[test]
    fn mismatched_or_empty_data_is_refused_and_leaves_the_model_as_it_was() {
        let obs = Space::uniform_box(2, -1.0, 1.0);
        let mut m = model(&obs, &Space::Discrete { n: 2 });
        let good = square(50, 6, xor);
        m.fit(&good).unwrap();
        let bad_items = [
            item(vec![0.0], Action::Discrete(0)),
            item(vec![0.0, f32::NAN], Action::Discrete(0)),
            item(vec![0.0, 0.0], Action::Discrete(2)),
            item(vec![0.0, 0.0], Action::Continuous(vec![0.0])),
        ];
        for bad in bad_items {
            let mut data = good.clone();
            data.push(bad.clone());
            match m.fit(&data) {
                Err(FitError::Mismatch(msg)) => assert!(msg.contains("item 50"), "{msg}"),
                other => panic!("{bad:?}: {other:?}"),
            }
            assert_eq!(m.fitted_len(), 50);
            assert_eq!(zero_one_loss(&m, &good), 0.0);
        }
        assert!(matches!(m.fit(&Dataset::new()), Err(FitError::Mismatch(_))));
        assert!(matches!(
            m.refit(&Dataset::new()),
            Err(FitError::Mismatch(_))
        ));
        assert_eq!(m.fitted_len(), 50);

        let mut c = model(
            &Space::uniform_box(1, -1.0, 1.0),
            &Space::uniform_box(2, -1.0, 1.0),
        );
        for action in [
            Action::Continuous(vec![0.0]),
            Action::Continuous(vec![0.0, f32::INFINITY]),
            Action::Discrete(0),
        ] {
            let data = Dataset {
                items: vec![item(vec![0.0], action)],
            };
            assert!(matches!(c.fit(&data), Err(FitError::Mismatch(_))));
        }
        assert!(!c.is_fitted());

        let mut d = model(&Space::Discrete { n: 3 }, &Space::Discrete { n: 2 });
        for state in [vec![3.0], vec![0.5], vec![-1.0], vec![0.0, 1.0]] {
            let data = Dataset {
                items: vec![item(state, Action::Discrete(0))],
            };
            assert!(matches!(d.fit(&data), Err(FitError::Mismatch(_))));
        }
    }

    #[test]
    fn bad_configs_and_spaces_are_refused() {
        let obs = Space::uniform_box(2, -1.0, 1.0);
        let act = Space::Discrete { n: 2 };
        let bad = [
            TreeConfig {
                max_depth: Some(0),
                ..TreeConfig::default()
            },
            TreeConfig {
                min_samples_leaf: 0,
                ..TreeConfig::default()
            },
            TreeConfig {
                min_samples_split: 1,
                ..TreeConfig::default()
            },
            TreeConfig {
                refit_growth: -0.5,
                ..TreeConfig::default()
            },
            TreeConfig {
                refit_growth: f64::NAN,
                ..TreeConfig::default()
            },
        ];
        for c in bad {
            assert!(
                matches!(
                    TreeModel::new(c.clone(), &obs, &act, 0),
                    Err(FitError::Config(_))
                ),
                "{c:?}"
            );
        }
        let unlimited = TreeConfig {
            max_depth: None,
            ..TreeConfig::default()
        };
        assert!(TreeModel::new(unlimited, &obs, &act, 0).is_ok());
        for (o, a) in [
            (obs.clone(), Space::Discrete { n: 0 }),
            (obs.clone(), Space::uniform_box(0, -1.0, 1.0)),
            (Space::uniform_box(0, -1.0, 1.0), act.clone()),
        ] {
            assert!(matches!(
                TreeModel::new(TreeConfig::default(), &o, &a, 0),
                Err(FitError::Config(_))
            ));
        }
    }

    #[test]
    fn unfitted_acts_validly() {
        let act = Space::Discrete { n: 3 };
        let m = model(&Space::uniform_box(2, -1.0, 1.0), &act);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut hist = [0usize; 3];
        for _ in 0..3000 {
            let a = m.act(&[0.0, 0.0], &mut rng);
            assert!(act.check_action(&a).is_ok());
            hist[a.index()] += 1;
        }
        assert!(hist.iter().all(|&h| h > 850 && h < 1150), "{hist:?}");

        let act = Space::Box {
            low: vec![-1.0, f32::NEG_INFINITY, 2.0, f32::NEG_INFINITY],
            high: vec![3.0, f32::INFINITY, f32::INFINITY, -4.0],
        };
        let m = model(&Space::uniform_box(1, -1.0, 1.0), &act);
        let a = m.act(&[0.0], &mut rng);
        assert_eq!(a, Action::Continuous(vec![1.0, 0.0, 2.0, -4.0]));
        assert!(act.check_action(&a).is_ok());

        // A fitted model given a state of the wrong length falls back instead of panicking.
        let mut m = model(
            &Space::uniform_box(1, -1.0, 1.0),
            &Space::uniform_box(1, -1.0, 1.0),
        );
        m.fit(&Dataset {
            items: vec![item(vec![0.0], Action::Continuous(vec![0.5]))],
        })
        .unwrap();
        assert_eq!(m.act(&[0.0], &mut rng), Action::Continuous(vec![0.5]));
        assert_eq!(m.act(&[0.0, 1.0], &mut rng), Action::Continuous(vec![0.0]));
        assert_eq!(m.act(&[], &mut rng), Action::Continuous(vec![0.0]));
    }

    #[test]
    fn same_data_and_seed_give_the_same_trees() {
        // Noisy labels, so that many splits tie and the feature order matters.
        let mut noise = ChaCha8Rng::seed_from_u64(9);
        let labels: Vec<usize> = (0..300).map(|_| noise.random_range(0..3)).collect();
        let mut i = 0;
        let data = square(300, 8, |_, _| {
            i += 1;
            Action::Discrete(labels[i - 1])
        });
        let obs = Space::uniform_box(2, -1.0, 1.0);
        let act = Space::Discrete { n: 3 };
        let fit = |seed| {
            let mut m = TreeModel::new(TreeConfig::default(), &obs, &act, seed).unwrap();
            m.fit(&data).unwrap();
            m
        };
        let (a, b) = (fit(5), fit(5));
        let probe = square(500, 10, xor);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for it in &probe.items {
            assert_eq!(a.act(&it.state, &mut rng), b.act(&it.state, &mut rng));
        }
        assert_eq!(a.to_safetensors().unwrap(), b.to_safetensors().unwrap());
        // A clone shares the trees and acts the same.
        let c = a.boxed_clone();
        for it in &probe.items {
            assert_eq!(a.act(&it.state, &mut rng), c.act(&it.state, &mut rng));
        }

        let cont = square(300, 11, |x, y| {
            Action::Continuous(vec![(3.0 * x).sin() * y])
        });
        let act = Space::uniform_box(1, -1.0, 1.0);
        let fit = || {
            let mut m = TreeModel::new(TreeConfig::default(), &obs, &act, 5).unwrap();
            m.fit(&cont).unwrap();
            m
        };
        assert_eq!(
            fit().to_safetensors().unwrap(),
            fit().to_safetensors().unwrap()
        );
    }

    #[test]
    fn safetensors_holds_the_trees_as_json() {
        let obs = Space::uniform_box(2, -1.0, 1.0);
        let mut m = model(&obs, &Space::Discrete { n: 2 });
        let unfitted = m.to_safetensors().unwrap();
        let st = safetensors::SafeTensors::deserialize(&unfitted).unwrap();
        let doc: serde_json::Value =
            serde_json::from_slice(st.tensor("tree.json").unwrap().data()).unwrap();
        assert_eq!(doc["policy"]["kind"], "unfitted");

        let data = square(200, 12, xor);
        m.fit(&data).unwrap();
        let bytes = m.to_safetensors().unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        assert_eq!(st.names(), vec!["tree.json"]);
        let t = st.tensor("tree.json").unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::U8);
        assert_eq!(t.shape(), &[t.data().len()]);
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let meta = meta.metadata().clone().unwrap();
        assert_eq!(meta["format"], FORMAT);
        assert_eq!(meta["kind"], "classifier");
        assert_eq!(meta["num_actions"], "2");
        let doc: serde_json::Value = serde_json::from_slice(t.data()).unwrap();
        assert_eq!(doc["format"], FORMAT);
        assert_eq!(doc["obs_dim"], 2);
        assert_eq!(doc["fitted_len"], 200);
        assert!(doc["policy"]["tree"]["nodes"].as_array().unwrap().len() > 3);

        // The document loads back into trees that act as the model does.
        let policy: Fitted = serde_json::from_value(doc["policy"].clone()).unwrap();
        let mut loaded = model(&obs, &Space::Discrete { n: 2 });
        loaded.fitted = Arc::new(policy);
        assert_eq!(zero_one_loss(&loaded, &data), 0.0);

        let act = Space::uniform_box(2, -1.0, 1.0);
        let mut r = model(&obs, &act);
        r.fit(&square(100, 13, |x, y| Action::Continuous(vec![x, y])))
            .unwrap();
        let bytes = r.to_safetensors().unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let doc: serde_json::Value =
            serde_json::from_slice(st.tensor("tree.json").unwrap().data()).unwrap();
        assert_eq!(doc["policy"]["kind"], "regressors");
        assert_eq!(doc["policy"]["trees"].as_array().unwrap().len(), 2);
        let policy: Fitted = serde_json::from_value(doc["policy"].clone()).unwrap();
        let mut loaded = model(&obs, &act);
        loaded.fitted = Arc::new(policy);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for it in &square(50, 14, xor).items {
            assert_eq!(loaded.act(&it.state, &mut rng), r.act(&it.state, &mut rng));
        }
    }

    #[test]
    fn refit_keeps_the_trees_until_the_data_has_grown_enough() {
        let obs = Space::uniform_box(2, -1.0, 1.0);
        let act = Space::Discrete { n: 2 };
        let all = square(200, 15, xor);
        let prefix = |n: usize| Dataset {
            items: all.items[..n].to_vec(),
        };
        let mut m = model(&obs, &act);
        // The first refit of an unfitted model fits.
        assert_eq!(m.refit(&prefix(80)).unwrap().steps, 80);
        assert_eq!(m.fitted_len(), 80);
        // 80 * 9/8 = 90: below it the trees are kept, from it on they are regrown.
        for n in 81..90 {
            let r = m.refit(&prefix(n)).unwrap();
            assert_eq!(r.steps, 0, "{n}");
            assert_eq!(m.fitted_len(), 80);
        }
        assert_eq!(m.refit(&prefix(90)).unwrap().steps, 90);
        assert_eq!(m.fitted_len(), 90);
        let mut cold = model(&obs, &act);
        cold.fit(&prefix(90)).unwrap();
        assert_eq!(m.to_safetensors().unwrap(), cold.to_safetensors().unwrap());

        // The cheap path still refuses a bad appended item.
        let mut bad = prefix(91);
        bad.items[90].action = Action::Discrete(5);
        assert!(matches!(m.refit(&bad), Err(FitError::Mismatch(_))));
        assert_eq!(m.fitted_len(), 90);

        // A dataset that was changed rather than appended to is refitted, and so is a shrunk one.
        let mut changed = prefix(91);
        changed.items[89] = item(vec![0.9, 0.9], Action::Discrete(1));
        assert_eq!(m.refit(&changed).unwrap().steps, 91);
        assert_eq!(m.refit(&prefix(50)).unwrap().steps, 50);
        // fit always refits.
        assert_eq!(m.fit(&prefix(50)).unwrap().steps, 50);

        // With no growth factor every refit refits.
        let config = TreeConfig {
            refit_growth: 0.0,
            ..TreeConfig::default()
        };
        let mut eager = TreeModel::new(config, &obs, &act, 7).unwrap();
        for n in 10..15 {
            assert_eq!(eager.refit(&prefix(n)).unwrap().steps, n);
        }
    }

    #[test]
    fn imitates_the_cartpole_expert() {
        use crate::evaluate::evaluate;
        use crate::registry::{make_env, make_expert};
        use crate::rollout::{ExpertPolicy, rollout};

        let mut env = make_env("cartpole").unwrap();
        let expert = ExpertPolicy(make_expert("cartpole").unwrap());
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut data = Dataset::new();
        let mut episode = 0u64;
        while data.len() < 2000 {
            let traj = rollout(env.as_mut(), &expert, 1000 + episode, &mut rng).unwrap();
            data.extend(
                traj.steps
                    .into_iter()
                    .enumerate()
                    .map(|(t, s)| LabeledState {
                        state: s.obs,
                        action: s.action,
                        kind: AnnotationKind::Offline,
                        t: t as u32,
                        episode,
                    }),
            );
            episode += 1;
        }
        data.items.truncate(2000);
        let mut m = model(env.observation_space(), env.action_space());
        let r = m.fit(&data).unwrap();
        let stats = evaluate(env.as_mut(), &m, 5, 77).unwrap();
        eprintln!(
            "cartpole tree: {episode} expert episodes, training 0-1 loss {:.4}, returns {:?}, mean {}",
            r.loss, stats.returns, stats.mean
        );
        assert!(stats.mean > 300.0, "mean return {}", stats.mean);
    }
}
