//! Several algorithms, or several variants of one (Warm-Stagger with 200, 800 and 3200 offline
//! labels, WSD (1/2), (1/4), (1/8)), over several seeds on one environment: every run in its own
//! directory, then the pooled curves, the plot with 80% bootstrap bands over seeds, the summary
//! table, each variant under its own name, and the paired statistics of every variant against the
//! first (`paired.txt`, and `paired` in `summary.json`). With [`Keep::Finished`] a run whose
//! directory already holds it finished with the same configuration is read back instead of run
//! again ([`crate::kept`]), so a comparison can be completed over several sittings.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use serde::Serialize;

use stagger_learner::annotator::Annotator;
use stagger_learner::config::{Algo, RunConfig};
use stagger_learner::error::LearnerError;
use stagger_learner::experiment::{self, RunSummary};
use stagger_learner::progress::Progress;
use stagger_learner::resources::Meter;

use crate::kept::FinishedRun;
use crate::outputs::{self, files};
use crate::report::{self, BandOptions, CurvePoint, PairedRow, SummaryRow};

/// A comparison: every variant is a whole run configuration (its seed replaced), named in the
/// table, the plot and the run directories by its [`RunConfig::display_name`].
#[derive(Debug, Clone, Serialize)]
pub struct CompareConfig {
    /// The variants, in table order (one environment, distinct names).
    pub variants: Vec<RunConfig>,
    /// Seeds `first_seed .. first_seed + seeds`.
    pub seeds: u64,
    /// First seed.
    pub first_seed: u64,
}

impl CompareConfig {
    /// `algos` with the settings of `base`.
    pub fn of_algos(algos: &[Algo], base: &RunConfig, seeds: u64, first_seed: u64) -> Self {
        Self {
            variants: algos
                .iter()
                .map(|&algo| RunConfig {
                    algo,
                    ..base.clone()
                })
                .collect(),
            seeds,
            first_seed,
        }
    }

    fn check(&self) -> Result<(), LearnerError> {
        let first = match self.variants.first() {
            Some(first) if self.seeds > 0 => first,
            _ => {
                return Err(LearnerError::Config(
                    "a comparison needs at least one algorithm and one seed".into(),
                ));
            }
        };
        let mut names = std::collections::BTreeSet::new();
        for v in &self.variants {
            if v.env != first.env {
                return Err(LearnerError::Config(format!(
                    "a comparison runs on one environment: {} and {}",
                    first.env, v.env
                )));
            }
            if !names.insert(v.display_name()) {
                return Err(LearnerError::Config(format!(
                    "two variants are named {:?}: give each its own label",
                    v.display_name()
                )));
            }
            // Every configuration is checked before the first run buys anything.
            experiment::check(v)?;
        }
        Ok(())
    }
}

/// What a comparison produced.
pub struct CompareResult {
    /// Summaries of every run.
    pub runs: Vec<RunSummary>,
    /// One row per algorithm.
    pub rows: Vec<SummaryRow>,
    /// The table as printed.
    pub table: String,
    /// Every variant against the first over the seeds both ran, with 95 % intervals.
    pub paired: Vec<PairedRow>,
    /// Those as printed.
    pub paired_table: String,
    /// All curve points.
    pub curve: Vec<CurvePoint>,
    /// The plot's path.
    pub plot: PathBuf,
    /// The expert's return: the mean over the runs' reference returns (None if none was known).
    pub expert_return: Option<f64>,
    /// Runs read back from an earlier sitting instead of run now.
    pub kept: usize,
}

/// Whether a comparison keeps the runs an earlier sitting finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Keep {
    /// Run everything now, overwriting earlier runs (the `compare` command).
    Nothing,
    /// Read back every run finished with the same configuration; run the rest.
    Finished,
}

/// Makes one annotator connection per worker.
pub type AnnotatorFactory<'a> = dyn Fn() -> Result<Box<dyn Annotator>, LearnerError> + Sync + 'a;

/// Makes the progress sink of one run from its label and budget.
pub type ProgressFactory<'a> = dyn Fn(&str, u64) -> Box<dyn Progress + Send> + Sync + 'a;

