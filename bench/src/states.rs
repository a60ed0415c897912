//! The states the clients send: either given (the throughput bench sends states its expert visited)
//! or drawn inside the expert's observation space as the server's catalogue publishes it, so the
//! tool needs nothing but the API. Each state is also kept as JSON text, so HTTP clients do not
//! serialize per request.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
pub use stagger_core::Space;

/// `n` states inside `space`, drawn from `seed`: uniform in the middle 90 % of each bounded
/// dimension, within 1 of zero (or of the bound nearest zero) in an unbounded or very wide one (a
/// bound of `f32::MAX` is how an unbounded dimension is often written).
pub fn sample(space: &Space, n: usize, seed: u64) -> Result<Vec<Vec<f32>>, String> {
    let mut rng = StdRng::seed_from_u64(seed);
    match space {
        Space::Discrete { n: 0 } => Err("an empty discrete space has no states".into()),
        Space::Discrete { n: k } => Ok((0..n)
            .map(|_| vec![rng.random_range(0..*k) as f32])
            .collect()),
        Space::Box { low, high } => {
            if low.len() != high.len() {
                return Err("a box space with bounds of different lengths".into());
            }
            let mut bounds = Vec::with_capacity(low.len());
            for (&l, &h) in low.iter().zip(high) {
                let (l, h) = (f64::from(l), f64::from(h));
                if l.is_nan() || h.is_nan() || l > h {
                    return Err("a box space with a lower bound above its upper bound".into());
                }
                bounds.push(sampling_range(l, h));
            }
            Ok((0..n)
                .map(|_| {
                    bounds
                        .iter()
                        .map(|&(l, h)| {
                            if l == h {
                                l as f32
                            } else {
                                rng.random_range(l..=h) as f32
                            }
                        })
                        .collect()
                })
                .collect())
        }
    }
}

/// Widest bounded dimension sampled across its middle; wider ones are sampled near zero.
const WIDE: f64 = 1e6;

/// The interval a dimension bounded by `[l, h]` is sampled in (inside it, after rounding to `f32`).
fn sampling_range(l: f64, h: f64) -> (f64, f64) {
    let (a, b) = if h - l <= WIDE {
        (l + 0.05 * (h - l), h - 0.05 * (h - l))
    } else {
        let c = 0f64.clamp(l, h);
        (l.max(c - 1.0), h.min(c + 1.0))
    };
    // Rounding to f32 must not leave the space.
    let inside = |x: f64| (x as f32 as f64).clamp(l, h);
    (inside(a), inside(b).max(inside(a)))
}

/// The states a load cycles through, with their JSON text.
#[derive(Debug, Clone)]
pub struct StateSet {
    states: Vec<Vec<f32>>,
    json: Vec<String>,
}

impl StateSet {
    /// A set of the given states (at least one).
    pub fn new(states: Vec<Vec<f32>>) -> Result<Self, String> {
        if states.is_empty() {
            return Err("a load needs at least one state".into());
        }
        let json = states
            .iter()
            .map(|s| serde_json::to_string(s).map_err(|e| e.to_string()))
            .collect::<Result<_, _>>()?;
        Ok(Self { states, json })
    }

    /// Number of states.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// Always false: a set holds at least one state.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// State `i` (modulo the set's size).
    pub fn state(&self, i: usize) -> &[f32] {
        &self.states[i % self.states.len()]
    }

    /// State `i` (modulo the set's size) as a JSON array.
    pub fn json(&self, i: usize) -> &str {
        &self.json[i % self.json.len()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_stay_inside_the_space() {
        let space: Space = serde_json::from_str(
            r#"{"type":"box","low":[-4.8,null,-0.42,null],"high":[4.8,null,0.42,null]}"#,
        )
        .unwrap();
        let states = sample(&space, 1000, 7).unwrap();
        assert_eq!(states.len(), 1000);
        for s in &states {
            assert_eq!(s.len(), 4);
            assert!(s[0].abs() <= 4.8 && s[2].abs() <= 0.42 && s[1].abs() <= 1.0);
        }
        // Not all the same.
        assert!(states.iter().any(|s| s != &states[0]));
        assert_eq!(sample(&space, 10, 7).unwrap(), states[..10].to_vec());
        // Bounds of f32::MAX (an unbounded dimension as some servers write it), one-sided and
        // degenerate bounds.
        let wide = Space::Box {
            low: vec![-f32::MAX, 5.0, f32::NEG_INFINITY, 2.0],
            high: vec![f32::MAX, f32::INFINITY, -3.0, 2.0],
        };
        for s in sample(&wide, 500, 3).unwrap() {
            assert!(s.iter().all(|v| v.is_finite()), "{s:?}");
            assert!(s[0].abs() <= 1.0, "{s:?}");
            assert!((5.0..=6.0).contains(&s[1]), "{s:?}");
            assert!((-4.0..=-3.0).contains(&s[2]), "{s:?}");
            assert_eq!(s[3], 2.0);
        }
        let inverted = Space::Box {
            low: vec![1.0],
            high: vec![0.0],
        };
        assert!(sample(&inverted, 1, 1).is_err());
        let discrete = Space::Discrete { n: 3 };
        assert!(
            sample(&discrete, 100, 1)
                .unwrap()
                .iter()
                .all(|s| s.len() == 1 && (0.0..3.0).contains(&s[0]))
        );
        assert!(sample(&Space::Discrete { n: 0 }, 1, 1).is_err());
    }

    #[test]
    fn a_set_cycles_and_keeps_json() {
        let set = StateSet::new(vec![vec![0.5, -1.0], vec![2.0, 0.25]]).unwrap();
        assert_eq!(set.state(3), &[2.0, 0.25]);
        assert_eq!(set.json(2), "[0.5,-1.0]");
        assert!(StateSet::new(Vec::new()).is_err());
    }
}
