//! Study 5: where each algorithm's bought states lie, as the talk's figure for Ant shows: a 2-D
//! t-SNE embedding (Barnes-Hut, the `bhtsne` crate) of the states BC, DAgger, Stagger and
//! Warm-Stagger bought in the PyBullet study's first task, coloured by algorithm. It reads the
//! `dataset.jsonl` of each variant's first seed under `bullet/<task>-realizable/`, so run the
//! `bullet` study first.
//!
//! Beside the picture, a number that does not depend on t-SNE's layout: the mean distance (in
//! standardised state coordinates) from each algorithm's states to the nearest of half of BC's
//! expert states, against the same distance for BC's other half. Interactive learners buy states
//! their own policies reach, which the claim expects to lie farther from the expert's states.

use std::io::BufRead;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use stagger_learner::error::LearnerError;
use stagger_learner::purchases::{Purchase, Split};
use stagger_learner::seeds::derive_seed;

use super::figure::{self, Axes, Series};
use super::{Claim, Lab, Scale, Study, StudyReport, bullet, md_table, output_err, write_text};

const ALGOS: [&str; 4] = ["bc", "dagger", "stagger", "warm-stagger"];

/// States per algorithm embedded, perplexity and epochs at `scale`.
fn settings(scale: Scale) -> (usize, f32, usize) {
    match scale {
        Scale::Full => (1500, 30.0, 1000),
        Scale::Ci => (120, 10.0, 300),
    }
}

/// Runs the study into `dir` (reading the bullet study's runs beside it).
pub fn run(lab: &Lab<'_>, dir: &Path) -> Result<StudyReport, LearnerError> {
    let (per_algo, perplexity, epochs) = settings(lab.scale);
    let task = bullet::settings(lab.scale, lab.tasks.as_deref(), lab.seeds)
        .tasks
        .first()
        .map(|t| t.env)
        .ok_or_else(|| LearnerError::Config("the bullet study has no task to embed".into()))?;
    let runs = dir
        .parent()
        .expect("study dir")
        .join("bullet")
        .join(format!("{task}-realizable"));
    let mut report = StudyReport::new(Study::Embedding, lab.scale);
    let mut groups: Vec<(String, Vec<Vec<f32>>)> = Vec::new();
    for (i, algo) in ALGOS.iter().enumerate() {
        let file = runs
            .join(algo)
            .join(format!("seed-{}", lab.seed))
            .join("dataset.jsonl");
        let mut states = read_states(&file)?;
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(lab.seed, 0x7_5e, i as u64));
        states.shuffle(&mut rng);
        states.truncate(per_algo);
        groups.push((algo.to_string(), states));
    }
    report.notes.push(format!(
        "{task}: the states of seed {} of each variant of the bullet study (up to {per_algo} each, \
         drawn with the seed), standardised per coordinate; t-SNE perplexity {perplexity}, {epochs} \
         epochs, theta 0.5, one thread, initial layout drawn from the seed",
        lab.seed
    ));
    let all: Vec<&Vec<f32>> = groups.iter().flat_map(|(_, s)| s.iter()).collect();
    let z = standardise(&all);
    // Nearest-expert-state distances, in standardised coordinates.
    let bc_n = groups[0].1.len();
    let (ref_half, other_half) = z[..bc_n].split_at(bc_n / 2);
    let mut offset = 0;
    let mut rows = Vec::new();
    let mut distance = Vec::new();
    for (name, states) in &groups {
        let own = &z[offset..offset + states.len()];
        offset += states.len();
        let probe = if name == "bc" { other_half } else { own };
        let d = mean_nearest(probe, ref_half);
        distance.push((name.clone(), d));
        rows.push(vec![
            name.clone(),
            states.len().to_string(),
            format!("{d:.3}"),
        ]);
    }
    report.tables.push((
        format!(
            "{task}: mean distance to the nearest of half of BC's expert states (standardised)"
        ),
        md_table(&["algorithm", "states", "mean nearest distance"], &rows),
    ));
    let d = |n: &str| {
        distance
            .iter()
            .find(|(a, _)| a == n)
            .map_or(f64::NAN, |x| x.1)
    };
    report.claims.push(Claim::new(
        "stagger-queries-off-expert",
        format!("{task}: Stagger's queried states lie farther from the expert's states than the expert's own do"),
        d("stagger") > d("bc"),
        format!("stagger {:.3}, bc (other half) {:.3}", d("stagger"), d("bc")),
    ));
    let n = z.len();
    let perplexity = perplexity.min(((n as f32 - 2.0) / 3.0).max(1.0));
    let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(lab.seed, 0x7_5e, 99));
    let normal = Normal::new(0.0f32, 1e-4).expect("normal");
    let init: Vec<f32> = (0..2 * n).map(|_| normal.sample(&mut rng)).collect();
    let vectors: Vec<&[f32]> = z.iter().map(Vec::as_slice).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| LearnerError::Setup(format!("t-SNE thread: {e}")))?;
    let y: Vec<f32> = pool.install(|| {
        let mut tsne: bhtsne::tSNE<f32, &[f32]> = bhtsne::tSNE::new(&vectors);
        tsne.embedding_dim(2)
            .perplexity(perplexity)
            .epochs(epochs)
            .initial_embedding(init)
            .barnes_hut(0.5, euclid);
        tsne.embedding()
    });
    let mut csv = String::from("algo,x,y\n");
    let mut series = Vec::new();
    let mut at = 0;
    for (name, states) in &groups {
        let pts: Vec<(f64, f64)> = (at..at + states.len())
            .map(|i| (y[2 * i] as f64, y[2 * i + 1] as f64))
            .collect();
        at += states.len();
        for (x, yv) in &pts {
            csv.push_str(&format!("{name},{x},{yv}\n"));
        }
        series.push(Series {
            name: name.clone(),
            points: pts,
        });
    }
    write_text(&dir.join("embedding.csv"), &csv)?;
    let f = format!("embedding-{task}.png");
    figure::scatter(
        &dir.join(&f),
        &Axes {
            title: &format!("{task}: t-SNE of the states each algorithm bought"),
            x: "t-SNE 1",
            y: "t-SNE 2",
            log_log: false,
        },
        &series,
    )?;
    report.figures.push(f);
    Ok(report)
}