/// Sees each finished run, made now or kept (the studies read bought states, fit times and
/// compute from it); called on the worker thread that ran or read it.
pub type RunObserver<'a> = dyn Fn(&FinishedRun) + Sync + 'a;

/// Runs every (algorithm, seed) pair, on `jobs` worker threads each with its own annotator from
/// `connect`, writing each run to `out/ALGO/seed-S` and the pooled results to `out`. Runs are
/// independent given their seed, so the results do not depend on `jobs`.
pub fn compare(
    config: &CompareConfig,
    connect: &AnnotatorFactory<'_>,
    jobs: usize,
    out: &Path,
    server: &str,
    progress: &ProgressFactory<'_>,
) -> Result<CompareResult, LearnerError> {
    let runner = Runner {
        connect,
        jobs,
        server,
        progress,
        keep: Keep::Nothing,
    };
    compare_observed(config, &runner, out, &|_| {})
}

/// How a comparison runs its runs.
pub struct Runner<'a> {
    /// Makes one annotator connection per worker.
    pub connect: &'a AnnotatorFactory<'a>,
    /// Runs in parallel.
    pub jobs: usize,
    /// Where the labels come from, written into every run directory.
    pub server: &'a str,
    /// Shows each run's progress.
    pub progress: &'a ProgressFactory<'a>,
    /// Whether runs finished earlier are kept.
    pub keep: Keep,
}

