//! Time per annotation of the Stagger loop's policy update at 1k, 5k and 20k annotations (MLP on
//! cartpole, in-process): one warm `refit` per new annotation, plus the amortised share of the
//! doubling schedule's from-scratch fits. Per-annotation cost should stay about flat.

use std::time::Instant;

use stagger_core::registry;
use stagger_core::{Dataset, PolicyClass};

mod common;
use common::dataset;

fn main() {
    let sizes = [1_000usize, 5_000, 20_000];
    let refits = 200;
    let entry = registry::environments()
        .into_iter()
        .find(|e| e.name == "cartpole")
        .expect("cartpole");
    let class = PolicyClass::parse("mlp").expect("mlp");
    let all = dataset(sizes[sizes.len() - 1] + refits);
    println!(
        "Stagger policy update per annotation, MLP {:?} on cartpole, {} cores",
        match &class {
            PolicyClass::Mlp(c) => c.hidden.clone(),
            _ => vec![],
        },
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!(
        "{:>8} {:>14} {:>16} {:>16} {:>10}",
        "size", "refit ms/ann", "full fit ms", "amortised ms/ann", "ratio"
    );
    let mut base = None;
    for &n in &sizes {
        let mut model = class
            .build(&entry.observation_space, &entry.action_space, 7)
            .expect("model");
        let mut data = Dataset {
            items: all.items[..n].to_vec(),
        };
        let t0 = Instant::now();
        model.fit(&data).expect("fit");
        let full = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        for i in 0..refits {
            data.push(all.items[n + i].clone());
            model.refit(&data).expect("refit");
        }
        let per = t1.elapsed().as_secs_f64() * 1e3 / refits as f64;
        // Under the doubling schedule the full fit at size n is paid over the next n annotations.
        let amortised = per + full / n as f64;
        let ratio = amortised / *base.get_or_insert(amortised);
        println!("{n:>8} {per:>14.3} {full:>16.1} {amortised:>16.3} {ratio:>10.2}");
    }
}
