//! Policy classes, datasets, rollouts and evaluation, on synthetic data, a tiny environment defined
//! here, and the real CartPole environment with its real expert.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use stagger_core::EnvFault;
use stagger_core::registry::{make_env, make_expert};
use stagger_core::{
    Action, AnnotationKind, Dataset, Env, ExpertPolicy, LabeledState, LinearConfig, LossKind,
    MlpConfig, MlpExpert, Model, Policy, PolicyClass, RolloutOptions, Space, Step, Trajectory,
    evaluate, rollout, rollout_with, squared_error, zero_one_loss,
};

fn item(state: Vec<f32>, action: Action) -> LabeledState {
    LabeledState {
        state,
        action,
        kind: AnnotationKind::Offline,
        t: 0,
        episode: 0,
    }
}

/// Points in `[-1, 1]^2` at least `margin` away from both axes, labelled by `label`.
fn points(n: usize, seed: u64, margin: f32, label: impl Fn(f32, f32) -> usize) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut d = Dataset::new();
    while d.len() < n {
        let (x, y): (f32, f32) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        if x.abs() < margin || y.abs() < margin {
            continue;
        }
        d.push(item(vec![x, y], Action::Discrete(label(x, y))));
    }
    d
}

fn xor_of_signs(x: f32, y: f32) -> usize {
    usize::from((x > 0.0) != (y > 0.0))
}

fn square() -> Space {
    Space::uniform_box(2, -1.0, 1.0)
}

fn mlp(config: MlpConfig) -> PolicyClass {
    PolicyClass::Mlp(config)
}

#[test]
fn tabular_reproduces_its_labels_exactly() {
    let n_states = 300;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let truth: Vec<usize> = (0..n_states).map(|_| rng.random_range(0..7)).collect();
    let mut data = Dataset::new();
    for _ in 0..2000 {
        let s = rng.random_range(0..n_states);
        data.push(item(vec![s as f32], Action::Discrete(truth[s])));
    }
    let mut model = PolicyClass::parse("tabular")
        .unwrap()
        .build(
            &Space::Discrete { n: n_states },
            &Space::Discrete { n: 7 },
            0,
        )
        .unwrap();
    let report = model.fit(&data).unwrap();
    assert_eq!(report.loss, 0.0);
    assert_eq!(zero_one_loss(&*model, &data), 0.0);
}

#[test]
fn linear_separates_a_linearly_separable_set() {
    let data = points(400, 1, 0.0, |x, y| usize::from(2.0 * x - y > 0.2));
    // Keep a margin around the separating line so a finite number of steps reaches zero error.
    let data = Dataset {
        items: data
            .items
            .into_iter()
            .filter(|it| (2.0 * it.state[0] - it.state[1] - 0.2).abs() > 0.1)
            .collect(),
    };
    let mut model = PolicyClass::parse("linear")
        .unwrap()
        .build(&square(), &Space::Discrete { n: 2 }, 3)
        .unwrap();
    let before = zero_one_loss(&*model, &data);
    let report = model.fit(&data).unwrap();
    assert_eq!(zero_one_loss(&*model, &data), 0.0, "before fit: {before}");
    assert!(report.loss < 0.3, "cross-entropy {}", report.loss);
}

#[test]
fn linear_cannot_fit_xor_but_the_mlp_can() {
    let data = points(400, 2, 0.1, xor_of_signs);
    let mut linear = PolicyClass::parse("linear")
        .unwrap()
        .build(&square(), &Space::Discrete { n: 2 }, 0)
        .unwrap();
    linear.fit(&data).unwrap();
    assert!(
        zero_one_loss(&*linear, &data) > 0.2,
        "XOR is not linearly separable"
    );

    let mut net = mlp(MlpConfig {
        hidden: vec![32, 32],
        lr: 5e-3,
        ..MlpConfig::default()
    })
    .build(&square(), &Space::Discrete { n: 2 }, 0)
    .unwrap();
    net.fit(&data).unwrap();
    let train = zero_one_loss(&*net, &data);
    let test = zero_one_loss(&*net, &points(400, 99, 0.1, xor_of_signs));
    assert!(train <= 0.01, "train error {train}");
    assert!(test <= 0.03, "test error {test}");
}