/// [`compare`] run by `runner`, showing every finished run to `observe`. With one job each run's
/// cost includes its peak memory.
pub fn compare_observed(
    config: &CompareConfig,
    runner: &Runner<'_>,
    out: &Path,
    observe: &RunObserver<'_>,
) -> Result<CompareResult, LearnerError> {
    let Runner {
        connect,
        jobs,
        server,
        progress,
        keep,
    } = *runner;
    config.check()?;
    outputs::create_dir(out)?;
    outputs::write_json(&out.join(files::CONFIG), config)?;
    let tasks: Vec<RunConfig> = config
        .variants
        .iter()
        .flat_map(|v| {
            (config.first_seed..config.first_seed + config.seeds)
                .map(move |seed| RunConfig { seed, ..v.clone() })
        })
        .collect();
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let kept = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<RunDone, LearnerError>>>> =
        Mutex::new((0..tasks.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, tasks.len()) {
            scope.spawn(|| {
                let mut annotator = match connect() {
                    Ok(a) => a,
                    Err(e) => {
                        failed.store(true, Ordering::SeqCst);
                        let i = next.fetch_add(1, Ordering::SeqCst);
                        if i < tasks.len() {
                            results.lock().expect("results lock")[i] = Some(Err(e));
                        }
                        return;
                    }
                };
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= tasks.len() || failed.load(Ordering::SeqCst) {
                        break;
                    }
                    let rc = &tasks[i];
                    let dir = out.join(rc.dir_name()).join(format!("seed-{}", rc.seed));
                    if keep == Keep::Finished {
                        match FinishedRun::load(&dir, rc) {
                            Ok(Some(run)) => {
                                kept.fetch_add(1, Ordering::SeqCst);
                                observe(&run);
                                results.lock().expect("results lock")[i] = Some(Ok(run.into()));
                                continue;
                            }
                            Ok(None) => {}
                            Err(e) => {
                                failed.store(true, Ordering::SeqCst);
                                results.lock().expect("results lock")[i] = Some(Err(e));
                                break;
                            }
                        }
                    }
                    let mut sink = progress(
                        &format!("{} seed {}", rc.display_name(), rc.seed),
                        rc.budget,
                    );
                    let r = run_one(
                        rc,
                        annotator.as_mut(),
                        sink.as_mut(),
                        &dir,
                        server,
                        jobs <= 1,
                        observe,
                    );
                    if r.is_err() {
                        failed.store(true, Ordering::SeqCst);
                    }
                    results.lock().expect("results lock")[i] = Some(r);
                }
            });
        }
    });
    let mut runs: Vec<RunSummary> = Vec::new();
    let mut curve = Vec::new();
    let mut expert = Vec::new();
    for r in results
        .into_inner()
        .expect("results lock")
        .into_iter()
        .flatten()
    {
        let done = r?;
        expert.extend(done.expert_return);
        curve.extend(done.curve);
        runs.push(done.summary);
    }
    if runs.len() != tasks.len() {
        return Err(LearnerError::Setup(
            "a comparison run did not finish".into(),
        ));
    }
    // Kept runs were bought at the prices of their sitting: they pool with the runs made now
    // only at the same prices.
    if let Some(other) = runs.iter().find(|r| r.prices != runs[0].prices) {
        return Err(LearnerError::Config(format!(
            "{}: its runs were bought at two sets of prices (offline {} / interactive {} and \
             offline {} / interactive {}); runs kept from an earlier sitting pool with new ones \
             only at the same prices: use another output folder, or the server the kept runs used",
            out.display(),
            runs[0].prices.offline,
            runs[0].prices.interactive,
            other.prices.offline,
            other.prices.interactive
        )));
    }
    let err = |p: &Path, e: report::ReportError| outputs::output_err(p, e);
    let csv = out.join(files::CURVE_CSV);
    report::write_curve_csv(&csv, &curve).map_err(|e| err(&csv, e))?;
    let jsonl = out.join(files::CURVE_JSONL);
    report::write_curve_jsonl(&jsonl, &curve).map_err(|e| err(&jsonl, e))?;
    let expert_return =
        (!expert.is_empty()).then(|| expert.iter().sum::<f64>() / expert.len() as f64);
    let rows = report::summarize_curves(&curve, &BandOptions::default(), expert_return)
        .map_err(|e| err(&csv, e))?;
    let table = report::summary_table(&rows);
    let paired = report::paired_rows(&curve, expert_return, BandOptions::default().seed)
        .map_err(|e| err(&csv, e))?;
    let paired_table = report::paired_table(&paired);
    let plot = out.join(files::PLOT);
    let first = &config.variants[0];
    let title = format!(
        "{} on {}, {} seed(s), budget {}",
        config
            .variants
            .iter()
            .map(RunConfig::display_name)
            .collect::<Vec<_>>()
            .join(" / "),
        first.env,
        config.seeds,
        first.budget
    );
    report::plot_curves(&plot, &title, &curve, expert_return).map_err(|e| err(&plot, e))?;
    #[derive(Serialize)]
    struct Summary<'a> {
        rows: &'a [SummaryRow],
        paired: &'a [PairedRow],
        runs: &'a [RunSummary],
        expert_return: Option<f64>,
    }
    outputs::write_json(
        &out.join(files::SUMMARY),
        &Summary {
            rows: &rows,
            paired: &paired,
            runs: &runs,
            expert_return,
        },
    )?;
    outputs::write_text(&out.join(files::TABLE), &table)?;
    if !paired.is_empty() {
        outputs::write_text(&out.join(files::PAIRED), &paired_table)?;
    }
    Ok(CompareResult {
        runs,
        rows,
        table,
        paired,
        paired_table,
        curve,
        plot,
        expert_return,
        kept: kept.into_inner(),
    })
}

struct RunDone {
    summary: RunSummary,
    curve: Vec<CurvePoint>,
    expert_return: Option<f64>,
}

