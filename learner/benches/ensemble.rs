//! Bootstrap-DAgger and MFTPL-P: what an ensemble of 25 costs the learner.
//!
//! 1. Time per annotation of the BD-25 and MP-25(100) policy update at 1k, 5k and 20k annotations
//!    (the 2x64 MLP on cartpole's expert-labelled states, in-process): 25 warm refits per new
//!    annotation, plus the amortised share of the doubling schedule's from-scratch fits (the full
//!    fit at size n is paid over the next n annotations), with the members trained on one thread
//!    and on every core, side by side.
//! 2. The learner's share of a whole BD-25 run of 1000 annotations on PyBullet Hopper (the papers'
//!    task; labels from the real expert in-process, the environment through the bridge): the time
//!    spent fitting, beside the run's wall time and the Bootstrap-DAgger paper's 2508 s.
//!
//! `cargo bench -p stagger-learner --features in-process --bench ensemble` (part 2 needs `scripts/python-env`).
//! `ENSEMBLE_BENCH_PARTS=1` or `=2` runs one part; `ENSEMBLE_BENCH_MEMBERS` changes K.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rand::RngCore;
use stagger_core::registry;
use stagger_core::{Action, Dataset, FitError, FitReport, Model, Policy, PolicyClass};
use stagger_learner::policies::{Combine, Ensemble, Resample};

mod common;
use common::dataset;
use stagger_learner::run_loop::{Session, SessionParts};
use stagger_learner::{
    Algo, Annotator, EvalConfig, InProcessAnnotator, NoProgress, Prices, RefitConfig, RunConfig,
    RunSpec, experiment,
};

fn members(class: &PolicyClass, k: usize) -> Vec<Box<dyn Model>> {
    let entry = registry::env_entry("cartpole").expect("cartpole");
    (0..k)
        .map(|i| {
            class
                .build(&entry.observation_space, &entry.action_space, 11 + i as u64)
                .expect("model")
        })
        .collect()
}

fn part_one(k: usize) {
    let sizes = [1_000usize, 5_000, 20_000];
    let refits = 20;
    let class = PolicyClass::parse("mlp").expect("mlp");
    let all = dataset(sizes[2] + refits);
    let pool = Arc::new(dataset(2_000));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "Ensemble policy update per annotation, {k} members of the 2x64 MLP on cartpole, {cores} \
         cores (refit: {refits} annotations, one warm refit of every member each)"
    );
    println!(
        "{:<7} {:>6} {:>15} {:>15} {:>8} {:>14} {:>17} {:>7}",
        "algo",
        "size",
        "1 thread ms/ann",
        format!("{cores} threads ms/ann"),
        "speed-up",
        "full fit s",
        "amortised ms/ann",
        "ratio"
    );
    for (name, resample) in [
        ("BD", Resample::Bootstrap),
        (
            "MP(100)",
            Resample::Perturb {
                pool: pool.clone(),
                m: 100.0,
                draw: stagger_learner::PerturbationDraw::Poisson,
            },
        ),
    ] {
        let mut base = None;
        for &n in &sizes {
            let data = Dataset {
                items: all.items[..n].to_vec(),
            };
            let mut fitted = Ensemble::new(members(&class, k), resample.clone(), Combine::Mean, 5)
                .expect("ensemble")
                .with_threads(cores);
            let t0 = Instant::now();
            fitted.fit(&data).expect("fit");
            let full = t0.elapsed().as_secs_f64();
            // The same refits from the same fitted ensemble, on one thread and on every core.
            let mut per_thread = Vec::new();
            for threads in [1, cores] {
                let mut e = fitted.clone();
                e.set_threads(threads);
                let mut grown = data.clone();
                let t1 = Instant::now();
                for i in 0..refits {
                    grown.push(all.items[n + i].clone());
                    e.refit(&grown).expect("refit");
                }
                per_thread.push(t1.elapsed().as_secs_f64() * 1e3 / refits as f64);
            }
            let amortised = per_thread[1] + full * 1e3 / n as f64;
            let ratio = amortised / *base.get_or_insert(amortised);
            println!(
                "{name:<7} {n:>6} {:>15.1} {:>15.1} {:>8.2} {full:>14.1} {amortised:>17.1} {ratio:>7.2}",
                per_thread[0],
                per_thread[1],
                per_thread[0] / per_thread[1],
            );
        }
    }
}