#[test]
fn warm_refits_learn_new_points() {
    // Fit on two quadrants only, then add the other two, whose labels the first fit cannot guess
    // (it extrapolates a line), and refit warm.
    let config = MlpConfig {
        hidden: vec![32, 32],
        lr: 5e-3,
        refit_steps: 25,
        ..MlpConfig::default()
    };
    let mut data = points(300, 3, 0.1, xor_of_signs);
    let (old, new): (Vec<_>, Vec<_>) = data.items.drain(..).partition(|it| it.state[0] > 0.0);
    data.items = old;
    let new = Dataset { items: new };
    let mut model = mlp(config)
        .build(&square(), &Space::Discrete { n: 2 }, 11)
        .unwrap();
    model.fit(&data).unwrap();
    let before = zero_one_loss(&*model, &new);
    data.extend(new.items.iter().cloned());
    let mut steps = 0;
    for _ in 0..40 {
        steps += model.refit(&data).unwrap().steps;
    }
    let after = zero_one_loss(&*model, &new);
    assert_eq!(steps, 40 * 25, "a refit does a fixed number of steps");
    assert!(
        before > 0.3,
        "the first fit should not know the new quadrants: {before}"
    );
    assert!(
        after < 0.05,
        "warm refits should learn them: {before} -> {after}"
    );
    assert!(zero_one_loss(&*model, &data) < 0.05);
}

#[test]
fn refit_work_does_not_grow_with_the_dataset() {
    for class in ["linear", "mlp"] {
        let mut model = PolicyClass::parse(class)
            .unwrap()
            .with_refit_steps(7)
            .build(&square(), &Space::Discrete { n: 2 }, 0)
            .unwrap();
        let small = points(50, 4, 0.0, xor_of_signs);
        let large = points(5000, 4, 0.0, xor_of_signs);
        model.fit(&small).unwrap();
        assert_eq!(model.refit(&small).unwrap().steps, 7);
        assert_eq!(model.refit(&large).unwrap().steps, 7);
    }
}

#[test]
fn same_seed_gives_bitwise_identical_parameters() {
    let data = points(200, 5, 0.0, xor_of_signs);
    let more = points(300, 6, 0.0, xor_of_signs);
    for class in ["linear", "mlp"] {
        let run = |seed: u64| {
            let mut m = PolicyClass::parse(class)
                .unwrap()
                .build(&square(), &Space::Discrete { n: 2 }, seed)
                .unwrap();
            let r1 = m.fit(&data).unwrap();
            let r2 = m.refit(&more).unwrap();
            (m.to_safetensors().unwrap(), r1, r2)
        };
        let (a, ra1, ra2) = run(7);
        let (b, rb1, rb2) = run(7);
        let (c, _, _) = run(8);
        assert!(a == b, "{class}: same seed, same bytes");
        assert_eq!((ra1, ra2), (rb1, rb2));
        assert!(a != c, "{class}: another seed gives other parameters");
        // A from-scratch fit starts over: refitting then fitting again equals a single fit.
        let mut m = PolicyClass::parse(class)
            .unwrap()
            .build(&square(), &Space::Discrete { n: 2 }, 7)
            .unwrap();
        m.fit(&more).unwrap();
        m.fit(&data).unwrap();
        m.refit(&more).unwrap();
        assert_eq!(
            m.to_safetensors().unwrap(),
            a,
            "{class}: fit resets everything"
        );
    }
}

#[test]
fn wide_one_hot_inputs_are_deterministic_too() {
    // 1500 one-hot inputs make the first matmul large enough for candle's multi-threaded gemm.
    let n = 1500;
    let data = Dataset {
        items: (0..3000)
            .map(|i| item(vec![(i * 7 % n) as f32], Action::Discrete(i % 3)))
            .collect(),
    };
    let run = || {
        let mut m = mlp(MlpConfig {
            hidden: vec![64],
            min_fit_steps: 20,
            fit_epochs: 0,
            batch_size: 256,
            ..MlpConfig::default()
        })
        .build(&Space::Discrete { n }, &Space::Discrete { n: 3 }, 4)
        .unwrap();
        m.fit(&data).unwrap();
        m.refit(&data).unwrap();
        m.to_safetensors().unwrap()
    };
    assert!(run() == run());
}

