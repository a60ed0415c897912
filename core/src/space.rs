//! Observation and action spaces, and the checks the server uses to reject bad states.

use serde::{Deserialize, Serialize};

/// A space of observations or actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "utoipa", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Space {
    /// Integers `0..n`. As an observation it is a vector of length 1 holding the index.
    Discrete {
        /// Number of elements.
        n: usize,
    },
    /// A box of `f32` vectors of length `low.len()`; unbounded dimensions use infinite bounds.
    /// In JSON an infinite bound is `null` (JSON has no infinity; serde_json writes it so).
    Box {
        /// Lower bounds, one per dimension (`null` in JSON: minus infinity).
        #[cfg_attr(feature = "utoipa", schema(value_type = Vec<Option<f32>>))]
        #[serde(deserialize_with = "bounds::lower")]
        low: Vec<f32>,
        /// Upper bounds, one per dimension (`null` in JSON: plus infinity).
        #[cfg_attr(feature = "utoipa", schema(value_type = Vec<Option<f32>>))]
        #[serde(deserialize_with = "bounds::upper")]
        high: Vec<f32>,
    },
}

/// Box bounds as JSON writes them: `null` is the infinite bound of its side, so a space reads
/// back what it wrote.
mod bounds {
    use serde::{Deserialize, Deserializer};

    fn read<'de, D: Deserializer<'de>>(d: D, infinite: f32) -> Result<Vec<f32>, D::Error> {
        let v: Vec<Option<f32>> = Vec::deserialize(d)?;
        Ok(v.into_iter().map(|b| b.unwrap_or(infinite)).collect())
    }

    pub(super) fn lower<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        read(d, f32::NEG_INFINITY)
    }

    pub(super) fn upper<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        read(d, f32::INFINITY)
    }
}

/// Why a vector is not an element of a space.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpaceError {
    /// The vector has the wrong number of elements.
    #[error("wrong length: expected {expected} values, got {got}")]
    WrongLength {
        /// Length the space expects.
        expected: usize,
        /// Length received.
        got: usize,
    },
    /// An element is NaN or infinite.
    #[error("value {index} is not finite ({value})")]
    NotFinite {
        /// Position of the element.
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// An element lies outside the bounds.
    #[error("value {index} = {value} is outside [{low}, {high}]")]
    OutOfBounds {
        /// Position of the element.
        index: usize,
        /// The offending value.
        value: f32,
        /// Lower bound.
        low: f32,
        /// Upper bound.
        high: f32,
    },
    /// A discrete element is not an integer in `0..n`.
    #[error("value {value} is not an integer in 0..{n}")]
    NotAnIndex {
        /// The offending value.
        value: f32,
        /// Size of the discrete space.
        n: usize,
    },
    /// An action of the other kind: a single number for a box space, or a list for a discrete
    /// one (in JSON, `1` where `[1.0]` was meant, or the other way round).
    #[error("wrong kind of action: the action space takes {expected}, got {got}")]
    WrongKind {
        /// What the space takes, e.g. "a list of 3 numbers (a box)".
        expected: String,
        /// What was given, e.g. "a single number".
        got: String,
    },
}

/// "1 number", "3 numbers".
fn numbers(n: usize) -> String {
    if n == 1 {
        "1 number".to_owned()
    } else {
        format!("{n} numbers")
    }
}

impl Space {
    /// A box with the same bounds on every dimension.
    pub fn uniform_box(dim: usize, low: f32, high: f32) -> Self {
        Space::Box {
            low: vec![low; dim],
            high: vec![high; dim],
        }
    }

    /// Length of a vector of this space (1 for discrete spaces).
    pub fn dim(&self) -> usize {
        match self {
            Space::Discrete { .. } => 1,
            Space::Box { low, .. } => low.len(),
        }
    }