impl From<FinishedRun> for RunDone {
    fn from(run: FinishedRun) -> Self {
        Self {
            expert_return: run.summary.expert_return,
            summary: run.summary,
            curve: run.curve,
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn run_one(
    rc: &RunConfig,
    annotator: &mut dyn Annotator,
    progress: &mut dyn Progress,
    dir: &Path,
    server: &str,
    peak: bool,
    observe: &RunObserver<'_>,
) -> Result<RunDone, LearnerError> {
    let meter = Meter::start(peak);
    let result = experiment::execute(rc, annotator, progress)?;
    let cost = meter.finish();
    FinishedRun::write_compute(dir, &result, &cost)?;
    outputs::write_run(dir, &result, server)?;
    result.check_usage()?;
    let run = FinishedRun::fresh(result, cost);
    observe(&run);
    Ok(run.into())
}

#[cfg(test)]
mod tests {
    use stagger_core::registry;

    use super::*;
    use stagger_learner::annotator::Prices;
    use stagger_learner::in_process::InProcessAnnotator;
    use stagger_learner::progress::NoProgress;

    fn toy() -> Result<Box<dyn Annotator>, LearnerError> {
        Ok(Box::new(InProcessAnnotator::new(
            registry::make_env("hybrid-toy").unwrap(),
            registry::make_expert("hybrid-toy").unwrap(),
            Prices {
                offline: 1,
                interactive: 2,
            },
            1_000_000,
        )))
    }

    fn run_kept(
        config: &CompareConfig,
        out: &Path,
        seen: &Mutex<Vec<(u64, bool)>>,
    ) -> CompareResult {
        let progress = |_: &str, _: u64| -> Box<dyn Progress + Send> { Box::new(NoProgress) };
        let runner = Runner {
            connect: &toy,
            jobs: 2,
            server: "in-process",
            progress: &progress,
            keep: Keep::Finished,
        };
        compare_observed(config, &runner, out, &|r| {
            assert_eq!(r.kept, r.model.is_none());
            assert_eq!(r.purchases.len() as u64, r.summary.tally.annotations());
            seen.lock().unwrap().push((r.config.seed, r.kept));
        })
        .unwrap()
    }

    #[test]
    fn a_comparison_run_again_keeps_its_finished_runs_and_runs_what_is_missing() {
        let dir = tempfile::tempdir().unwrap();
        let mut base = RunConfig::new(Algo::Stagger, "hybrid-toy", "tabular", 200, 0);
        base.eval.every = 100;
        base.eval.episodes = 3;
        let mut config = CompareConfig::of_algos(&[Algo::BcSampled, Algo::Stagger], &base, 2, 0);
        let seen = Mutex::new(Vec::new());
        let first = run_kept(&config, dir.path(), &seen);
        assert_eq!(first.kept, 0);
        // Again: every run is read back, with the same curves, table and statistics.
        let again = run_kept(&config, dir.path(), &seen);
        assert_eq!(again.kept, 4);
        assert_eq!(again.curve, first.curve);
        assert_eq!(again.table, first.table);
        assert_eq!(again.paired, first.paired);
        // With a third seed only its two runs are made now.
        config.seeds = 3;
        let more = run_kept(&config, dir.path(), &seen);
        assert_eq!(more.kept, 4);
        assert_eq!(more.runs.len(), 6);
        let mut seen = seen.into_inner().unwrap();
        seen.sort();
        let fresh: Vec<u64> = seen.iter().filter(|s| !s.1).map(|s| s.0).collect();
        assert_eq!(fresh, vec![0, 0, 1, 1, 2, 2]);
        // Another configuration in the same folder is run again, not kept.
        config.variants[1].eval.episodes = 4;
        let other = run_kept(&config, dir.path(), &Mutex::new(Vec::new()));
        assert_eq!(other.kept, 3, "only bc-sampled's three runs are unchanged");
        // A finished run's files that cannot be read are an error, not a silent rerun.
        std::fs::write(dir.path().join("bc-sampled/seed-0/compute.json"), "{").unwrap();
        let progress = |_: &str, _: u64| -> Box<dyn Progress + Send> { Box::new(NoProgress) };
        let runner = Runner {
            connect: &toy,
            jobs: 1,
            server: "in-process",
            progress: &progress,
            keep: Keep::Finished,
        };
        let e = compare_observed(&config, &runner, dir.path(), &|_| {})
            .err()
            .expect("an unreadable kept run is an error");
        assert!(e.to_string().contains("compute.json"), "{e}");
    }

    fn run(jobs: usize, out: &Path) -> CompareResult {
        let mut base = RunConfig::new(Algo::Stagger, "hybrid-toy", "tabular", 300, 0);
        base.eval.every = 100;
        base.eval.episodes = 3;
        let config = CompareConfig::of_algos(&[Algo::BcSampled, Algo::WarmStagger], &base, 2, 3);
        let progress = |_: &str, _: u64| -> Box<dyn Progress + Send> { Box::new(NoProgress) };
        compare(&config, &toy, jobs, out, "in-process", &progress).unwrap()
    }

    #[test]
    fn writes_every_run_and_the_pooled_files_independently_of_the_worker_count() {
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let one = run(1, a.path());
        let two = run(2, b.path());
        assert_eq!(one.curve, two.curve);
        assert_eq!(one.rows, two.rows);
        assert_eq!(one.rows.len(), 2);
        assert_eq!(one.runs.len(), 4);
        assert!(one.table.contains("bc-sampled") && one.table.contains("warm-stagger"));
        // Warm-Stagger against bc-sampled, paired over the two seeds, whatever the worker count.
        assert_eq!(one.paired, two.paired);
        assert_eq!(one.paired.len(), 1);
        let p = &one.paired[0];
        assert_eq!(
            (p.algo.as_str(), p.reference.as_str()),
            ("warm-stagger", "bc-sampled")
        );
        assert_eq!(p.auc.pairs, 2);
        assert!(
            p.auc.lo <= p.auc.mean && p.auc.mean <= p.auc.hi,
            "{:?}",
            p.auc
        );
        assert_eq!(
            std::fs::read_to_string(a.path().join("paired.txt")).unwrap(),
            one.paired_table
        );
        for f in [
            "config.json",
            "curve.csv",
            "curve.jsonl",
            "summary.json",
            "plot.png",
            files::TABLE,
        ] {
            assert!(a.path().join(f).is_file(), "{f}");
        }
        for d in [
            "bc-sampled/seed-3",
            "bc-sampled/seed-4",
            "warm-stagger/seed-3",
            "warm-stagger/seed-4",
        ] {
            assert!(a.path().join(d).join("model.safetensors").is_file(), "{d}");
        }
        // bc-sampled spends all 300; warm-stagger (1/4 of the annotations offline at C = 2):
        // 300 / 7 = 42 offline + 129 queries at 2 = 300.
        assert!(one.runs.iter().all(|r| r.usage_matches), "{:?}", one.runs);
        let costs: Vec<u64> = one.runs.iter().map(|r| r.cost).collect();
        assert_eq!(costs, vec![300, 300, 300, 300]);
    }

    #[test]
    fn variants_of_one_algorithm_run_side_by_side_under_their_names() {
        let dir = tempfile::tempdir().unwrap();
        let mut base = RunConfig::new(Algo::WarmStagger, "hybrid-toy", "tabular", 300, 0);
        base.eval.every = 100;
        base.eval.episodes = 2;
        let variant = |k: u32| {
            let mut c = base.clone();
            c.warm_start = stagger_learner::config::WarmStart::Fraction { k };
            c.label = Some(format!("wsd-1/{k}"));
            c
        };
        let config = CompareConfig {
            variants: vec![variant(2), variant(8)],
            seeds: 1,
            first_seed: 0,
        };
        let progress = |_: &str, _: u64| -> Box<dyn Progress + Send> { Box::new(NoProgress) };
        let r = compare(&config, &toy, 1, dir.path(), "in-process", &progress).unwrap();
        assert!(
            r.table.contains("wsd-1/2") && r.table.contains("wsd-1/8"),
            "{}",
            r.table
        );
        assert_eq!(r.rows.len(), 2);
        // 1/2: 300 / (1 + 2) = 100 offline; 1/8: 300 / (1 + 7 * 2) = 20 offline.
        let offline: Vec<u64> = r.runs.iter().map(|s| s.tally.offline).collect();
        assert_eq!(offline, vec![100, 20]);
        assert!(dir.path().join("wsd-1-2/seed-0/summary.json").is_file());
        let mut same = config.clone();
        same.variants[1].label = Some("wsd-1/2".into());
        let e = compare(&same, &toy, 1, dir.path(), "in-process", &progress)
            .err()
            .unwrap();
        assert!(e.to_string().contains("wsd-1/2"), "{e}");
    }
}