#[test]
fn a_mismatched_aggregate_is_an_error_in_warm_refits_too() {
    let data = points(50, 1, 0.0, xor_of_signs);
    for class in ["linear", "mlp", "tabular"] {
        let (obs, act) = if class == "tabular" {
            (Space::Discrete { n: 4 }, Space::Discrete { n: 2 })
        } else {
            (square(), Space::Discrete { n: 2 })
        };
        let good = if class == "tabular" {
            Dataset {
                items: vec![item(vec![1.0], Action::Discrete(1))],
            }
        } else {
            data.clone()
        };
        let mut m = PolicyClass::parse(class)
            .unwrap()
            .build(&obs, &act, 0)
            .unwrap();
        m.fit(&good).unwrap();
        let mut bad = good.clone();
        bad.items
            .iter_mut()
            .for_each(|it| it.action = Action::Continuous(vec![0.5]));
        bad.push(item(vec![0.0, 0.0], Action::Discrete(5)));
        let err = m.refit(&bad).expect_err("mismatched labels are refused");
        assert!(
            matches!(err, stagger_core::FitError::Mismatch(_)),
            "{class}: {err}"
        );
    }
}

#[test]
fn clones_are_independent_copies() {
    let data = points(100, 7, 0.0, xor_of_signs);
    let mut m = mlp(MlpConfig::default())
        .build(&square(), &Space::Discrete { n: 2 }, 1)
        .unwrap();
    m.fit(&data).unwrap();
    let copy = m.boxed_clone();
    assert!(copy.to_safetensors().unwrap() == m.to_safetensors().unwrap());
    m.refit(&points(100, 8, 0.0, |_, _| 1)).unwrap();
    assert!(copy.to_safetensors().unwrap() != m.to_safetensors().unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let agree = data
        .items
        .iter()
        .filter(|it| copy.act(&it.state, &mut rng) == it.action)
        .count();
    assert!(
        agree as f64 / data.len() as f64 > 0.9,
        "the copy kept the fit"
    );
}

/// `y = A x + b + noise` on 3 inputs and 2 outputs, inside the action box.
fn regression(n: usize, noise: f32, seed: u64) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut d = Dataset::new();
    for _ in 0..n {
        let x: Vec<f32> = (0..3).map(|_| rng.random_range(-3.0..3.0)).collect();
        let eps = |rng: &mut ChaCha8Rng| {
            let z: f32 = rng.sample(rand_distr::StandardNormal);
            noise * z
        };
        let y0 = 0.5 * x[0] - 0.25 * x[1] + 0.1 + eps(&mut rng);
        let y1 = -0.3 * x[2] + 0.2 * x[0] - 0.2 + eps(&mut rng);
        d.push(item(x, Action::Continuous(vec![y0, y1])));
    }
    d
}

#[test]
fn continuous_regression_reduces_squared_error_with_both_losses() {
    let obs = Space::uniform_box(3, -3.0, 3.0);
    let act = Space::uniform_box(2, -5.0, 5.0);
    let noise = 0.3;
    let data = regression(1000, noise, 1);
    let test = regression(500, noise, 2);
    for loss in [LossKind::Log, LossKind::Squared] {
        for class in ["linear", "mlp"] {
            let mut m = PolicyClass::parse(class)
                .unwrap()
                .with_loss(loss)
                .build(&obs, &act, 0)
                .unwrap();
            let before = squared_error(&*m, &test).unwrap();
            m.fit(&data).unwrap();
            let after = squared_error(&*m, &test).unwrap();
            // The noise floor is 2 * 0.3^2 = 0.18.
            assert!(after < 0.25, "{class} {loss:?}: {before} -> {after}");
            assert!(
                after < before / 4.0,
                "{class} {loss:?}: {before} -> {after}"
            );
        }
    }
}

