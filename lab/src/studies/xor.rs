//! Study 1: the XOR buttons (seed 003, Example 1). Behaviour cloning's excess loss grows like
//! `T^2 epsilon` with the horizon `T` at a fixed per-step error `epsilon`, DAgger's like
//! `T epsilon`, when the expert can recover.
//!
//! The construction. The lecture's argument is about a learner whose classifier errs with
//! probability `epsilon`; a tabular or tree learner fed enough labels errs never, so the learner's
//! error rate is set ([`stagger_learner::policies::Erring`]): each learned policy, bought and trained over
//! the server, presses the other button with probability `epsilon` at every step. In training
//! the rollouts err at a higher rate, so that the interactive learners reach the states after a
//! mistake. Then each policy's excess loss (wrong presses per episode; the expert makes none) is
//! measured by Monte Carlo at horizons `T`, with common random numbers, and the growth exponent is
//! the least-squares slope of `log excess` on `log T`.
//!
//! Two tasks. On the plain XOR task (4 observations) the expert's rule `XOR(x_t, a_{t-1})` never
//! recovers from a mistake, so every learner that imitates it, BC or DAgger, pays `T^2 epsilon`:
//! DAgger's guarantee is `u T epsilon` with `u` the cost of one mistake under the expert, here `T`.
//! On XOR with feedback ([`stagger_core::envs::XorFeedback`]: the learner is also shown which
//! button was right at the previous step) the expert recovers at once (`u = 1`). BC's learner (the
//! default 2x64 MLP) only ever sees states where its previous button and the right one agree, so
//! two rules fit its data equally well, `XOR(x_t, a_{t-1})` and `XOR(x_t, c_{t-1})`; what it does
//! after a mistake is whatever the network extrapolates. When it applies the first rule (as the
//! lecture's learner "chooses the rule of applying XOR") it pays `T^2 epsilon`; DAgger and Stagger
//! are labelled on the states after their own mistakes, learn the rule that recovers, and pay
//! `T epsilon`. (A decision tree was tried first: greedy CART sometimes will not split on this
//! parity target at all and returns a one-leaf tree, so the network is the fairer learner here.)

use std::path::Path;
use std::sync::Mutex;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use stagger_core::envs::{Xor, XorExpert, XorFeedback, XorFeedbackExpert};
use stagger_core::{Env, Expert, Model, Policy, TimeLimit};

use stagger_learner::config::{Algo, RunConfig};
use stagger_learner::error::LearnerError;
use stagger_learner::policies::Erring;
use stagger_learner::seeds::derive_seed;

use crate::compare::CompareConfig;

use super::figure::{self, Axes, Series};
use super::{Claim, Lab, Scale, Study, StudyReport, md_table, write_text};

/// The study's settings at one scale.
#[derive(Debug, Clone, PartialEq)]
pub struct XorSettings {
    /// Seeds per learner.
    pub seeds: u64,
    /// Credits each training run may spend (offline 1, interactive 2 per state on the lab's server).
    pub budget: u64,
    /// Error rate of the training rollouts.
    pub train_noise: f64,
    /// The set error rate `epsilon` of the measured policies.
    pub epsilon: f64,
    /// Horizons measured.
    pub horizons: Vec<usize>,
    /// Monte Carlo episodes per (policy, horizon).
    pub episodes: u64,
}

/// The settings of `scale`.
pub fn settings(scale: Scale) -> XorSettings {
    match scale {
        Scale::Full => XorSettings {
            seeds: 3,
            budget: 400,
            train_noise: 0.1,
            epsilon: 0.002,
            horizons: vec![5, 7, 10, 14, 20, 28, 40, 56, 80, 100],
            episodes: 20_000,
        },
        Scale::Ci => XorSettings {
            seeds: CI_SEEDS,
            budget: 200,
            train_noise: 0.1,
            epsilon: 0.005,
            horizons: vec![5, 10, 20, 40],
            episodes: 3_000,
        },
    }
}

