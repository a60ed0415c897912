//! The reproduction studies of `stagger-learner experiments` at their reduced scale
//! ([`Scale::Ci`]: few seeds, small budgets), over a real server on loopback (real ledger, real
//! experts, the PyBullet task through the environment bridge), checking the direction of the
//! papers' claims that the full runs support, and that every other claim is measured and reported.
//!
//! The assertions are on the claims' verdicts, each computed from measured runs; a verdict that
//! changes (a learner that no longer recovers, a study that no longer buys what it should) fails
//! here. Every run is seeded, so the same code gives the same verdicts.

use std::path::Path;

use stagger_lab::compare::Keep;
use stagger_lab::studies::{self, Lab, Scale, Study, StudyReport};
use stagger_learner::annotator::Prices;
use stagger_learner::{Annotator, GrpcAnnotator, GrpcConfig, LearnerError};

use crate::harness::TestServer;

/// Runs `list` at the reduced scale into `out`, against a fresh server at offline 1 and
/// interactive 2 credits per state.
async fn run_studies(list: Vec<Study>, out: &Path) -> Vec<StudyReport> {
    sittings(list, out, 1).await.remove(0).reports
}

/// One running of the studies, as `experiments` runs them (keeping finished runs), and the
/// credits the account had spent after it.
struct Sitting {
    reports: Vec<StudyReport>,
    spent: u64,
}

/// Runs `list` `n` times into the same `out` against one server, as `experiments` run again.
async fn sittings(list: Vec<Study>, out: &Path, n: usize) -> Vec<Sitting> {
    let extra: Vec<String> = list
        .iter()
        .flat_map(|&s| studies::extra_environments(s, Scale::Ci))
        .collect();
    let ts = TestServer::start_with(|c| {
        c.prices.offline = 1;
        c.prices.interactive = 2;
        c.environments = extra;
        // The papers' non-realizable runs label with the experts' sampled twins.
        c.declared_experts = stagger_learner::embedded::sampled_twins();
    })
    .await;
    let budget = 1 << 40;
    let (_, key) = ts.account("lab", budget).await;
    let url = ts.server().grpc_url();
    let http = crate::harness::Http::new(&ts);
    // Accounts at the other prices a study may sweep (offline 1, interactive 1, 2 and 4).
    let mut priced = std::collections::BTreeMap::new();
    for interactive in [1u64, 2, 4] {
        let r = ts
            .admin()
            .await
            .create_account(stagger_proto::v1::CreateAccountRequest {
                name: format!("lab-c{interactive}"),
                budget,
                offline_price: Some(1),
                interactive_price: Some(interactive),
            })
            .await
            .expect("priced account")
            .into_inner();
        priced.insert((1u64, interactive), r.api_key);
    }
    let mut done = Vec::new();
    for _ in 0..n {
        let priced = priced.clone();
        let (url, run_key, out, list) = (url.clone(), key.clone(), out.to_path_buf(), list.clone());
        let reports = tokio::task::spawn_blocking(move || {
            let connect = || -> Result<Box<dyn Annotator>, LearnerError> {
                Ok(Box::new(GrpcAnnotator::connect(GrpcConfig::new(
                    url.clone(),
                    run_key.clone(),
                ))?))
            };
            let accounts = |p: Prices| -> Result<
                Box<stagger_lab::compare::AnnotatorFactory<'static>>,
                LearnerError,
            > {
                let key = priced
                    .get(&(p.offline, p.interactive))
                    .cloned()
                    .ok_or_else(|| LearnerError::Config(format!("no account at {p:?}")))?;
                let url = url.clone();
                Ok(Box::new(
                    move || -> Result<Box<dyn Annotator>, LearnerError> {
                        Ok(Box::new(GrpcAnnotator::connect(GrpcConfig::new(
                            url.clone(),
                            key.clone(),
                        ))?))
                    },
                ))
            };
            let lab = Lab {
                connect: &connect,
                accounts: Some(&accounts),
                jobs: 2,
                server: "test server".into(),
                seed: 0,
                scale: Scale::Ci,
                tasks: None,
                seeds: None,
                progress: &studies::quiet,
                keep: Keep::Finished,
            };
            list.iter()
                .map(|&s| studies::run_study(s, &lab, &out).expect("study runs"))
                .collect()
        })
        .await
        .expect("studies thread");
        let usage = http.ok_get("/v1/usage", &key).await;
        let remaining = usage["remaining"].as_u64().expect("remaining credits");
        done.push(Sitting {
            reports,
            spent: budget - remaining,
        });
    }
    done
}