#[test]
fn log_loss_learns_the_noise_scale_and_the_plain_loss_does_not() {
    let obs = Space::uniform_box(3, -3.0, 3.0);
    let act = Space::uniform_box(2, -5.0, 5.0);
    let data = regression(2000, 0.3, 3);
    let std_after = |loss: LossKind| -> (Vec<f32>, f64) {
        let mut m = stagger_core::MlpModel::new(
            LinearConfig {
                loss,
                fit_epochs: 100,
                ..LinearConfig::default()
            }
            .to_mlp(),
            &obs,
            &act,
            0,
        )
        .unwrap();
        let r = m.fit(&data).unwrap();
        (m.log_std().iter().map(|l| l.exp()).collect(), r.loss)
    };
    let (log_std, nll) = std_after(LossKind::Log);
    let (plain_std, mse) = std_after(LossKind::Squared);
    for s in &log_std {
        assert!(
            (s - 0.3).abs() < 0.06,
            "Gaussian NLL should find std 0.3: {log_std:?}"
        );
    }
    assert!(plain_std.iter().all(|s| (s - (-1f32).exp()).abs() < 1e-6));
    // NLL of a N(0, 0.3^2) residual is ln(0.3) + 0.5 ln(2 pi) + 0.5 = 0.215 per dimension.
    assert!((nll - 2.0 * 0.215).abs() < 0.1, "nll {nll}");
    assert!((mse - 2.0 * 0.09).abs() < 0.04, "mse {mse}");
}

#[test]
fn discrete_log_and_plain_losses_both_fit() {
    let data = points(300, 9, 0.1, xor_of_signs);
    for loss in [LossKind::Log, LossKind::Squared] {
        let mut m = mlp(MlpConfig {
            hidden: vec![32, 32],
            lr: 5e-3,
            loss,
            ..MlpConfig::default()
        })
        .build(&square(), &Space::Discrete { n: 2 }, 2)
        .unwrap();
        let r = m.fit(&data).unwrap();
        assert!(zero_one_loss(&*m, &data) <= 0.02, "{loss:?}");
        assert!(r.loss < 0.15, "{loss:?}: {}", r.loss);
    }
}

#[test]
fn discrete_observations_are_one_hot_for_neural_classes() {
    // Labels that no function of the index as a number would fit, but one-hot inputs do.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let truth: Vec<usize> = (0..40).map(|_| rng.random_range(0..3)).collect();
    let data = Dataset {
        items: (0..40)
            .map(|s| item(vec![s as f32], Action::Discrete(truth[s])))
            .collect(),
    };
    let mut m = PolicyClass::parse("linear")
        .unwrap()
        .build(&Space::Discrete { n: 40 }, &Space::Discrete { n: 3 }, 0)
        .unwrap();
    m.fit(&data).unwrap();
    assert_eq!(zero_one_loss(&*m, &data), 0.0);
}

#[test]
fn sampling_follows_the_policy_distribution() {
    let data = Dataset {
        items: (0..400)
            .map(|i| item(vec![0.5, 0.5], Action::Discrete(usize::from(i % 4 == 0))))
            .collect(),
    };
    let mut m = mlp(MlpConfig::default())
        .build(&square(), &Space::Discrete { n: 2 }, 0)
        .unwrap();
    m.fit(&data).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    assert_eq!(m.act(&[0.5, 0.5], &mut rng), Action::Discrete(0));
    let ones = (0..4000)
        .filter(|_| m.sample(&[0.5, 0.5], &mut rng) == Action::Discrete(1))
        .count();
    let share = ones as f64 / 4000.0;
    assert!((share - 0.25).abs() < 0.05, "sampled share {share}");
}

/// A walk on a line: the state is the position, actions move left or right, the reward is 1 when the
/// walker ends the step closer to 0. Reset draws the start from the seed; 30 steps at most.
struct Walk {
    obs: Space,
    act: Space,
    x: f32,
    t: usize,
}

impl Walk {
    fn new() -> Self {
        Self {
            obs: Space::uniform_box(1, -100.0, 100.0),
            act: Space::Discrete { n: 2 },
            x: 0.0,
            t: 0,
        }
    }
}

impl Env for Walk {
    fn observation_space(&self) -> &Space {
        &self.obs
    }
    fn action_space(&self) -> &Space {
        &self.act
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.x = rng.random_range(-10..=10) as f32;
        self.t = 0;
        Ok(vec![self.x])
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        let before = self.x.abs();
        self.x += if action.index() == 1 { 1.0 } else { -1.0 };
        self.t += 1;
        Ok(Step {
            obs: vec![self.x],
            reward: if self.x.abs() < before { 1.0 } else { 0.0 },
            terminated: self.x.abs() > 20.0,
            truncated: self.t >= 30,
        })
    }
}

/// Moves toward 0, or randomly when `noisy`.
struct Homing {
    noisy: bool,
}

