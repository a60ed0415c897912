//! The reproduction studies behind `docs/results.md`, each rerun from a seed by
//! `stagger-learner experiments` over the real annotation server:
//!
//! - [`xor`]: study 1, BC's `T^2 epsilon` against DAgger's `T epsilon` on the XOR buttons, with a
//!   learner whose error rate is set.
//! - [`toy`]: study 2, the hybrid toy MDP at `C = 2` (BC, DAgger, Stagger, Warm-Stagger with 200,
//!   800, 3200 offline labels), with the coverage of `E` and `E'`, at more than one size.
//! - [`classic`]: study 3, the four classic-control tasks with the real experts, realizable and not.
//! - [`bullet`]: study 4, the papers' PyBullet tasks with the papers' settings, and study 6, what
//!   each of those runs cost the machine, beside the Bootstrap-DAgger paper's table.
//! - [`embedding`]: study 5, a 2-D t-SNE embedding of the states each algorithm bought.
//! - [`refits`]: study 7, warm refits against from-scratch refits after every label (the papers'
//!   procedure), with what each costs.
//! - [`warm`]: study 8, Warm-Stagger's offline share (1/8, 1/4, 1/2) against the price ratio `C`
//!   (1, 2, 4) beside BC and Stagger.
//! - [`reach`]: the table every study ends with: the annotations and the cost at which each
//!   algorithm first reaches 95 % of the expert's return.
//! - [`task`]: one task's comparison with its figures and tables, and the papers' claims judged
//!   on paired seeds (studies 3 and 4).
//! - [`baselines`]: the papers' baselines (BC, DAgger, Bootstrap-DAgger, MFTPL-P as their code
//!   runs them) and the named variants beside them.
//! - [`figure`]: line and scatter plots the curve plot does not cover.
//!
//! Every study has two scales: [`Scale::Full`], the report's runs, and [`Scale::Ci`], a reduced
//! version (few seeds, small budgets) whose claims the test suite checks. A study's claims are
//! measured, never assumed: each [`Claim`] says what was checked, with the figures, and whether it
//! held; a claim that does not hold is reported as such.

pub mod baselines;
pub mod bullet;
pub mod classic;
pub mod embedding;
pub mod figure;
pub mod reach;
pub mod refits;
pub mod task;
pub mod toy;
pub mod warm;
pub mod xor;

use std::path::Path;

use serde::Serialize;

use stagger_learner::annotator::Prices;
use stagger_learner::error::LearnerError;
use stagger_learner::progress::{NoProgress, Progress};

use crate::compare::{
    AnnotatorFactory, CompareResult, Keep, RunObserver, Runner, compare_observed,
};
use crate::outputs;

/// The studies, in report order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Study {
    /// Study 1: XOR buttons, excess loss against the horizon.
    Xor,
    /// Study 2: the hybrid toy MDP at C = 2.
    Toy,
    /// Study 3: classic control with the real experts.
    Classic,
    /// Studies 4 and 6: the PyBullet tasks, and their compute.
    Bullet,
    /// Study 5: where the bought states lie (t-SNE of a PyBullet task's states).
    Embedding,
    /// Study 7: warm refits against from-scratch refits after every label.
    Refits,
    /// Study 8: Warm-Stagger's offline share against the price ratio C.
    Warm,
}

impl Study {
    /// Every study, in report order.
    pub const ALL: [Study; 7] = [
        Study::Xor,
        Study::Toy,
        Study::Classic,
        Study::Bullet,
        Study::Embedding,
        Study::Refits,
        Study::Warm,
    ];

    /// The study's folder name.
    pub fn name(self) -> &'static str {
        match self {
            Study::Xor => "xor",
            Study::Toy => "toy",
            Study::Classic => "classic",
            Study::Bullet => "bullet",
            Study::Embedding => "embedding",
            Study::Refits => "refits",
            Study::Warm => "warm",
        }
    }
}

/// How big a study's runs are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scale {
    /// The reduced version the test suite runs (seconds to a minute per study).
    Ci,
    /// The report's runs.
    Full,
}

