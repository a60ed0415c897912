//! The policy classes by name, and the one place that builds a fitting oracle for a pair of spaces.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::linear::{LinearConfig, linear_model};
use crate::mlp::{MlpConfig, MlpModel};
use crate::policy::{FitError, LossKind, Model};
use crate::space::Space;
use crate::tabular::{TabularConfig, TabularModel};
use crate::tree::{TreeConfig, TreeModel};

/// A policy class and its hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "class", rename_all = "snake_case")]
pub enum PolicyClass {
    /// Memorise the majority label per discrete state.
    Tabular(TabularConfig),
    /// Softmax / linear regression.
    Linear(LinearConfig),
    /// Multi-layer perceptron with tanh hidden layers.
    Mlp(MlpConfig),
    /// Decision trees (CART): a classification tree, or one regression tree per action dimension.
    Tree(TreeConfig),
}

/// A policy class name that is not one of [`PolicyClass::NAMES`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown policy class {name:?}; valid classes: tabular, linear, mlp, tree")]
pub struct UnknownPolicyClass {
    /// The name given.
    pub name: String,
}

impl PolicyClass {
    /// The valid names.
    pub const NAMES: [&'static str; 4] = ["tabular", "linear", "mlp", "tree"];

    /// The class of this name with default hyper-parameters.
    pub fn parse(name: &str) -> Result<Self, UnknownPolicyClass> {
        match name.trim().to_ascii_lowercase().as_str() {
            "tabular" => Ok(PolicyClass::Tabular(TabularConfig::default())),
            "linear" => Ok(PolicyClass::Linear(LinearConfig::default())),
            "mlp" => Ok(PolicyClass::Mlp(MlpConfig::default())),
            "tree" => Ok(PolicyClass::Tree(TreeConfig::default())),
            _ => Err(UnknownPolicyClass {
                name: name.to_string(),
            }),
        }
    }

    /// The class's name.
    pub fn name(&self) -> &'static str {
        match self {
            PolicyClass::Tabular(_) => "tabular",
            PolicyClass::Linear(_) => "linear",
            PolicyClass::Mlp(_) => "mlp",
            PolicyClass::Tree(_) => "tree",
        }
    }

    /// The same class trained with another loss (the tabular and tree classes have no choice of
    /// loss and are unchanged).
    pub fn with_loss(mut self, loss: LossKind) -> Self {
        match &mut self {
            PolicyClass::Tabular(_) | PolicyClass::Tree(_) => {}
            PolicyClass::Linear(c) => c.loss = loss,
            PolicyClass::Mlp(c) => c.loss = loss,
        }
        self
    }

    /// The same class with another number of warm-refit gradient steps (no effect on tabular and
    /// tree, which take no gradient steps).
    pub fn with_refit_steps(mut self, steps: usize) -> Self {
        match &mut self {
            PolicyClass::Tabular(_) | PolicyClass::Tree(_) => {}
            PolicyClass::Linear(c) => c.refit_steps = steps,
            PolicyClass::Mlp(c) => c.refit_steps = steps,
        }
        self
    }

    /// A fresh, unfitted model of this class for these spaces; `seed` fixes its initialisation and
    /// minibatches (and the order in which trees consider features). The tabular class needs
    /// discrete observation and action spaces.
    pub fn build(
        &self,
        obs_space: &Space,
        action_space: &Space,
        seed: u64,
    ) -> Result<Box<dyn Model>, FitError> {
        Ok(match self {
            PolicyClass::Tabular(c) => {
                Box::new(TabularModel::new(c.clone(), obs_space, action_space)?)
            }
            PolicyClass::Linear(c) => Box::new(linear_model(c, obs_space, action_space, seed)?),
            PolicyClass::Mlp(c) => {
                Box::new(MlpModel::new(c.clone(), obs_space, action_space, seed)?)
            }
            PolicyClass::Tree(c) => {
                Box::new(TreeModel::new(c.clone(), obs_space, action_space, seed)?)
            }
        })
    }
}