    /// Checks that `x` is an element of this space: right length, finite, within bounds (and an integer
    /// index for discrete spaces).
    pub fn check(&self, x: &[f32]) -> Result<(), SpaceError> {
        if x.len() != self.dim() {
            return Err(SpaceError::WrongLength {
                expected: self.dim(),
                got: x.len(),
            });
        }
        for (index, &value) in x.iter().enumerate() {
            if !value.is_finite() {
                return Err(SpaceError::NotFinite { index, value });
            }
        }
        match self {
            Space::Discrete { n } => {
                let v = x[0];
                if v < 0.0 || v.fract() != 0.0 || v as usize >= *n {
                    return Err(SpaceError::NotAnIndex { value: v, n: *n });
                }
            }
            Space::Box { low, high } => {
                for (index, &value) in x.iter().enumerate() {
                    if value < low[index] || value > high[index] {
                        return Err(SpaceError::OutOfBounds {
                            index,
                            value,
                            low: low[index],
                            high: high[index],
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// True when `x` is an element of this space.
    pub fn contains(&self, x: &[f32]) -> bool {
        self.check(x).is_ok()
    }

    /// Checks that `a` is a valid action of this (action) space.
    pub fn check_action(&self, a: &Action) -> Result<(), SpaceError> {
        match (self, a) {
            (Space::Discrete { n }, Action::Discrete(i)) => {
                if *i < *n {
                    Ok(())
                } else {
                    Err(SpaceError::NotAnIndex {
                        value: *i as f32,
                        n: *n,
                    })
                }
            }
            (Space::Box { .. }, Action::Continuous(v)) => self.check(v),
            (Space::Discrete { n }, Action::Continuous(v)) => Err(SpaceError::WrongKind {
                expected: format!("one integer in 0..{n} (it is discrete)"),
                got: format!("a list of {}", numbers(v.len())),
            }),
            (Space::Box { low, .. }, Action::Discrete(_)) => Err(SpaceError::WrongKind {
                expected: format!("a list of {} (it is a box)", numbers(low.len())),
                got: "a single number".to_owned(),
            }),
        }
    }

    /// Number of discrete elements, or `None` for a box.
    pub fn n(&self) -> Option<usize> {
        match self {
            Space::Discrete { n } => Some(*n),
            Space::Box { .. } => None,
        }
    }

    /// A random element as an action, as Gymnasium's `sample`: uniform for discrete spaces and bounded
    /// box dimensions, `low + Exp(1)` / `high - Exp(1)` for half-bounded ones, `N(0, 1)` for unbounded ones.
    pub fn sample<R: rand::Rng + ?Sized>(&self, rng: &mut R) -> Action {
        use rand_distr::{Distribution, Exp1, StandardNormal};
        match self {
            Space::Discrete { n } => Action::Discrete(rng.random_range(0..(*n).max(1))),
            Space::Box { low, high } => Action::Continuous(
                low.iter()
                    .zip(high)
                    .map(|(&lo, &hi)| {
                        let (lo, hi) = (lo as f64, hi as f64);
                        let v = match (lo.is_finite(), hi.is_finite()) {
                            (true, true) => lo + (hi - lo) * rng.random::<f64>(),
                            (true, false) => {
                                let e: f64 = Exp1.sample(rng);
                                lo + e
                            }
                            (false, true) => {
                                let e: f64 = Exp1.sample(rng);
                                hi - e
                            }
                            (false, false) => StandardNormal.sample(rng),
                        };
                        (v as f32).clamp(lo as f32, hi as f32)
                    })
                    .collect(),
            ),
        }
    }
}

/// An action: a discrete index or a continuous vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Action {
    /// Index into a discrete action space.
    Discrete(usize),
    /// A point of a box action space.
    Continuous(Vec<f32>),
}

/// The schema of [`Action`], written out because the derive cannot bound a variant's integer: an
/// index is at most `usize::MAX` (a larger one does not deserialize).
#[cfg(feature = "utoipa")]
impl utoipa::PartialSchema for Action {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{
            ArrayBuilder, KnownFormat, ObjectBuilder, OneOfBuilder, SchemaFormat, Type,
        };
        let index = ObjectBuilder::new()
            .schema_type(Type::Integer)
            .minimum(Some(0))
            .maximum(Some(usize::MAX))
            .description(Some("Index into a discrete action space."));
        let point = ArrayBuilder::new()
            .items(
                ObjectBuilder::new()
                    .schema_type(Type::Number)
                    .format(Some(SchemaFormat::KnownFormat(KnownFormat::Float))),
            )
            .description(Some("A point of a box action space."));
        OneOfBuilder::new()
            .item(index)
            .item(point)
            .description(Some("An action: a discrete index or a continuous vector."))
            .into()
    }
}

#[cfg(feature = "utoipa")]
impl utoipa::ToSchema for Action {}

impl Action {
    /// The deterministic action of a policy's output `y` in `space`: for a discrete space the
    /// argmax of the scores (the first index on ties), for a box the values clipped to its bounds
    /// (a Gaussian policy's mean). The trained experts (safetensors and ONNX) act this way.
    pub fn from_output(space: &Space, y: &[f32]) -> Action {
        match space {
            Space::Discrete { .. } => {
                let mut best = 0;
                for (j, v) in y.iter().enumerate() {
                    // Strictly greater keeps the first index on ties.
                    if *v > y[best] {
                        best = j;
                    }
                }
                Action::Discrete(best)
            }
            Space::Box { low, high } => Action::Continuous(
                y.iter()
                    .zip(low.iter().zip(high))
                    .map(|(v, (lo, hi))| v.clamp(*lo, *hi))
                    .collect(),
            ),
        }
    }

    /// The discrete index; panics on a continuous action (a programming error: spaces are checked
    /// before actions reach an environment).
    pub fn index(&self) -> usize {
        match self {
            Action::Discrete(i) => *i,
            Action::Continuous(_) => panic!("expected a discrete action"),
        }
    }

    /// The continuous vector; panics on a discrete action.
    pub fn values(&self) -> &[f32] {
        match self {
            Action::Continuous(v) => v,
            Action::Discrete(_) => panic!("expected a continuous action"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_with_infinite_bounds_reads_back_its_json() {
        let s = Space::Box {
            low: vec![-1.0, f32::NEG_INFINITY],
            high: vec![f32::INFINITY, 2.5],
        };
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(
            json,
            r#"{"type":"box","low":[-1.0,null],"high":[null,2.5]}"#
        );
        assert_eq!(serde_json::from_str::<Space>(&json).unwrap(), s);
    }

    #[test]
    fn box_rejects_bad_vectors() {
        let s = Space::Box {
            low: vec![-1.0, f32::NEG_INFINITY],
            high: vec![1.0, f32::INFINITY],
        };
        assert!(s.contains(&[0.5, 1e30]));
        assert_eq!(
            s.check(&[0.5]),
            Err(SpaceError::WrongLength {
                expected: 2,
                got: 1
            })
        );
        assert!(matches!(
            s.check(&[f32::NAN, 0.0]),
            Err(SpaceError::NotFinite { index: 0, .. })
        ));
        assert!(matches!(
            s.check(&[0.0, f32::INFINITY]),
            Err(SpaceError::NotFinite { index: 1, .. })
        ));
        assert!(matches!(
            s.check(&[1.5, 0.0]),
            Err(SpaceError::OutOfBounds { index: 0, .. })
        ));
    }

    #[test]
    fn samples_are_members() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let spaces = [
            Space::Discrete { n: 3 },
            Space::Box {
                low: vec![-2.0, 0.0, f32::NEG_INFINITY, f32::NEG_INFINITY],
                high: vec![2.0, f32::INFINITY, 1.0, f32::INFINITY],
            },
        ];
        for s in &spaces {
            for _ in 0..200 {
                let a = s.sample(&mut rng);
                assert!(s.check_action(&a).is_ok(), "{a:?} not in {s:?}");
            }
        }
    }

    #[test]
    fn discrete_accepts_only_indices() {
        let s = Space::Discrete { n: 3 };
        assert!(s.contains(&[2.0]));
        assert!(!s.contains(&[3.0]));
        assert!(!s.contains(&[1.5]));
        assert!(!s.contains(&[-1.0]));
        assert!(s.check_action(&Action::Discrete(2)).is_ok());
        assert!(s.check_action(&Action::Discrete(3)).is_err());
    }

    #[test]
    fn an_action_of_the_other_kind_is_refused_as_such() {
        // A number for a one-dimensional box used to be "wrong length: expected 1 values, got 1".
        let one = Space::uniform_box(1, -2.0, 2.0);
        let e = one.check_action(&Action::Discrete(1)).unwrap_err();
        assert!(matches!(e, SpaceError::WrongKind { .. }), "{e:?}");
        assert_eq!(
            e.to_string(),
            "wrong kind of action: the action space takes a list of 1 number (it is a box), got a \
             single number"
        );
        let three = Space::uniform_box(3, -1.0, 1.0);
        assert_eq!(
            three
                .check_action(&Action::Discrete(0))
                .unwrap_err()
                .to_string(),
            "wrong kind of action: the action space takes a list of 3 numbers (it is a box), got \
             a single number"
        );
        // A list for a discrete space, even of the right length.
        let discrete = Space::Discrete { n: 2 };
        assert_eq!(
            discrete
                .check_action(&Action::Continuous(vec![1.0]))
                .unwrap_err()
                .to_string(),
            "wrong kind of action: the action space takes one integer in 0..2 (it is discrete), \
             got a list of 1 number"
        );
        assert!(one.check_action(&Action::Continuous(vec![1.5])).is_ok());
        assert!(matches!(
            one.check_action(&Action::Continuous(vec![1.0, 1.0])),
            Err(SpaceError::WrongLength {
                expected: 1,
                got: 2
            })
        ));
    }
}