/// One learner's measured losses at one horizon (means over seeds and episodes).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct XorPoint {
    /// Task.
    pub env: String,
    /// Learner.
    pub algo: String,
    /// Horizon.
    pub horizon: usize,
    /// Wrong presses per episode (the expert's excess loss is 0).
    pub excess: f64,
    /// Steps per episode where the learner's press differs from the expert's label on the learner's
    /// own state (the loss DAgger minimises, on its own distribution).
    pub disagreement: f64,
}

const ALGOS: [Algo; 5] = [
    Algo::Bc,
    Algo::Dagger,
    Algo::Stagger,
    Algo::Forward,
    Algo::Smile,
];

/// The learners the lecture gives `u T epsilon` when the expert recovers: labelled on their own
/// states (DAgger, Stagger) or on the states of their own earlier policies (Forward Training's
/// per-step policies, SMILe's mixture).
const INTERACTIVE: [Algo; 4] = [Algo::Dagger, Algo::Stagger, Algo::Forward, Algo::Smile];
const TASKS: [(&str, &str); 2] = [("xor", "tabular"), ("xor-feedback", "mlp")];

/// Seeds per learner of the reduced scale: BC's extrapolation differs between seeds, so even the
/// reduced study pools a few.
const CI_SEEDS: u64 = 3;