/// The training states of a run's `dataset.jsonl`.
fn read_states(path: &PathBuf) -> Result<Vec<Vec<f32>>, LearnerError> {
    let file = std::fs::File::open(path).map_err(|e| {
        output_err(
            path,
            format!("{e} (run the bullet study first, with the same --out and seed)"),
        )
    })?;
    let mut states = Vec::new();
    for line in std::io::BufReader::new(file).lines() {
        let line = line.map_err(|e| output_err(path, e))?;
        let p: Purchase = serde_json::from_str(&line).map_err(|e| output_err(path, e))?;
        if p.split == Split::Train {
            states.push(p.state);
        }
    }
    if states.is_empty() {
        return Err(output_err(path, "no bought states"));
    }
    Ok(states)
}

/// Each coordinate shifted and scaled to mean 0 and standard deviation 1 over `all` (a constant
/// coordinate stays 0).
fn standardise(all: &[&Vec<f32>]) -> Vec<Vec<f32>> {
    let d = all[0].len();
    let n = all.len() as f64;
    let mean: Vec<f64> = (0..d)
        .map(|j| all.iter().map(|s| s[j] as f64).sum::<f64>() / n)
        .collect();
    let sd: Vec<f64> = (0..d)
        .map(|j| {
            (all.iter()
                .map(|s| (s[j] as f64 - mean[j]).powi(2))
                .sum::<f64>()
                / n)
                .sqrt()
        })
        .collect();
    all.iter()
        .map(|s| {
            (0..d)
                .map(|j| {
                    if sd[j] > 1e-12 {
                        ((s[j] as f64 - mean[j]) / sd[j]) as f32
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect()
}

fn euclid(a: &&[f32], b: &&[f32]) -> f32 {
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f32>()
        .sqrt()
}

/// Mean over `probe` of the distance to its nearest point of `reference`.
fn mean_nearest(probe: &[Vec<f32>], reference: &[Vec<f32>]) -> f64 {
    if probe.is_empty() || reference.is_empty() {
        return f64::NAN;
    }
    probe
        .iter()
        .map(|p| {
            reference
                .iter()
                .map(|r| euclid(&p.as_slice(), &r.as_slice()) as f64)
                .fold(f64::INFINITY, f64::min)
        })
        .sum::<f64>()
        / probe.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardised_coordinates_have_unit_spread_and_nearest_distances_are_exact() {
        let a = vec![1.0f32, 10.0, 5.0];
        let b = vec![3.0f32, 10.0, 7.0];
        let z = standardise(&[&a, &b]);
        assert_eq!(z[0], vec![-1.0, 0.0, -1.0]);
        assert_eq!(z[1], vec![1.0, 0.0, 1.0]);
        let d = mean_nearest(&[vec![0.0, 0.0]], &[vec![3.0, 4.0], vec![6.0, 8.0]]);
        assert!((d - 5.0).abs() < 1e-9);
    }
}