/// Makes the connection factory of an account that buys at the given prices (a study that sweeps
/// the price ratio `C`), or says why the server cannot give one.
pub type Accounts<'a> =
    dyn Fn(Prices) -> Result<Box<AnnotatorFactory<'static>>, LearnerError> + Sync + 'a;

/// Where a study gets its labels and how it runs them.
#[derive(Clone)]
pub struct Lab<'a> {
    /// Makes one annotator connection (each worker thread gets its own), of the account at the
    /// studies' prices (offline 1, interactive 2).
    pub connect: &'a AnnotatorFactory<'a>,
    /// Accounts at other prices, when the server can make them (the embedded server can; a remote
    /// one without its admin key cannot: `None`).
    pub accounts: Option<&'a Accounts<'a>>,
    /// Runs in parallel.
    pub jobs: usize,
    /// The server's description, written into every run directory.
    pub server: String,
    /// First seed of every study's runs (seeds `seed .. seed + n`).
    pub seed: u64,
    /// Scale of the runs.
    pub scale: Scale,
    /// Keep only these tasks (classic control and PyBullet studies; default all of the scale's).
    pub tasks: Option<Vec<String>>,
    /// Seeds per variant instead of the scale's (what the machine allows).
    pub seeds: Option<u64>,
    /// Shows each run's progress (default: nothing).
    pub progress: &'a (dyn Fn(&str, u64) -> Box<dyn Progress + Send> + Sync),
    /// Whether runs an earlier sitting finished with the same configuration are kept (the
    /// default of `experiments`; `--fresh` runs everything again).
    pub keep: Keep,
}

/// A quiet progress factory for [`Lab::progress`].
pub fn quiet(_: &str, _: u64) -> Box<dyn Progress + Send> {
    Box::new(NoProgress)
}

impl Lab<'_> {
    /// Runs one comparison into `out`, showing every finished run to `observe`, keeping runs
    /// finished earlier as [`Lab::keep`] says.
    pub fn compare(
        &self,
        config: &crate::compare::CompareConfig,
        out: &Path,
        observe: &RunObserver<'_>,
    ) -> Result<CompareResult, LearnerError> {
        self.compare_keeping(config, out, self.keep, observe)
    }

    /// [`Lab::compare`] that runs every run now: for a study whose observer needs the trained
    /// policies, which a kept run does not hold in memory.
    pub fn compare_fresh(
        &self,
        config: &crate::compare::CompareConfig,
        out: &Path,
        observe: &RunObserver<'_>,
    ) -> Result<CompareResult, LearnerError> {
        self.compare_keeping(config, out, Keep::Nothing, observe)
    }

    /// Runs `f` with this lab buying from a new account at `prices` (its runs are labelled with
    /// them in their `config.json`).
    pub fn at_prices<T>(
        &self,
        prices: Prices,
        f: impl FnOnce(&Lab<'_>) -> Result<T, LearnerError>,
    ) -> Result<T, LearnerError> {
        let accounts = self.accounts.ok_or_else(|| {
            LearnerError::Config(format!(
                "this study buys at offline {} / interactive {} credits as well: it needs a server \
                 that can open an account at those prices (the embedded one; run without \
                 --server)",
                prices.offline, prices.interactive
            ))
        })?;
        let connect = accounts(prices)?;
        let lab = Lab {
            connect: connect.as_ref(),
            server: format!(
                "{} (account at offline {} / interactive {})",
                self.server, prices.offline, prices.interactive
            ),
            ..self.clone()
        };
        f(&lab)
    }

    fn compare_keeping(
        &self,
        config: &crate::compare::CompareConfig,
        out: &Path,
        keep: Keep,
        observe: &RunObserver<'_>,
    ) -> Result<CompareResult, LearnerError> {
        let runner = Runner {
            connect: self.connect,
            jobs: self.jobs,
            server: &self.server,
            progress: self.progress,
            keep,
        };
        compare_observed(config, &runner, out, observe)
    }
}