/// Runs the study into `dir`.
pub fn run(lab: &Lab<'_>, dir: &Path) -> Result<StudyReport, LearnerError> {
    let mut s = settings(lab.scale);
    s.seeds = lab.seeds.unwrap_or(s.seeds);
    let mut report = StudyReport::new(Study::Xor, lab.scale);
    report.notes.push(format!(
        "learners: {} on xor (tabular class) and xor-feedback (MLP 2x64), {} seed(s) each, \
         {} credits each at offline 1 / interactive 2, trained with rollouts erring at {}",
        ALGOS.map(|a| a.name()).join(", "),
        s.seeds,
        s.budget,
        s.train_noise
    ));
    report.notes.push(format!(
        "measured: each learned policy erring with epsilon = {} per step, {} Monte Carlo episodes per \
         horizon T in {:?} (common random numbers)",
        s.epsilon, s.episodes, s.horizons
    ));
    report.notes.push(format!(
        "forward trains one policy per step of the training horizon ({}, with {} rollouts per \
         step so that it spends the budget); at longer horizons its last step's policy acts, on \
         states no step was labelled on. smile: one rollout per iteration, alpha {}",
        stagger_core::registry::horizon("xor").map_err(|e| LearnerError::Config(e.to_string()))?,
        (s.budget
            / (2 * stagger_core::registry::horizon("xor")
                .map_err(|e| LearnerError::Config(e.to_string()))? as u64))
            .max(1),
        stagger_learner::config::IterativeConfig::default().alpha
    ));
    let mut points = Vec::new();
    for (env, policy) in TASKS {
        let (models, reach) = train(lab, dir, env, policy, &s)?;
        report.tables.push(reach);
        for (algo, seeds) in &models {
            for &h in &s.horizons {
                let (mut excess, mut disagreement) = (0.0, 0.0);
                for m in seeds {
                    let (e, d) = measure(env, m.as_ref(), h, &s, lab.seed)?;
                    excess += e / seeds.len() as f64;
                    disagreement += d / seeds.len() as f64;
                }
                points.push(XorPoint {
                    env: env.to_owned(),
                    algo: algo.clone(),
                    horizon: h,
                    excess,
                    disagreement,
                });
            }
        }
    }
    write_csv(&dir.join("excess.csv"), &points)?;
    let exponent = |env: &str, algo: &str, f: fn(&XorPoint) -> f64| {
        let pts: Vec<(f64, f64)> = points
            .iter()
            .filter(|p| p.env == env && p.algo == algo)
            .map(|p| (p.horizon as f64, f(p)))
            .collect();
        log_log_slope(&pts)
    };
    let excess = |p: &XorPoint| p.excess;
    let disagreement = |p: &XorPoint| p.disagreement;
    let mut rows = Vec::new();
    for (env, _) in TASKS {
        for algo in ALGOS {
            let at_max = points
                .iter()
                .filter(|p| p.env == env && p.algo == algo.name())
                .max_by_key(|p| p.horizon)
                .expect("measured");
            rows.push(vec![
                env.to_owned(),
                algo.name().to_owned(),
                format!("{:.2}", exponent(env, algo.name(), excess)),
                format!("{:.2}", exponent(env, algo.name(), disagreement)),
                format!("{:.4}", at_max.excess),
                format!("{:.4}", at_max.disagreement),
            ]);
        }
    }
    let t_max = *s.horizons.iter().max().expect("horizons");
    let analytic = bc_closed_form(s.epsilon, t_max);
    report.tables.push((
        "Growth exponents of the excess loss (slope of log loss on log T)".into(),
        md_table(
            &[
                "task",
                "learner",
                "exponent of excess loss",
                "exponent of disagreement",
                &format!("excess at T = {t_max}"),
                &format!("disagreement at T = {t_max}"),
            ],
            &rows,
        ),
    ));
    let e = |env: &str, a: Algo| exponent(env, a.name(), excess);
    let at = |env: &str, a: Algo| {
        points
            .iter()
            .find(|p| p.env == env && p.algo == a.name() && p.horizon == t_max)
            .map_or(f64::NAN, |p| p.excess)
    };
    report.claims.push(Claim::new(
        "feedback-bc-quadratic",
        "With a recovering expert, BC's excess loss grows like T^2 epsilon (exponent >= 1.6)",
        e("xor-feedback", Algo::Bc) >= 1.6,
        format!("exponent {:.2}", e("xor-feedback", Algo::Bc)),
    ));
    for algo in INTERACTIVE {
        report.claims.push(Claim::new(
            &format!("feedback-{}-linear", algo.name()),
            format!(
                "With a recovering expert, {}'s excess loss grows like T epsilon (exponent <= 1.3)",
                algo.name()
            ),
            e("xor-feedback", algo) <= 1.3,
            format!("exponent {:.2}", e("xor-feedback", algo)),
        ));
    }
    let ratio = at("xor-feedback", Algo::Bc) / at("xor-feedback", Algo::Dagger);
    report.claims.push(Claim::new(
        "feedback-gap",
        format!("At T = {t_max}, BC's excess loss is at least twice DAgger's"),
        ratio >= 2.0,
        format!(
            "BC {:.4}, DAgger {:.4} (ratio {ratio:.1})",
            at("xor-feedback", Algo::Bc),
            at("xor-feedback", Algo::Dagger)
        ),
    ));
    // On the plain task the expert's rule passes a mistake on for ever (u = T): each learner's
    // exponent, judged on its own.
    for algo in ALGOS {
        report.claims.push(Claim::new(
            &format!("plain-{}-quadratic", algo.name()),
            format!(
                "On the plain XOR task the expert never recovers, so {} pays T^2 epsilon too \
                 (exponent >= 1.6)",
                algo.name()
            ),
            e("xor", algo) >= 1.6,
            format!("exponent {:.2}", e("xor", algo)),
        ));
    }
    // The error the interactive learners minimise, on their own states, adds up linearly; so does
    // everyone's on the plain task, where the expert's labels are the XOR rule itself. Forward
    // Training is left out: past the training horizon its last step's policy acts on states no
    // step was labelled on (its exponents are in the table).
    let stationary: Vec<Algo> = ALGOS.into_iter().filter(|&a| a != Algo::Forward).collect();
    let labelled_on_own: Vec<Algo> = INTERACTIVE
        .into_iter()
        .filter(|&a| a != Algo::Forward)
        .collect();
    let mut dis = Vec::new();
    for (env, algos) in [("xor", &stationary), ("xor-feedback", &labelled_on_own)] {
        for a in algos {
            dis.push((
                format!("{env}/{}", a.name()),
                exponent(env, a.name(), disagreement),
            ));
        }
    }
    report.claims.push(Claim::new(
        "disagreement-linear",
        "The per-step error on the learner's own states adds up linearly (T epsilon; disagreement \
         exponents <= 1.2) where the learner was labelled on its own states; the compounding is in \
         the task loss",
        dis.iter().all(|(_, x)| *x <= 1.2),
        dis.iter()
            .map(|(n, x)| format!("{n} {x:.2}"))
            .collect::<Vec<_>>()
            .join(", "),
    ));
    let mc = at("xor", Algo::Bc);
    report.claims.push(Claim::new(
        "plain-bc-closed-form",
        format!(
            "BC's measured excess on plain XOR at T = {t_max} matches the closed form \
             sum_t (1 - (1 - 2 eps)^t) / 2 within 10 %"
        ),
        (mc - analytic).abs() <= 0.1 * analytic,
        format!("measured {mc:.4}, closed form {analytic:.4}"),
    ));
    for (env, _) in TASKS {
        let series: Vec<Series> = ALGOS
            .iter()
            .map(|a| Series {
                name: a.name().to_owned(),
                points: points
                    .iter()
                    .filter(|p| p.env == env && p.algo == a.name())
                    .map(|p| (p.horizon as f64, p.excess))
                    .collect(),
            })
            .chain(std::iter::once(Series {
                name: "T epsilon".into(),
                points: s
                    .horizons
                    .iter()
                    .map(|&h| (h as f64, h as f64 * s.epsilon))
                    .collect(),
            }))
            .collect();
        let file = format!("excess-{env}.png");
        figure::lines(
            &dir.join(&file),
            &Axes {
                title: &format!("{env}: excess loss at epsilon = {}", s.epsilon),
                x: "horizon T",
                y: "excess loss per episode",
                log_log: true,
            },
            &series,
        )?;
        report.figures.push(file);
    }
    Ok(report)
}