impl FromStr for PolicyClass {
    type Err = UnknownPolicyClass;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

impl fmt::Display for PolicyClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_unknown_lists_valid() {
        for name in PolicyClass::NAMES {
            assert_eq!(PolicyClass::parse(name).unwrap().name(), name);
        }
        let err = PolicyClass::parse("forest").unwrap_err().to_string();
        for name in PolicyClass::NAMES {
            assert!(err.contains(name), "{err}");
        }
        assert!(err.contains("forest"));
    }

    #[test]
    fn tabular_needs_discrete_observations() {
        let obs = Space::uniform_box(4, -1.0, 1.0);
        let act = Space::Discrete { n: 2 };
        let err = PolicyClass::parse("tabular")
            .unwrap()
            .build(&obs, &act, 0)
            .err()
            .expect("a box observation space is refused");
        assert!(
            err.to_string().contains("discrete observation space"),
            "{err}"
        );
        for name in ["linear", "mlp", "tree"] {
            assert!(
                PolicyClass::parse(name)
                    .unwrap()
                    .build(&obs, &act, 0)
                    .is_ok()
            );
        }
        let tab = PolicyClass::parse("tabular").unwrap();
        assert!(tab.build(&Space::Discrete { n: 5 }, &act, 0).is_ok());
    }

    #[test]
    fn tree_builds_for_box_and_discrete_observations() {
        let tree = PolicyClass::parse("tree").unwrap();
        assert_eq!(tree, PolicyClass::Tree(TreeConfig::default()));
        assert_eq!(tree.to_string(), "tree");
        for obs in [Space::uniform_box(4, -1.0, 1.0), Space::Discrete { n: 5 }] {
            for act in [Space::Discrete { n: 2 }, Space::uniform_box(2, -1.0, 1.0)] {
                let m = tree.build(&obs, &act, 3).unwrap();
                let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
                let obs0 = vec![0.0; obs.dim()];
                assert!(act.check_action(&m.act(&obs0, &mut rng)).is_ok());
            }
        }
        // Loss and refit steps do not apply to trees.
        assert_eq!(
            tree.clone()
                .with_loss(LossKind::Squared)
                .with_refit_steps(3),
            tree
        );
        let bad = PolicyClass::Tree(TreeConfig {
            min_samples_leaf: 0,
            ..TreeConfig::default()
        });
        assert!(matches!(
            bad.build(&Space::Discrete { n: 5 }, &Space::Discrete { n: 2 }, 0),
            Err(FitError::Config(_))
        ));
    }

    #[test]
    fn config_round_trips_through_json() {
        let c = PolicyClass::parse("mlp")
            .unwrap()
            .with_loss(LossKind::Squared);
        let s = serde_json::to_string(&c).unwrap();
        let back: PolicyClass = serde_json::from_str(&s).unwrap();
        assert_eq!(back, c);
        let partial: PolicyClass = serde_json::from_str(r#"{"class":"mlp","hidden":[8]}"#).unwrap();
        match partial {
            PolicyClass::Mlp(m) => {
                assert_eq!(m.hidden, vec![8]);
                assert_eq!(m.lr, MlpConfig::default().lr);
            }
            other => panic!("{other:?}"),
        }
        let tree: PolicyClass =
            serde_json::from_str(r#"{"class":"tree","max_depth":null,"refit_growth":0.5}"#)
                .unwrap();
        match &tree {
            PolicyClass::Tree(t) => {
                assert_eq!(t.max_depth, None);
                assert_eq!(t.refit_growth, 0.5);
                assert_eq!(t.min_samples_leaf, TreeConfig::default().min_samples_leaf);
            }
            other => panic!("{other:?}"),
        }
        let s = serde_json::to_string(&tree).unwrap();
        assert_eq!(serde_json::from_str::<PolicyClass>(&s).unwrap(), tree);
    }
}
