//! The papers' Hopper runs, timed: Stagger and BC on PyBullet Hopper with the papers' evaluation
//! (1000 annotations, evaluation every 50 annotations over 25 episodes), each against the embedded
//! annotation server over gRPC, with the environment bridge's workers stepping the episodes. Prints
//! wall time and the peak resident memory of the whole process tree (this process, which holds the
//! server and the learner, plus every Python worker it started), beside the papers' figures.
//!
//! `cargo bench -p stagger-learner --bench papers_hopper` (needs `scripts/python-env`).
//! `PAPERS_BENCH_ALGOS=stagger` runs only some of them; `PAPERS_BENCH_BUDGET` changes the budget;
//! `PAPERS_BENCH_EVAL=EVERY,EPISODES` the evaluation (to see what the evaluations cost).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use stagger_learner::embedded::{EmbeddedConfig, EmbeddedServer};
use stagger_learner::{Algo, GrpcAnnotator, GrpcConfig, NoProgress, RunConfig, experiment};

/// Resident KiB of process `pid`.
fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

/// This process and its children (the bridge's workers).
fn tree_rss_kib() -> u64 {
    let me = std::process::id();
    let mut total = rss_kib(me);
    if let Ok(dir) = std::fs::read_dir("/proc") {
        for entry in dir.flatten() {
            let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
                continue;
            };
            let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
                continue;
            };
            let ppid = stat
                .rsplit_once(')')
                .and_then(|(_, r)| r.split_whitespace().nth(1))
                .and_then(|p| p.parse::<u32>().ok());
            if ppid == Some(me) {
                total += rss_kib(pid);
            }
        }
    }
    total
}

fn main() {
    if let Err(e) = stagger_core::bridge::python() {
        panic!("{e}");
    }
    let budget: u64 = std::env::var("PAPERS_BENCH_BUDGET")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000);
    let algos: Vec<Algo> = std::env::var("PAPERS_BENCH_ALGOS")
        .unwrap_or_else(|_| "stagger,bc".into())
        .split(',')
        .map(|a| Algo::parse(a.trim()).expect("an algorithm"))
        .collect();
    let (every, episodes) = std::env::var("PAPERS_BENCH_EVAL")
        .ok()
        .and_then(|v| {
            let (a, b) = v.split_once(',')?;
            Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
        })
        .unwrap_or((50u64, 25usize));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "Hopper (hopper-bullet), {budget} annotations, evaluation every {every} over {episodes} \
         episodes, MLP 2x64 learner, embedded server over gRPC, {cores} cores"
    );
    println!(
        "{:<10} {:>9} {:>13} {:>13} {:>12} {:>10}",
        "algorithm", "wall s", "peak MB", "final return", "expert", "bought"
    );
    for algo in algos {
        let peak = Arc::new(AtomicU64::new(0));
        let done = Arc::new(AtomicBool::new(false));
        let sampler = {
            let (peak, done) = (peak.clone(), done.clone());
            std::thread::spawn(move || {
                while !done.load(Ordering::Relaxed) {
                    peak.fetch_max(tree_rss_kib(), Ordering::Relaxed);
                    std::thread::sleep(Duration::from_millis(100));
                }
            })
        };
        let start = Instant::now();
        let server = EmbeddedServer::start(&EmbeddedConfig {
            budget,
            ..EmbeddedConfig::default()
        })
        .expect("embedded server");
        let mut ann = GrpcAnnotator::connect(GrpcConfig::new(server.url(), server.api_key()))
            .expect("connect");
        let mut config = RunConfig::new(algo, "hopper-bullet", "mlp", budget, 0);
        config.eval.every = every;
        config.eval.episodes = episodes;
        let r = experiment::execute(&config, &mut ann, &mut NoProgress).expect("the run");
        r.check_usage().expect("the ledger agrees");
        drop(ann);
        server.shutdown();
        let wall = start.elapsed().as_secs_f64();
        done.store(true, Ordering::Relaxed);
        sampler.join().unwrap();
        println!(
            "{:<10} {:>9.1} {:>13.0} {:>13.1} {:>12.1} {:>10}",
            algo.name(),
            wall,
            peak.load(Ordering::Relaxed) as f64 / 1024.0,
            r.final_eval.mean,
            r.expert_return.unwrap_or(f64::NAN),
            r.tally.annotations()
        );
    }
    println!("papers (i9 with four RTX 2080 Ti, same runs): BC 442 s, DAgger 498 s, about 1.4 GB");
}
