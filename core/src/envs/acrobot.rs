//! Acrobot-v1: a two-link pendulum swung up by a torque on the middle joint ("book" dynamics, one
//! classical RK4 step over `dt = 0.2`, no torque noise), as in Gymnasium.

use std::f64::consts::PI;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{EnvError, PhysicalState, check_state, pow2, uniform};
use crate::env::{Env, EnvFault, Step};
use crate::space::{Action, Space};

const DT: f64 = 0.2;
const LINK_LENGTH_1: f64 = 1.0;
const LINK_MASS_1: f64 = 1.0;
const LINK_MASS_2: f64 = 1.0;
const LINK_COM_POS_1: f64 = 0.5;
const LINK_COM_POS_2: f64 = 0.5;
const LINK_MOI: f64 = 1.0;
const G: f64 = 9.8;
/// Velocity bound of the first joint.
pub const MAX_VEL_1: f64 = 4.0 * PI;
/// Velocity bound of the second joint.
pub const MAX_VEL_2: f64 = 9.0 * PI;
/// Torque of each action.
pub const AVAIL_TORQUE: [f64; 3] = [-1.0, 0.0, 1.0];
/// Registered episode limit.
pub const MAX_EPISODE_STEPS: usize = 500;

/// Acrobot-v1. State `[theta1, theta2, dtheta1, dtheta2]`; observation
/// `[cos t1, sin t1, cos t2, sin t2, dt1, dt2]`; reward -1 per step and 0 on the terminating step.
#[derive(Debug, Clone)]
pub struct Acrobot {
    state: [f64; 4],
    rng: ChaCha8Rng,
    observation_space: Space,
    action_space: Space,
}

impl Default for Acrobot {
    fn default() -> Self {
        Self::new()
    }
}

/// Time derivative of the augmented state `[t1, t2, dt1, dt2, torque]`.
fn dsdt(s: &[f64; 5]) -> [f64; 5] {
    let (m1, m2, l1, lc1, lc2, i1, i2) = (
        LINK_MASS_1,
        LINK_MASS_2,
        LINK_LENGTH_1,
        LINK_COM_POS_1,
        LINK_COM_POS_2,
        LINK_MOI,
        LINK_MOI,
    );
    let a = s[4];
    let (theta1, theta2, dtheta1, dtheta2) = (s[0], s[1], s[2], s[3]);
    // Operation order follows Gymnasium's source term by term, and `**2` is `pow` as in Python.
    let d1 = m1 * pow2(lc1) + m2 * (pow2(l1) + pow2(lc2) + 2.0 * l1 * lc2 * theta2.cos()) + i1 + i2;
    let d2 = m2 * (pow2(lc2) + l1 * lc2 * theta2.cos()) + i2;
    let phi2 = m2 * lc2 * G * (theta1 + theta2 - PI / 2.0).cos();
    let phi1 = -m2 * l1 * lc2 * pow2(dtheta2) * theta2.sin()
        - 2.0 * m2 * l1 * lc2 * dtheta2 * dtheta1 * theta2.sin()
        + (m1 * lc1 + m2 * l1) * G * (theta1 - PI / 2.0).cos()
        + phi2;
    let ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * pow2(dtheta1) * theta2.sin() - phi2)
        / (m2 * pow2(lc2) + i2 - pow2(d2) / d1);
    let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
    [dtheta1, dtheta2, ddtheta1, ddtheta2, 0.0]
}

fn axpy(y: &[f64; 5], h: f64, k: &[f64; 5]) -> [f64; 5] {
    std::array::from_fn(|i| y[i] + h * k[i])
}

/// One classical RK4 step over `[0, DT]`, as Gymnasium's `rk4` computes it.
fn rk4(y0: &[f64; 5]) -> [f64; 5] {
    let dt = DT - 0.0;
    let dt2 = dt / 2.0;
    let k1 = dsdt(y0);
    let k2 = dsdt(&axpy(y0, dt2, &k1));
    let k3 = dsdt(&axpy(y0, dt2, &k2));
    let k4 = dsdt(&axpy(y0, dt, &k3));
    let c = dt / 6.0;
    std::array::from_fn(|i| y0[i] + c * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// Wraps `x` into `[m, big_m]` by whole periods (Gymnasium's `wrap`).
pub fn wrap(mut x: f64, m: f64, big_m: f64) -> f64 {
    let diff = big_m - m;
    while x > big_m {
        x -= diff;
    }
    while x < m {
        x += diff;
    }
    x
}

/// Clamps `x` into `[m, big_m]` (Gymnasium's `bound`: `min(max(x, m), M)`).
pub fn bound(x: f64, m: f64, big_m: f64) -> f64 {
    let lo = if m > x { m } else { x };
    if big_m < lo { big_m } else { lo }
}

impl Acrobot {
    /// A new environment (call `reset` before stepping).
    pub fn new() -> Self {
        let high = [1.0, 1.0, 1.0, 1.0, MAX_VEL_1 as f32, MAX_VEL_2 as f32];
        Self {
            state: [0.0; 4],
            rng: ChaCha8Rng::seed_from_u64(0),
            observation_space: Space::Box {
                low: high.iter().map(|h| -h).collect(),
                high: high.to_vec(),
            },
            action_space: Space::Discrete { n: 3 },
        }
    }

    fn obs(&self) -> Vec<f32> {
        let s = &self.state;
        [s[0].cos(), s[0].sin(), s[1].cos(), s[1].sin(), s[2], s[3]]
            .iter()
            .map(|v| *v as f32)
            .collect()
    }

    fn terminal(&self) -> bool {
        let s = &self.state;
        -s[0].cos() - (s[1] + s[0]).cos() > 1.0
    }
}

impl PhysicalState for Acrobot {
    fn state(&self) -> Vec<f64> {
        self.state.to_vec()
    }
    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 4)?;
        self.state.copy_from_slice(state);
        Ok(())
    }
}

impl Env for Acrobot {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        for v in &mut self.state {
            // Gymnasium casts the reset state to float32.
            *v = uniform(&mut self.rng, -0.1, 0.1) as f32 as f64;
        }
        Ok(self.obs())
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let torque = AVAIL_TORQUE[action.index()];
        let s = self.state;
        let ns = rk4(&[s[0], s[1], s[2], s[3], torque]);
        self.state = [
            wrap(ns[0], -PI, PI),
            wrap(ns[1], -PI, PI),
            bound(ns[2], -MAX_VEL_1, MAX_VEL_1),
            bound(ns[3], -MAX_VEL_2, MAX_VEL_2),
        ];
        let terminated = self.terminal();
        Ok(Step {
            obs: self.obs(),
            reward: if terminated { 0.0 } else { -1.0 },
            terminated,
            truncated: false,
        })
    }
}
