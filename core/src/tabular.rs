//! The tabular policy class: memorises the majority label of every state it has seen.
//!
//! For discrete observation spaces (the state is its index as an `f32`) and discrete actions, as the
//! toy MDPs need. Ties between labels go to the one seen first; unseen states act uniformly at random
//! (with the `rng` given to `act`), or with a fixed default action when one is configured.

use std::collections::HashMap;

use rand::{Rng, RngCore};
use serde::{Deserialize, Serialize};

use crate::dataset::{Dataset, LabeledState};
use crate::policy::{FitError, FitReport, Model, Policy};
use crate::space::{Action, Space};

/// Hyper-parameters of the tabular class.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct TabularConfig {
    /// Action on an unseen state; `None` (the default) acts uniformly at random.
    pub default_action: Option<usize>,
}

/// Label counts of one state, in the order the labels were first seen.
#[derive(Debug, Clone, Default, PartialEq)]
struct Counts {
    labels: Vec<(usize, u64)>,
}

impl Counts {
    fn add(&mut self, action: usize) {
        match self.labels.iter_mut().find(|(a, _)| *a == action) {
            Some((_, c)) => *c += 1,
            None => self.labels.push((action, 1)),
        }
    }

    /// The majority label; `max_by_key` would keep the last maximum, so ties are resolved by scanning.
    fn majority(&self) -> Option<usize> {
        let mut best: Option<(usize, u64)> = None;
        for &(a, c) in &self.labels {
            if best.is_none_or(|(_, bc)| c > bc) {
                best = Some((a, c));
            }
        }
        best.map(|(a, _)| a)
    }
}

/// A deterministic tabular policy and its fitting oracle (majority vote per state).
#[derive(Debug, Clone)]
pub struct TabularModel {
    config: TabularConfig,
    n_states: usize,
    n_actions: usize,
    counts: HashMap<usize, Counts>,
    /// Majority label per state, kept in sync with `counts`.
    table: Vec<Option<usize>>,
    /// How many items of the aggregate are already counted, and the last of them, so that a warm
    /// refit on a grown aggregate only counts the new items.
    seen: usize,
    last_seen: Option<LabeledState>,
}

impl TabularModel {
    /// A tabular model for a discrete observation space and a discrete action space.
    pub fn new(
        config: TabularConfig,
        obs_space: &Space,
        action_space: &Space,
    ) -> Result<Self, FitError> {
        let n_states = obs_space.n().ok_or_else(|| {
            FitError::Config(format!(
                "the tabular class needs a discrete observation space, got a box of dimension {}",
                obs_space.dim()
            ))
        })?;
        let n_actions = action_space.n().ok_or_else(|| {
            FitError::Config(format!(
                "the tabular class needs a discrete action space, got a box of dimension {}",
                action_space.dim()
            ))
        })?;
        if n_actions == 0 {
            return Err(FitError::Config("the action space is empty".into()));
        }
        if let Some(a) = config.default_action.filter(|&a| a >= n_actions) {
            return Err(FitError::Config(format!(
                "default action {a} is not in 0..{n_actions}"
            )));
        }
        Ok(Self {
            config,
            n_states,
            n_actions,
            counts: HashMap::new(),
            table: vec![None; n_states],
            seen: 0,
            last_seen: None,
        })
    }

    /// The memorised label of a state index, if the state was seen.
    pub fn label(&self, state: usize) -> Option<usize> {
        self.table.get(state).copied().flatten()
    }

    /// Number of distinct states with a label.
    pub fn states_seen(&self) -> usize {
        self.counts.len()
    }

    fn state_index(&self, obs: &[f32]) -> Option<usize> {
        let v = *obs.first()?;
        if obs.len() == 1 && v >= 0.0 && v.fract() == 0.0 && (v as usize) < self.n_states {
            Some(v as usize)
        } else {
            None
        }
    }

    /// Counts the labels of `items`; all are checked before any is counted, so an error leaves the
    /// table as it was.
    fn count(&mut self, items: &[LabeledState]) -> Result<(), FitError> {
        let mut pairs = Vec::with_capacity(items.len());
        for (i, item) in items.iter().enumerate() {
            let s = self.state_index(&item.state).ok_or_else(|| {
                FitError::Mismatch(format!(
                    "item {}: state {:?} is not an index in 0..{}",
                    self.seen + i,
                    item.state,
                    self.n_states
                ))
            })?;
            let a = match &item.action {
                Action::Discrete(a) if *a < self.n_actions => *a,
                other => {
                    return Err(FitError::Mismatch(format!(
                        "item {}: action {other:?} is not an index in 0..{}",
                        self.seen + i,
                        self.n_actions
                    )));
                }
            };
            pairs.push((s, a));
        }
        for (s, a) in pairs {
            let c = self.counts.entry(s).or_default();
            c.add(a);
            self.table[s] = c.majority();
        }
        Ok(())
    }

    /// Fraction of `data` whose label differs from the memorised one (the 0-1 training loss).
    fn training_loss(&self, data: &Dataset) -> f64 {
        if data.is_empty() {
            return 0.0;
        }
        let wrong = data
            .items
            .iter()
            .filter(|it| {
                let s = self.state_index(&it.state);
                s.and_then(|s| self.label(s)) != Some(it.action.index())
            })
            .count();
        wrong as f64 / data.len() as f64
    }

    fn reset(&mut self) {
        self.counts.clear();
        self.table.iter_mut().for_each(|t| *t = None);
        self.seen = 0;
        self.last_seen = None;
    }
}

impl Policy for TabularModel {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        if let Some(a) = self.state_index(obs).and_then(|s| self.label(s)) {
            return Action::Discrete(a);
        }
        match self.config.default_action {
            Some(a) => Action::Discrete(a),
            None => Action::Discrete(rng.random_range(0..self.n_actions)),
        }
    }
}

