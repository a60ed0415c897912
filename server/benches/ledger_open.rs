//! What the in-memory idempotency index costs: the time `SqliteLedger::open` takes and the memory
//! the process gains, for ledgers of 0, 100k and 1M charges (written with plain SQL into a ledger
//! the server created), plus a replay and a fresh charge on the largest one.
//!
//! `cargo bench -p stagger-server --bench ledger_open` (release). `STAGGER_BENCH_CHARGES` sets the
//! largest size (default 1,000,000); `STAGGER_BENCH_DIR` where the temporary ledgers go.

use std::time::Instant;

use anyhow::Context;
use rusqlite::params;
use stagger_core::AnnotationKind;
use stagger_server::Ledger;
use stagger_server::SqliteLedger;
use stagger_server::ledger::{ChargeOutcome, ChargeRequest, NewAccount, RunRecord};

/// The allocator the `stagger-server` binary uses.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// Resident memory of this process in bytes (Linux), if readable.
fn rss() -> Option<u64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096)
}

fn charge(key: String) -> ChargeRequest {
    ChargeRequest {
        run_id: "run".into(),
        account_id: "acc".into(),
        kind: AnnotationKind::Interactive,
        count: 1,
        unit_price: 1,
        idempotency_key: key.clone(),
        payload_hash: format!("hash-{key}"),
        response: b"{\"actions\":[{\"discrete\":1}]}".to_vec(),
        at_ms: 1,
    }
}

/// A ledger with `n` charges under random-looking keys; returns its path.
async fn build(dir: &std::path::Path, n: u64) -> anyhow::Result<std::path::PathBuf> {
    let path = dir.join(format!("ledger-{n}.sqlite"));
    {
        let l = SqliteLedger::open(&path, 512)?;
        l.create_account(NewAccount {
            account_id: "acc".into(),
            name: "bench".into(),
            key_id: "key".into(),
            key_hash: format!("key-{n}"),
            budget: u64::MAX / 4,
            offline_price: None,
            interactive_price: None,
            created_at_ms: 0,
        })
        .await?;
        l.open_run(RunRecord {
            run_id: "run".into(),
            account_id: "acc".into(),
            expert: "cartpole".into(),
            environment: "cartpole".into(),
            offline_price: 1,
            interactive_price: 1,
            budget_cap: None,
            spent: 0,
            closed: false,
            label: String::new(),
            created_at_ms: 0,
        })
        .await?;
        l.shutdown().await;
    }
    let mut conn = rusqlite::Connection::open(&path)?;
    let tx = conn.transaction()?;
    {
        let mut insert = tx.prepare(
            "INSERT INTO charges (run_id, account_id, kind, count, unit_price, amount, \
             idempotency_key, payload_hash, created_at_ms, response) \
             VALUES ('run', 'acc', 'interactive', 1, 1, 1, ?1, ?2, ?3, ?4)",
        )?;
        for i in 0..n {
            // UUID-like keys: what clients send.
            let key = format!("{:016x}-{i}", i.wrapping_mul(0x9e37_79b9_7f4a_7c15));
            let c = charge(key);
            insert.execute(params![
                c.idempotency_key,
                c.payload_hash,
                i as i64,
                c.response
            ])?;
        }
    }
    tx.execute(
        "UPDATE accounts SET spent = ?1 WHERE account_id = 'acc'",
        [n as i64],
    )?;
    tx.execute(
        "UPDATE runs SET spent = ?1 WHERE run_id = 'run'",
        [n as i64],
    )?;
    tx.commit()?;
    Ok(path)
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let largest: u64 = match std::env::var("STAGGER_BENCH_CHARGES") {
        Ok(v) => v
            .parse()
            .context("STAGGER_BENCH_CHARGES must be a number")?,
        Err(_) => 1_000_000,
    };
    let root = std::env::var_os("STAGGER_BENCH_DIR")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let dir = tempfile::tempdir_in(&root).context("temp dir")?;
    println!(
        "ledger open: SqliteLedger::open with its key index, ledgers in {}",
        root.display()
    );
    println!();
    println!(
        "{:>10}  {:>10}  {:>14}  {:>16}",
        "charges", "open ms", "memory MB", "bytes / charge"
    );
    let mut sizes = vec![0, largest / 10, largest];
    sizes.dedup();
    for n in sizes {
        let path = build(dir.path(), n).await?;
        let before = rss();
        let t = Instant::now();
        let l = SqliteLedger::open(&path, 512)?;
        let open_ms = t.elapsed().as_secs_f64() * 1e3;
        let grown = match (before, rss()) {
            (Some(a), Some(b)) => b.saturating_sub(a),
            _ => 0,
        };
        let per = if n > 0 {
            format!("{:.1}", grown as f64 / n as f64)
        } else {
            "-".into()
        };
        println!(
            "{n:>10}  {open_ms:>10.1}  {:>14.1}  {per:>16}",
            grown as f64 / 1e6
        );
        if n > 0 {
            // The oldest key replays, a new one charges: the index answers both.
            let oldest = format!("{:016x}-0", 0u64);
            anyhow::ensure!(
                matches!(l.charge(charge(oldest)).await?, ChargeOutcome::Replayed(_)),
                "the oldest key did not replay"
            );
            anyhow::ensure!(
                matches!(
                    l.charge(charge("fresh".into())).await?,
                    ChargeOutcome::Charged { .. }
                ),
                "a fresh key did not charge"
            );
        }
        l.shutdown().await;
        drop(l);
    }
    Ok(())
}