impl Policy for Homing {
    fn act(&self, obs: &[f32], rng: &mut dyn rand::RngCore) -> Action {
        if self.noisy {
            Action::Discrete(rng.random_range(0..2))
        } else {
            Action::Discrete(usize::from(obs[0] < 0.0))
        }
    }
}

#[test]
fn rollouts_record_the_episode() {
    let mut env = Walk::new();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let t = rollout(&mut env, &Homing { noisy: false }, 3, &mut rng).unwrap();
    assert_eq!(t.len(), 30);
    assert!(t.steps.last().unwrap().truncated);
    let start = t.steps[0].obs[0].abs();
    // Homing reaches 0 after `start` rewarded steps, then oscillates, rewarded every other step.
    assert_eq!(
        t.total_return(),
        (start + ((30.0 - start) / 2.0).floor()) as f64
    );
    // Each recorded obs is the state the action was taken in.
    for w in t.steps.windows(2) {
        let dx = if w[0].action.index() == 1 { 1.0 } else { -1.0 };
        assert_eq!(w[1].obs[0], w[0].obs[0] + dx);
    }
    let last = &t.steps[29];
    let dx = if last.action.index() == 1 { 1.0 } else { -1.0 };
    assert_eq!(t.final_obs[0], last.obs[0] + dx);
    let capped = rollout_with(
        &mut env,
        &Homing { noisy: false },
        3,
        &mut rng,
        RolloutOptions {
            max_steps: Some(5),
            sample: false,
        },
    )
    .unwrap();
    assert_eq!(capped.len(), 5);
    assert!(capped.steps[4].truncated);
    let mut expected = t.steps[..5].to_vec();
    expected[4].truncated = true;
    assert_eq!(capped.steps, expected);
    // Trajectories round-trip through JSON lines.
    let mut buf = Vec::new();
    Trajectory::write_jsonl(&[t.clone(), capped], &mut buf).unwrap();
    let back = Trajectory::read_jsonl(&buf[..]).unwrap();
    assert_eq!(back[0], t);
}

#[test]
fn evaluation_is_deterministic_per_seed() {
    let mut env = Walk::new();
    let noisy = Homing { noisy: true };
    let a = evaluate(&mut env, &noisy, 20, 1).unwrap();
    let b = evaluate(&mut env, &noisy, 20, 1).unwrap();
    let c = evaluate(&mut env, &noisy, 20, 2).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.returns, c.returns);
    assert_eq!(a.returns.len(), 20);
    assert!(a.ci80.0 <= a.mean && a.mean <= a.ci80.1);
    assert!(a.ci80.1 - a.ci80.0 < 4.0 * a.std);
    let good = evaluate(&mut env, &Homing { noisy: false }, 20, 1).unwrap();
    assert!(
        good.mean > a.mean,
        "homing beats random: {} vs {}",
        good.mean,
        a.mean
    );
    assert!(evaluate(&mut env, &noisy, 0, 1).is_err());
}

#[test]
fn behaviour_cloning_in_the_walk_recovers_the_policy() {
    let mut env = Walk::new();
    let expert = Homing { noisy: false };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut data = Dataset::new();
    for ep in 0..20 {
        let t = rollout(&mut env, &expert, 100 + ep, &mut rng).unwrap();
        data.extend(t.labeled_states(AnnotationKind::Offline, ep));
    }
    let mut model = PolicyClass::parse("linear")
        .unwrap()
        .build(env.observation_space(), env.action_space(), 0)
        .unwrap();
    model.fit(&data).unwrap();
    let learned = evaluate(&mut env, &*model, 20, 5).unwrap();
    let reference = evaluate(&mut env, &expert, 20, 5).unwrap();
    assert_eq!(learned.mean, reference.mean);
}