fn holds(report: &StudyReport, id: &str) -> bool {
    let c = report
        .claim(id)
        .unwrap_or_else(|| panic!("claim {id} measured: {:?}", report.claims));
    assert!(!c.figures.contains("NaN"), "{id}: {}", c.figures);
    c.holds
}

fn assert_files(dir: &Path, report: &StudyReport) {
    let study = dir.join(report.study.name());
    for f in ["report.md", "report.json"] {
        assert!(study.join(f).is_file(), "{f}");
    }
    assert!(!report.figures.is_empty());
    for f in &report.figures {
        let len = std::fs::metadata(study.join(f)).expect(f).len();
        assert!(len > 1000, "{f} is {len} bytes");
    }
    let md = std::fs::read_to_string(study.join("report.md")).unwrap();
    for c in &report.claims {
        assert!(md.contains(&c.statement), "{}", c.statement);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn xor_bc_compounds_quadratically_and_dagger_recovers_linearly_when_the_expert_can() {
    let dir = tempfile::tempdir().unwrap();
    let r = run_studies(vec![Study::Xor], dir.path()).await.remove(0);
    assert_files(dir.path(), &r);
    for id in [
        "feedback-bc-quadratic",
        "feedback-dagger-linear",
        "feedback-stagger-linear",
        "feedback-forward-linear",
        "feedback-smile-linear",
        "feedback-gap",
        "plain-bc-quadratic",
        "plain-dagger-quadratic",
        "plain-stagger-quadratic",
        "plain-forward-quadratic",
        "disagreement-linear",
        "plain-bc-closed-form",
    ] {
        assert!(holds(&r, id), "{id}: {:?}", r.claim(id));
    }
    // SMILe's mixture of early iterates errs by itself besides epsilon, which flattens its slope
    // on the plain task (1.58 at this scale): measured and reported either way.
    holds(&r, "plain-smile-quadratic");
    let csv = std::fs::read_to_string(dir.path().join("xor/excess.csv")).unwrap();
    // Two tasks, five learners (bc, dagger, stagger, forward, smile), four horizons.
    assert_eq!(csv.lines().count(), 1 + 2 * 5 * 4, "{csv}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refits_compare_warm_and_from_scratch_refits_on_paired_seeds_with_their_cost() {
    let dir = tempfile::tempdir().unwrap();
    let r = run_studies(vec![Study::Refits], dir.path()).await.remove(0);
    assert_files(dir.path(), &r);
    for algo in ["stagger", "dagger"] {
        let id = format!("cartpole-{algo}-warm-as-scratch");
        holds(&r, &id);
        let c = r.claim(&id).unwrap();
        assert!(c.figures.contains("over 2 seeds"), "{c:?}");
    }
    // From scratch after every label: one full fit per label, each at least the 500 steps of
    // the learner's schedule; the warm runs fit from scratch only when the aggregate doubled.
    let compute = |run: &str| -> serde_json::Value {
        let path = dir
            .path()
            .join("refits/cartpole")
            .join(run)
            .join("compute.json");
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    };
    let scratch = compute("stagger-scratch/seed-0");
    let fits = scratch["fits"].as_array().unwrap();
    assert_eq!(fits.len(), 100, "200 credits at 2 per label");
    assert!(
        fits.iter()
            .all(|f| f["from_scratch"] == true && f["steps"].as_u64().unwrap() >= 500)
    );
    let warm = compute("stagger/seed-0");
    let warm_fits = warm["fits"].as_array().unwrap();
    let full = warm_fits
        .iter()
        .filter(|f| f["from_scratch"] == true)
        .count();
    assert!((1..=8).contains(&full), "doubling: {full}");
    let steps = |fits: &[serde_json::Value]| -> u64 {
        fits.iter().map(|f| f["steps"].as_u64().unwrap()).sum()
    };
    assert!(
        steps(warm_fits) * 4 < steps(fits),
        "warm refits are bounded work"
    );
    assert!(
        r.tables
            .iter()
            .any(|(t, _)| t.contains("what the refits cost"))
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn warm_sweeps_the_price_ratio_from_accounts_at_those_prices() {
    let dir = tempfile::tempdir().unwrap();
    let r = run_studies(vec![Study::Warm], dir.path()).await.remove(0);
    assert_files(dir.path(), &r);
    // Each C is bought from an account at offline 1 / interactive C, with C / 2 times the credits;
    // WSD (1/4) buys floor(B / (1 + 3 C)) offline states first.
    for (c, budget) in [(1u64, 150u64), (4, 600)] {
        let run = dir
            .path()
            .join(format!("warm/cartpole-c{c}/wsd-1-4/seed-0"));
        let s = summary(&run);
        assert_eq!(s["prices"]["offline"], 1);
        assert_eq!(s["prices"]["interactive"], c);
        let offline = budget / (1 + 3 * c);
        assert_eq!(s["tally"]["offline"], offline);
        // The rest in queries at C each, as many as the credits pay for.
        assert_eq!(s["tally"]["interactive"], (budget - offline) / c);
        assert_eq!(s["usage_matches"], true);
        let id = format!("cartpole-c{c}-wsd-1/4-cost-efficient");
        holds(&r, &id);
        assert!(r.claim(&id).unwrap().figures.contains("over 2 seeds"));
    }
    assert!(r.tables[0].0.contains("more cost-efficient"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn toy_warm_stagger_ends_above_bc_and_stagger_at_three_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let r = run_studies(vec![Study::Toy], dir.path()).await.remove(0);
    assert_files(dir.path(), &r);
    for size in [1, 2] {
        assert!(holds(&r, &format!("size{size}-warm-beats-bc-and-stagger")));
        // Measured and reported either way (at this reduced budget it does not reach 95 %).
        holds(&r, &format!("size{size}-warm-reaches-expert"));
        for which in ["E", "Eprime"] {
            assert!(
                r.figures
                    .contains(&format!("size-{size}-coverage-{which}.png")),
                "{:?}",
                r.figures
            );
        }
    }
    // Every run's spending was checked against the server's ledger by the comparison.
    let pooled = std::fs::read_to_string(dir.path().join("toy/size-1/summary.json")).unwrap();
    assert!(!pooled.contains("\"usage_matches\":false"));
    // The paper's protocol (size 3) buys at C = 1 from an account at those prices: Stagger's
    // 800 credits are 800 queries.
    holds(&r, "size3-warm-beats-bc-and-stagger");
    let stagger = summary(&dir.path().join("toy/size-3/stagger/seed-0"));
    assert_eq!(stagger["prices"]["interactive"], 1);
    assert_eq!(stagger["tally"]["interactive"], 800);
}

/// The bought states of one run, from its `dataset.jsonl`.
fn bought(run: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run.join("dataset.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn summary(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn classic_runs_the_papers_baselines_and_judges_claims_on_paired_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let mut sat = sittings(vec![Study::Classic], dir.path(), 2).await;
    let again = sat.pop().unwrap();
    let first = sat.pop().unwrap();
    let r = &first.reports[0];
    assert_files(dir.path(), r);
    // Run again over the same folder, the study keeps every finished run: nothing is bought,
    // and the verdicts, figures and tables are the first sitting's.
    assert!(first.spent > 0);
    assert_eq!(
        again.spent, first.spent,
        "the second sitting bought nothing"
    );
    let r2 = &again.reports[0];
    assert_eq!(r2.claims, r.claims);
    assert_eq!(r2.tables, r.tables);
    assert!(
        r2.notes
            .iter()
            .any(|n| n.contains("were kept from an earlier sitting")),
        "{:?}",
        r2.notes
    );
    assert!(!r.notes.iter().any(|n| n.contains("kept")), "{:?}", r.notes);
    let classic = dir.path().join("classic");
    // The papers' BC: one state per expert trajectory, all offline.
    let bc = bought(&classic.join("cartpole-realizable/bc/seed-0"));
    assert_eq!(bc.len(), 400, "400 credits at 1 per offline state");
    let episodes: std::collections::HashSet<u64> =
        bc.iter().map(|b| b["episode"].as_u64().unwrap()).collect();
    assert_eq!(episodes.len(), bc.len(), "one state per trajectory");
    assert!(bc.iter().all(|b| b["kind"] == "offline"));
    // The papers' DAgger: cold (nothing offline), and every 20th step of a rollout.
    let dagger = bought(&classic.join("cartpole-realizable/dagger/seed-0"));
    assert!(!dagger.is_empty());
    assert!(
        dagger.iter().all(|b| b["kind"] == "interactive"),
        "cold start"
    );
    let mut by_episode: std::collections::BTreeMap<u64, Vec<u64>> = Default::default();
    for b in &dagger {
        by_episode
            .entry(b["episode"].as_u64().unwrap())
            .or_default()
            .push(b["t"].as_u64().unwrap());
    }
    assert!(
        by_episode
            .values()
            .all(|ts| ts.windows(2).all(|w| w[1] - w[0] == 20))
    );
    assert!(
        by_episode.values().any(|ts| ts.len() > 1),
        "long rollouts get several labels"
    );
    // MFTPL-P's pool: an earlier DAgger run's labels, not charged to the run.
    let mp = summary(&classic.join("cartpole-narrow/mp-5/seed-0"));
    assert_eq!(mp["free_pool"]["charged"], false);
    let pool_states = mp["free_pool"]["states"].as_u64().unwrap();
    let pool_run = bought(&classic.join("cartpole-pool/dagger/seed-1000"));
    assert_eq!(pool_states, pool_run.len() as u64);
    assert_eq!(mp["tally"]["offline"], 0);
    assert_eq!(mp["usage_matches"], true);
    // Its perturbation sets have the papers' fixed size: the run's labels (2 credits each) / 15.
    let resolved: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(classic.join("cartpole-narrow/mp-5/seed-0/config.json")).unwrap(),
    )
    .unwrap();
    let run = &resolved["run"];
    assert_eq!(run["ensemble"]["perturbation_draw"], "fixed");
    let labels = run["budget"].as_f64().unwrap() / 2.0;
    assert_eq!(
        run["ensemble"]["perturbation"].as_f64().unwrap(),
        (labels / 15.0).round()
    );
    // Every claim is a paired interval over the two seeds.
    for id in [
        "cartpole-stagger-half-of-bc",
        "cartpole-warm-cost-efficient",
        "cartpole-bd-1-beats-dagger-bc",
        "cartpole-bd-5-beats-dagger-bc",
        "cartpole-mp-5-beats-dagger-bc",
    ] {
        holds(r, id);
        let c = r.claim(id).unwrap();
        assert!(c.figures.contains("over 2 seeds"), "{c:?}");
    }
    let half = r.claim("cartpole-stagger-half-of-bc").unwrap();
    assert!(
        half.figures.contains("reached by stagger in 2 of 2 seeds"),
        "{half:?}"
    );
    assert!(
        r.tables
            .iter()
            .any(|(t, _)| t.contains("first reaching 95 %"))
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hopper_stagger_matches_bc_early_and_its_queries_lie_off_the_expert() {
    let dir = tempfile::tempdir().unwrap();
    let mut r = run_studies(vec![Study::Bullet, Study::Embedding], dir.path()).await;
    let (bullet, embedding) = (r.remove(0), r.remove(0));
    assert_files(dir.path(), &bullet);
    assert_files(dir.path(), &embedding);
    // One seed at this scale: no paired interval, so no claim can hold; the figures say so.
    assert!(!holds(&bullet, "hopper-bullet-stagger-half-of-bc"));
    let half = bullet.claim("hopper-bullet-stagger-half-of-bc").unwrap();
    assert!(half.figures.contains("of 1 seeds"), "{half:?}");
    // Measured and reported, no assertion on the verdict: the full Hopper run does not support
    // the ensembles' claim (docs/results.md, study 4), and Warm-Stagger's needs more budget.
    holds(&bullet, "hopper-bullet-bd-3-beats-dagger-bc");
    holds(&bullet, "hopper-bullet-warm-cost-efficient");
    assert!(holds(&embedding, "stagger-queries-off-expert"));
    // Study 6: every run measured, one at a time, with its peak memory.
    let compute: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("bullet/compute.json")).unwrap(),
    )
    .unwrap();
    let runs: Vec<&serde_json::Value> = compute
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|v| v["runs"].as_array().unwrap())
        .collect();
    assert_eq!(runs.len(), 4 + 3);
    for run in runs {
        assert!(run["cost"]["wall_seconds"].as_f64().unwrap() > 0.0);
        assert!(run["cost"]["peak_rss_bytes"].as_u64().unwrap() > 10 << 20);
        assert!(!run["fits"].as_array().unwrap().is_empty());
    }
    let points = std::fs::read_to_string(dir.path().join("embedding/embedding.csv")).unwrap();
    for algo in ["bc", "dagger", "stagger", "warm-stagger"] {
        assert!(
            points.lines().any(|l| l.starts_with(&format!("{algo},"))),
            "{algo}"
        );
    }
}