/// A model that counts the time spent in `fit` and `refit` (the learner's share of a run).
struct Timed {
    inner: Box<dyn Model>,
    nanos: Arc<AtomicU64>,
}

impl Policy for Timed {
    fn act(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.inner.act(obs, rng)
    }
    fn sample(&self, obs: &[f32], rng: &mut dyn RngCore) -> Action {
        self.inner.sample(obs, rng)
    }
}

impl Model for Timed {
    fn fit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        let t = Instant::now();
        let r = self.inner.fit(data);
        self.nanos
            .fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        r
    }
    fn refit(&mut self, data: &Dataset) -> Result<FitReport, FitError> {
        let t = Instant::now();
        let r = self.inner.refit(data);
        self.nanos
            .fetch_add(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
        r
    }
    fn boxed_clone(&self) -> Box<dyn Model> {
        Box::new(Timed {
            inner: self.inner.boxed_clone(),
            nanos: self.nanos.clone(),
        })
    }
    fn to_safetensors(&self) -> Result<Vec<u8>, FitError> {
        self.inner.to_safetensors()
    }
}

fn part_two(k: usize) {
    if let Err(e) = stagger_core::bridge::python() {
        panic!("{e}");
    }
    let budget = 1000u64;
    let mut config = RunConfig::new(Algo::BootstrapDagger, "hopper-bullet", "mlp", budget, 0);
    config.ensemble.members = k;
    let (entry, class) = experiment::check(&config).expect("config");
    let model = experiment::build_model(&config, &class, &entry, None).expect("model");
    let nanos = Arc::new(AtomicU64::new(0));
    let timed = Box::new(Timed {
        inner: model,
        nanos: nanos.clone(),
    });
    let mut ann = InProcessAnnotator::new(
        registry::make_env("hopper-bullet").expect("hopper"),
        registry::make_expert("hopper-bullet").expect("expert"),
        Prices {
            offline: 1,
            interactive: 1,
        },
        budget,
    );
    let run = ann
        .open_run(&RunSpec {
            expert: "hopper-bullet".into(),
            environment: "hopper-bullet".into(),
            budget_cap: Some(budget),
            label: "bench".into(),
        })
        .expect("run");
    let mut progress = NoProgress;
    let t0 = Instant::now();
    let mut s = Session::new(SessionParts {
        annotator: &mut ann,
        run,
        make_env: Box::new(|| Ok(registry::make_env("hopper-bullet")?)),
        eval_workers: 2,
        horizon: entry.horizon,
        model: timed,
        budget,
        seed: 0,
        // One evaluation at the end only: this part times learning, not evaluation.
        eval: EvalConfig {
            every: budget,
            episodes: 2,
            seed: None,
        },
        refit: RefitConfig::default(),
        max_batch: 256,
        holdout: None,
        mixture_of_iterates: false,
        set_error: Default::default(),
        progress: &mut progress,
    });
    stagger_learner::algos::ensemble_dagger::run(&mut s, config.ensemble.interval(entry.horizon))
        .expect("run");
    let out = s.finish().expect("finish");
    let wall = t0.elapsed().as_secs_f64();
    let fit = nanos.load(Ordering::Relaxed) as f64 / 1e9;
    let episodes: std::collections::BTreeSet<u64> =
        out.data.items.iter().map(|i| i.episode).collect();
    println!(
        "BD-{k} on hopper-bullet, {} annotations in {} labelled rollouts: learner (fit + refit) \
         {fit:.1} s, wall {wall:.1} s, final return {:.1}; the paper's whole run 2508 s, a tenth \
         250.8 s: learner share {:.2} of that tenth",
        out.tally.interactive,
        episodes.len(),
        out.final_eval.mean,
        fit / 250.8
    );
}

fn main() {
    let parts = std::env::var("ENSEMBLE_BENCH_PARTS").unwrap_or_else(|_| "1,2".into());
    let k: usize = std::env::var("ENSEMBLE_BENCH_MEMBERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(25);
    if parts.contains('1') {
        part_one(k);
    }
    if parts.contains('2') {
        part_two(k);
    }
}