impl Model for TabularModel {
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        self.reset();
        self.count(&data.items)?;
        self.seen = data.len();
        self.last_seen = data.items.last().cloned();
        Ok(FitReport {
            steps: data.len(),
            loss: self.training_loss(data),
        })
    }

    /// Counts only the items appended since the last fit; the table is then exactly what `fit` gives.
    /// If the aggregate was not grown by appending (it shrank, or its last counted item changed), it
    /// rebuilds the table. The reported loss is the 0-1 loss on the new items.
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        let appended = data.len() >= self.seen
            && (self.seen == 0 || data.items.get(self.seen - 1) == self.last_seen.as_ref());
        if !appended {
            return self.fit(data);
        }
        let new = &data.items[self.seen..];
        self.count(new)?;
        self.seen = data.len();
        self.last_seen = data.items.last().cloned();
        let new_data = Dataset {
            items: new.to_vec(),
        };
        Ok(FitReport {
            steps: new.len(),
            loss: self.training_loss(&new_data),
        })
    }

    fn boxed_clone(&self) -> Box<dyn Model> {
        Box::new(self.clone())
    }

    /// One tensor `table` (F32, `[n_states]`): the label of each state, or -1 for unseen states.
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        let values: Vec<f32> = self
            .table
            .iter()
            .map(|t| t.map_or(-1.0, |a| a as f32))
            .collect();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), "stagger-tabular/v1".to_string());
        meta.insert("num_states".to_string(), self.n_states.to_string());
        meta.insert("num_actions".to_string(), self.n_actions.to_string());
        crate::mlp::safetensors_bytes(&[("table", vec![self.n_states], &values)], meta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::AnnotationKind;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn item(s: usize, a: usize) -> LabeledState {
        LabeledState {
            state: vec![s as f32],
            action: Action::Discrete(a),
            kind: AnnotationKind::Offline,
            t: 0,
            episode: 0,
        }
    }

    fn model() -> TabularModel {
        TabularModel::new(
            TabularConfig::default(),
            &Space::Discrete { n: 10 },
            &Space::Discrete { n: 4 },
        )
        .unwrap()
    }

    #[test]
    fn majority_with_ties_to_first_seen() {
        let mut m = model();
        let data = Dataset {
            items: vec![item(0, 2), item(0, 1), item(0, 1), item(1, 3), item(1, 0)],
        };
        let r = m.fit(&data).unwrap();
        assert_eq!(m.label(0), Some(1));
        assert_eq!(m.label(1), Some(3), "tie goes to the first label seen");
        assert_eq!(m.label(2), None);
        assert!((r.loss - 2.0 / 5.0).abs() < 1e-12);
    }

    #[test]
    fn unseen_states_act_uniformly_with_the_given_rng() {
        let m = model();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut hist = [0usize; 4];
        for _ in 0..4000 {
            hist[m.act(&[5.0], &mut rng).index()] += 1;
        }
        assert!(hist.iter().all(|&h| h > 850 && h < 1150), "{hist:?}");
        let mut a = ChaCha8Rng::seed_from_u64(9);
        let mut b = ChaCha8Rng::seed_from_u64(9);
        let xs: Vec<_> = (0..20).map(|_| m.act(&[5.0], &mut a)).collect();
        let ys: Vec<_> = (0..20).map(|_| m.act(&[5.0], &mut b)).collect();
        assert_eq!(xs, ys);
        // A state outside the space acts like an unseen one instead of panicking.
        assert!(m.act(&[42.0], &mut a).index() < 4);
    }

    #[test]
    fn refit_equals_fit_on_the_grown_aggregate() {
        let mut data = Dataset {
            items: vec![item(0, 2), item(1, 1)],
        };
        let mut warm = model();
        warm.fit(&data).unwrap();
        data.push(item(0, 3));
        data.push(item(0, 3));
        data.push(item(4, 0));
        let r = warm.refit(&data).unwrap();
        assert_eq!(r.steps, 3, "only the new items are counted");
        let mut cold = model();
        cold.fit(&data).unwrap();
        assert_eq!(warm.table, cold.table);
        assert_eq!(warm.label(0), Some(3));
        // A changed aggregate is rebuilt rather than double counted.
        let other = Dataset {
            items: vec![item(7, 1)],
        };
        warm.refit(&other).unwrap();
        assert_eq!(warm.label(0), None);
        assert_eq!(warm.label(7), Some(1));
    }

    #[test]
    fn bad_spaces_and_items_are_clear_errors() {
        let err = TabularModel::new(
            TabularConfig::default(),
            &Space::uniform_box(2, -1.0, 1.0),
            &Space::Discrete { n: 2 },
        )
        .unwrap_err();
        assert!(
            err.to_string().contains("discrete observation space"),
            "{err}"
        );
        let mut m = model();
        let bad = Dataset {
            items: vec![item(0, 1), item(11, 1)],
        };
        let err = m.fit(&bad).unwrap_err();
        assert!(err.to_string().contains("item 1"), "{err}");
        let bad = Dataset {
            items: vec![item(0, 9)],
        };
        assert!(m.fit(&bad).is_err());
    }

    #[test]
    fn safetensors_holds_the_table() {
        let mut m = model();
        m.fit(&Dataset {
            items: vec![item(3, 2)],
        })
        .unwrap();
        let bytes = m.to_safetensors().unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let t = st.tensor("table").unwrap();
        assert_eq!(t.shape(), &[10]);
        let v: Vec<f32> = t
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(v[3], 2.0);
        assert_eq!(v[0], -1.0);
    }
}