/// The learned policies by learner, and the training runs' first-reach table.
type Trained = (Vec<(String, Vec<Box<dyn Model>>)>, (String, String));

/// One trained policy: its learner, seed and model.
type Learned = (String, u64, Box<dyn Model>);

/// Trains every learner on `env` over the lab's server; the learned policies by learner.
fn train(
    lab: &Lab<'_>,
    dir: &Path,
    env: &str,
    policy: &str,
    s: &XorSettings,
) -> Result<Trained, LearnerError> {
    let mut base = RunConfig::new(Algo::Bc, env, policy, s.budget, lab.seed);
    base.eval.every = (s.budget / 4).max(1);
    base.eval.episodes = 20;
    base.action_noise = s.train_noise;
    let mut config = CompareConfig::of_algos(&ALGOS, &base, s.seeds, lab.seed);
    // Forward Training stops after its H iterations: enough rollouts per iteration that it too
    // spends the budget (one label each, at 2 credits). SMILe iterates (one rollout each) until
    // the budget is spent.
    let horizon = stagger_core::registry::horizon(env)
        .map_err(|e| LearnerError::Config(e.to_string()))? as u64;
    for v in &mut config.variants {
        if v.algo == Algo::Forward {
            v.iterative.rollouts = (s.budget / (2 * horizon)).max(1) as u32;
        }
    }
    let models: Mutex<Vec<Learned>> = Mutex::new(Vec::new());
    // The study scores the trained policies themselves, which a kept run does not hold.
    let result = lab.compare_fresh(&config, &dir.join(env), &|r| {
        if let Some(model) = &r.model {
            models.lock().expect("models").push((
                r.config.display_name(),
                r.config.seed,
                model.boxed_clone(),
            ));
        }
    })?;
    let mut models = models.into_inner().expect("models");
    models.sort_by_key(|m| m.1);
    // The expert never errs: its return is the horizon. The runs' own evaluations err at the
    // training rate, so 95 % of it may be out of reach.
    let expert = stagger_core::registry::horizon(env)
        .map_err(|e| LearnerError::Config(e.to_string()))? as f64;
    let reach = (
        format!(
            "{env}: training runs (rollouts and evaluations erring at {}), first reaching 95 % of the expert",
            s.train_noise
        ),
        super::reach::table(&super::reach::first_reach(&result.curve, expert), expert),
    );
    let learned = ALGOS
        .iter()
        .map(|a| {
            let name = a.name().to_owned();
            let ms = models
                .iter()
                .filter(|m| m.0 == name)
                .map(|m| m.2.boxed_clone())
                .collect();
            (name, ms)
        })
        .collect();
    Ok((learned, reach))
}