#[test]
fn cartpole_behaviour_cloning_reaches_the_expert() {
    let expert = make_expert("cartpole").unwrap();
    let mut env = make_env("cartpole").unwrap();
    let expert_policy = ExpertPolicy(expert.clone());
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut data = Dataset::new();
    for ep in 0..10u64 {
        let t = rollout(&mut *env, &expert_policy, 1000 + ep, &mut rng).unwrap();
        assert_eq!(t.len(), 500, "the expert balances for 500 steps");
        data.extend(t.labeled_states(AnnotationKind::Offline, ep));
    }
    assert_eq!(data.len(), 5000);
    let expert_stats = evaluate(&mut *env, &expert_policy, 10, 7).unwrap();
    assert_eq!(expert_stats.mean, 500.0);
    for class in ["mlp", "linear"] {
        let mut model = PolicyClass::parse(class)
            .unwrap()
            .build(env.observation_space(), env.action_space(), 0)
            .unwrap();
        model.fit(&data).unwrap();
        let agreement = 1.0 - zero_one_loss(&*model, &data);
        let stats = evaluate(&mut *env, &*model, 10, 7).unwrap();
        eprintln!(
            "cartpole BC {class}: train agreement {agreement:.4}, return {:.1} +- {:.1} (80% CI {:.1}..{:.1})",
            stats.mean, stats.std, stats.ci80.0, stats.ci80.1
        );
        assert!(agreement > 0.9, "{class}: agreement {agreement}");
        assert!(stats.mean >= 475.0, "{class}: BC return {}", stats.mean);
    }
}

#[test]
fn learned_mlp_loads_as_an_expert_with_the_same_actions() {
    let obs = Space::Box {
        low: vec![-4.8, f32::NEG_INFINITY, -0.42, f32::NEG_INFINITY],
        high: vec![4.8, f32::INFINITY, 0.42, f32::INFINITY],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let data = Dataset {
        items: (0..300)
            .map(|_| {
                let s: Vec<f32> = vec![
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-0.2..0.2),
                    rng.random_range(-3.0..3.0),
                ];
                let a = usize::from(s[2] + 0.3 * s[3] > 0.0);
                item(s, Action::Discrete(a))
            })
            .collect(),
    };
    for (act, labels) in [
        (Space::Discrete { n: 2 }, data.clone()),
        (
            Space::uniform_box(1, -1.0, 1.0),
            Dataset {
                items: data
                    .items
                    .iter()
                    .map(|it| {
                        item(
                            it.state.clone(),
                            Action::Continuous(vec![it.state[2] * 3.0]),
                        )
                    })
                    .collect(),
            },
        ),
    ] {
        let mut m = mlp(MlpConfig {
            min_fit_steps: 100,
            fit_epochs: 5,
            ..MlpConfig::default()
        })
        .build(&obs, &act, 0)
        .unwrap();
        m.fit(&labels).unwrap();
        let expert = MlpExpert::from_bytes(&m.to_safetensors().unwrap()).unwrap();
        use stagger_core::Expert;
        for it in &labels.items {
            let ours = m.act(&it.state, &mut rng);
            let theirs = expert.act(&it.state);
            match (&ours, &theirs) {
                (Action::Continuous(a), Action::Continuous(b)) => {
                    assert!((a[0] - b[0]).abs() < 1e-4, "{a:?} vs {b:?}")
                }
                _ => assert_eq!(ours, theirs),
            }
        }
    }
}

#[test]
fn tabular_behaviour_cloning_on_the_toy_mdps() {
    for (name, episodes) in [("xor", 20u64), ("hybrid-toy", 40)] {
        let expert = make_expert(name).unwrap();
        let mut env = make_env(name).unwrap();
        let expert_policy = ExpertPolicy(expert.clone());
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut data = Dataset::new();
        for ep in 0..episodes {
            let t = rollout(&mut *env, &expert_policy, 500 + ep, &mut rng).unwrap();
            data.extend(t.labeled_states(AnnotationKind::Offline, ep));
        }
        let mut model = PolicyClass::parse("tabular")
            .unwrap()
            .build(env.observation_space(), env.action_space(), 0)
            .unwrap();
        model.fit(&data).unwrap();
        // A deterministic expert: the table reproduces every label it saw.
        assert_eq!(zero_one_loss(&*model, &data), 0.0, "{name}");
        let learned = evaluate(&mut *env, &*model, 20, 3).unwrap();
        let reference = evaluate(&mut *env, &expert_policy, 20, 3).unwrap();
        let untrained = PolicyClass::parse("tabular")
            .unwrap()
            .build(env.observation_space(), env.action_space(), 0)
            .unwrap();
        let random = evaluate(&mut *env, &*untrained, 20, 3).unwrap();
        eprintln!(
            "{name}: expert {:.2}, tabular BC ({} states) {:.2}, random {:.2}",
            reference.mean,
            data.len(),
            learned.mean,
            random.mean
        );
        assert!(learned.mean > random.mean, "{name}");
    }
}