/// One claim of a paper as a study measured it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Claim {
    /// Short name (the tests look claims up by it).
    pub id: String,
    /// What was checked.
    pub statement: String,
    /// Whether the measured figures support it.
    pub holds: bool,
    /// The figures behind the verdict.
    pub figures: String,
}

impl Claim {
    /// A claim with its verdict.
    pub fn new(id: &str, statement: impl Into<String>, holds: bool, figures: String) -> Self {
        Self {
            id: id.to_owned(),
            statement: statement.into(),
            holds,
            figures,
        }
    }
}

/// What a study produced: its claims, its tables (Markdown) and the files it wrote.
#[derive(Debug, Clone, Serialize)]
pub struct StudyReport {
    /// The study.
    pub study: Study,
    /// Its scale.
    pub scale: Scale,
    /// The claims it checked.
    pub claims: Vec<Claim>,
    /// Markdown tables, each with a title.
    pub tables: Vec<(String, String)>,
    /// Figures, relative to the study's folder.
    pub figures: Vec<String>,
    /// Notes on the settings (what was run, and what differs from the papers).
    pub notes: Vec<String>,
}

impl StudyReport {
    fn new(study: Study, scale: Scale) -> Self {
        Self {
            study,
            scale,
            claims: Vec::new(),
            tables: Vec::new(),
            figures: Vec::new(),
            notes: Vec::new(),
        }
    }

    /// The claim named `id`.
    pub fn claim(&self, id: &str) -> Option<&Claim> {
        self.claims.iter().find(|c| c.id == id)
    }

    /// The report as Markdown: settings, claims with verdicts, tables, figures.
    pub fn markdown(&self) -> String {
        let mut md = format!(
            "# Study: {} ({:?} scale)\n\n",
            self.study.name(),
            self.scale
        );
        for n in &self.notes {
            md.push_str(&format!("- {n}\n"));
        }
        md.push_str("\n## Claims\n\n| claim | holds | figures |\n|---|---|---|\n");
        for c in &self.claims {
            md.push_str(&format!(
                "| {} | {} | {} |\n",
                c.statement,
                if c.holds { "yes" } else { "**no**" },
                c.figures
            ));
        }
        for (title, table) in &self.tables {
            md.push_str(&format!("\n## {title}\n\n{table}\n"));
        }
        for f in &self.figures {
            md.push_str(&format!("\n![{f}]({f})\n"));
        }
        md
    }
}

/// Runs `study` into `out/<study>/`: its runs, data, figures, `report.md` and `report.json`.
pub fn run_study(study: Study, lab: &Lab<'_>, out: &Path) -> Result<StudyReport, LearnerError> {
    let dir = out.join(study.name());
    outputs::create_dir(&dir)?;
    let report = match study {
        Study::Xor => xor::run(lab, &dir)?,
        Study::Toy => toy::run(lab, &dir)?,
        Study::Classic => classic::run(lab, &dir)?,
        Study::Bullet => bullet::run(lab, &dir)?,
        Study::Embedding => embedding::run(lab, &dir)?,
        Study::Refits => refits::run(lab, &dir)?,
        Study::Warm => warm::run(lab, &dir)?,
    };
    outputs::write_json(&dir.join("report.json"), &report)?;
    write_text(&dir.join("report.md"), &report.markdown())?;
    Ok(report)
}

/// The environments a study needs the server to serve besides its built-in ones (the toy's other
/// sizes).
pub fn extra_environments(study: Study, scale: Scale) -> Vec<String> {
    match study {
        Study::Toy => toy::sizes(scale)
            .into_iter()
            .map(|s| s.env)
            .filter(|e| e.starts_with(stagger_core::registry::TOY_PREFIX))
            .collect(),
        _ => Vec::new(),
    }
}

pub(crate) use crate::outputs::{output_err, write_text};

/// A Markdown table from a header and rows.
pub(crate) fn md_table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = format!(
        "| {} |\n|{}\n",
        header.join(" | "),
        "---|".repeat(header.len())
    );
    for r in rows {
        s.push_str(&format!("| {} |\n", r.join(" | ")));
    }
    s
}