/// Excess loss and disagreement per episode of `model` erring at `epsilon` on `env` with horizon
/// `h`, over the settings' episodes (episode `i` uses the same seeds for every policy and horizon).
fn measure(
    env: &str,
    model: &dyn Model,
    h: usize,
    s: &XorSettings,
    seed: u64,
) -> Result<(f64, f64), LearnerError> {
    let (mut task, expert): (Box<dyn Env>, Box<dyn Expert>) = if env == "xor" {
        (
            Box::new(TimeLimit::new(Xor::new(), h)),
            Box::new(XorExpert::new()),
        )
    } else {
        (
            Box::new(TimeLimit::new(XorFeedback::new(), h)),
            Box::new(XorFeedbackExpert::new()),
        )
    };
    let (mut wrong, mut disagree) = (0u64, 0u64);
    for i in 0..s.episodes {
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(seed, 0x0_5e_ed_0a, i));
        // A mixture over episodes acts with the component it draws now (every other policy draws
        // nothing, so the random numbers stay common across learners).
        let chosen = model.episode_policy(&mut rng);
        let policy = Erring {
            inner: chosen.unwrap_or(model as &dyn Policy),
            actions: 2,
            epsilon: s.epsilon,
        };
        let mut obs = task
            .reset(derive_seed(seed, 0x0e_0e, i))
            .map_err(LearnerError::Environment)?;
        for t in 0..h {
            // Forward Training's policy is one per step (beyond the training horizon, its last
            // step's acts); every other learner's is the same at every step.
            let a = policy.act_at(t, &obs, &mut rng);
            if a != expert.act(&obs) {
                disagree += 1;
            }
            let step = task.step(&a).map_err(LearnerError::Environment)?;
            if step.reward == 0.0 {
                wrong += 1;
            }
            let done = step.done();
            obs = step.obs;
            if done {
                break;
            }
        }
    }
    let n = s.episodes as f64;
    Ok((wrong as f64 / n, disagree as f64 / n))
}

/// Expected wrong presses of the XOR rule erring at `eps` over `t` steps: a press is wrong when an
/// odd number of errors happened up to it, with probability `(1 - (1 - 2 eps)^k) / 2` at step `k`.
pub fn bc_closed_form(eps: f64, t: usize) -> f64 {
    (1..=t)
        .map(|k| (1.0 - (1.0 - 2.0 * eps).powi(k as i32)) / 2.0)
        .sum()
}

/// Least-squares slope of `ln y` on `ln x` (NaN with fewer than two positive points).
pub fn log_log_slope(points: &[(f64, f64)]) -> f64 {
    let pts: Vec<(f64, f64)> = points
        .iter()
        .filter(|(x, y)| *x > 0.0 && *y > 0.0)
        .map(|(x, y)| (x.ln(), y.ln()))
        .collect();
    if pts.len() < 2 {
        return f64::NAN;
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    sxy / sxx
}

fn write_csv(path: &Path, points: &[XorPoint]) -> Result<(), LearnerError> {
    let mut s = String::from("env,algo,horizon,excess,disagreement\n");
    for p in points {
        s.push_str(&format!(
            "{},{},{},{},{}\n",
            p.env, p.algo, p.horizon, p.excess, p.disagreement
        ));
    }
    write_text(path, &s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slope_of_a_power_law_is_its_exponent_and_the_closed_form_is_quadratic_then_linear() {
        let quad: Vec<(f64, f64)> = [5.0, 10.0, 40.0]
            .iter()
            .map(|&t| (t, 3.0 * t * t))
            .collect();
        assert!((log_log_slope(&quad) - 2.0).abs() < 1e-12);
        assert!(log_log_slope(&[(1.0, 1.0)]).is_nan());
        // Small T eps: about eps T^2 / 2 (plus eps T / 2); large: about T / 2.
        let eps = 1e-4;
        let small = bc_closed_form(eps, 10);
        assert!((small - eps * 55.0).abs() < 1e-4, "{small}");
        assert!((bc_closed_form(0.25, 10_000) / 10_000.0 - 0.5).abs() < 1e-3);
    }
}
