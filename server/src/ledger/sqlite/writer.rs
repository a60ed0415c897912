//! The writer thread: group commit over the only write connection, and the checkpoint thread.
//!
//! The writer blocks for the first pending job, drains whatever else is queued (up to `max_group`),
//! lingers a fraction of an fsync for more, applies the jobs one after another inside ONE
//! transaction, writes the group's balance changes, commits, and only then answers each waiter. A
//! storage error anywhere rolls the whole group back and fails every job of it.
//!
//! Jobs come in two kinds ([`JobKind`]): `Charge` jobs work through the [`Writer`]'s in-memory
//! state (key index, cached balances) and refuse only before their first write, so they need no
//! savepoint; `Plain` jobs are arbitrary SQL in their own savepoint, run after the cached balances
//! are written, and the cache is dropped after them.

use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use rusqlite::Connection;
use tokio::sync::oneshot;

use super::balances::Balances;
use super::holds::Holds;
use super::idempotency_index::KeyIndex;
use crate::ledger::{LedgerError, LedgerResult};

/// Longest wait for more jobs of a group (an fsync here takes about a millisecond).
const LINGER: Duration = Duration::from_micros(500);

/// Shortest pause between two checkpoints while commits keep coming.
const CHECKPOINT_EVERY: Duration = Duration::from_millis(50);

/// What the writer thread owns: the write connection and the state only it changes.
pub(super) struct Writer {
    pub conn: Connection,
    pub keys: KeyIndex,
    pub balances: Balances,
    /// Credits held for requests in flight (shared with the ledger, whose holds release them).
    pub holds: Arc<Mutex<Holds>>,
    /// Key-index entries added by the open group (undone if it rolls back).
    pub added: Vec<(u64, i64)>,
    /// The exclusive lock on the ledger (see `SqliteLedger::open`), released when the writer ends.
    pub _lock: std::fs::File,
}

/// Answers a job's waiter once the commit outcome is known.
pub(super) type Finish = Box<dyn FnOnce(Option<&LedgerError>) + Send>;
/// A job: runs inside the group transaction, says how it ended and how to answer.
pub(super) type Job = Box<dyn FnOnce(&mut Writer) -> (JobEnd, Finish) + Send>;

/// How a job ended, as far as the group transaction is concerned.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum JobEnd {
    /// Its writes stand.
    Done,
    /// Refused before writing anything.
    Refused,
    /// Failed, possibly after writing part of its changes.
    Broken,
}

/// How the writer runs a job.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum JobKind {
    /// Works through the writer's state; refuses only before its first write; a failure after
    /// it (a storage error) rolls back the whole group.
    Charge,
    /// Plain SQL in its own savepoint, after the cached balances are written; drops the cache.
    Plain,
}

/// A message to the writer.
pub(super) enum Msg {
    Job(Job, JobKind),
    Stop(oneshot::Sender<()>),
}

/// Queues `f` and returns the receiver of its result, answered after the group's commit.
pub(super) fn job<T, F>(f: F, kind: JobKind) -> (Msg, oneshot::Receiver<LedgerResult<T>>)
where
    T: Send + 'static,
    F: FnOnce(&mut Writer) -> LedgerResult<T> + Send + 'static,
{
    let (tx, rx) = oneshot::channel::<LedgerResult<T>>();
    let job: Job = Box::new(move |w| {
        let r = f(w);
        let end = match &r {
            Ok(_) => JobEnd::Done,
            // Storage errors can come from any statement, including a write.
            Err(LedgerError::Storage(_)) => JobEnd::Broken,
            Err(_) if kind == JobKind::Plain => JobEnd::Broken,
            Err(_) => JobEnd::Refused,
        };
        let finish: Finish = Box::new(move |commit_err| {
            let out = match (commit_err, r) {
                (Some(e), Ok(_)) => Err(e.clone()),
                (_, r) => r,
            };
            let _ = tx.send(out);
        });
        (end, finish)
    });
    (Msg::Job(job, kind), rx)
}

/// Runs parameterless SQL from the statement cache (no re-parsing per group).
fn exec_cached(conn: &Connection, sql: &str) -> rusqlite::Result<()> {
    conn.prepare_cached(sql)?.execute([]).map(|_| ())
}

/// Runs PASSIVE checkpoints after commits (each `()` says "something was committed"), at most one
/// per [`CHECKPOINT_EVERY`]; ends when the writer drops its sender.
pub(super) fn checkpoint_loop(conn: Connection, rx: mpsc::Receiver<()>) {
    while rx.recv().is_ok() {
        if let Err(e) = conn.query_row("PRAGMA wal_checkpoint(PASSIVE)", [], |_| Ok(())) {
            tracing::warn!(error = %e, "ledger checkpoint failed");
        }
        let until = Instant::now() + CHECKPOINT_EVERY;
        loop {
            let now = Instant::now();
            if now >= until {
                break;
            }
            match rx.recv_timeout(until - now) {
                Ok(()) => {}
                Err(mpsc::RecvTimeoutError::Timeout) => break,
                Err(mpsc::RecvTimeoutError::Disconnected) => return,
            }
        }
    }
}

/// The writer thread's body.
pub(super) fn writer_loop(
    mut w: Writer,
    rx: mpsc::Receiver<Msg>,
    max_group: usize,
    checkpoint: (mpsc::SyncSender<()>, JoinHandle<()>),
) {
    let (checkpoint_tx, checkpoint_thread) = checkpoint;
    writer_groups(&mut w, &rx, max_group, &checkpoint_tx);
    // Dropping the sender ends the checkpoint thread.
    drop(checkpoint_tx);
    let _ = checkpoint_thread.join();
}

/// The next group: the first message, what is queued behind it, and what arrives while lingering.
fn collect(rx: &mpsc::Receiver<Msg>, first: Msg, max_group: usize, last_group: usize) -> Vec<Msg> {
    let mut batch = vec![first];
    while batch.len() < max_group {
        match rx.try_recv() {
            Ok(m) => batch.push(m),
            Err(_) => break,
        }
    }
    // Waiters answered by the previous commit are usually about to send again; lingering a
    // fraction of an fsync for them merges alternating half-groups into one commit.
    let deadline = Instant::now() + LINGER;
    while batch.len() < last_group.min(max_group) {
        let now = Instant::now();
        if now >= deadline {
            break;
        }
        match rx.recv_timeout(deadline - now) {
            Ok(m) => batch.push(m),
            Err(_) => break,
        }
    }
    batch
}

/// Runs one job inside the open transaction; returns the error that must fail the whole group.
fn run_job(w: &mut Writer, job: Job, kind: JobKind, finishes: &mut Vec<Finish>) -> Option<String> {
    match kind {
        JobKind::Charge => {
            let (end, finish) = job(w);
            finishes.push(finish);
            (end == JobEnd::Broken).then(|| "a charge failed half-way".to_owned())
        }
        JobKind::Plain => {
            // Plain SQL must see (and must not be overwritten by) the cached spending. If that
            // write fails the group is rolled back; the job still runs, so that its waiter gets
            // the group's error.
            let flushed = w
                .balances
                .flush(&w.conn)
                .map_err(|e| format!("writing balances: {e}"));
            let sp = exec_cached(&w.conn, "SAVEPOINT job");
            let (end, finish) = job(w);
            let end = if end == JobEnd::Done {
                exec_cached(&w.conn, "RELEASE job")
            } else {
                exec_cached(&w.conn, "ROLLBACK TO job")
                    .and_then(|_| exec_cached(&w.conn, "RELEASE job"))
            };
            w.balances.clear();
            finishes.push(finish);
            flushed.err().or_else(|| {
                sp.and(end)
                    .err()
                    .map(|e| format!("ledger savepoint failed: {e}"))
            })
        }
    }
}

fn writer_groups(
    w: &mut Writer,
    rx: &mpsc::Receiver<Msg>,
    max_group: usize,
    checkpoint: &mpsc::SyncSender<()>,
) {
    let mut last_group = 1;
    while let Ok(first) = rx.recv() {
        let batch = collect(rx, first, max_group, last_group);
        last_group = batch.len();
        let mut finishes: Vec<Finish> = Vec::with_capacity(batch.len());
        let mut stop = None;
        let mut broken: Option<String> = None;
        let begin = exec_cached(&w.conn, "BEGIN IMMEDIATE");
        for m in batch {
            match m {
                Msg::Stop(ack) => stop = Some(ack),
                // Dropping a job drops its reply channel: its waiter sees the ledger as
                // unavailable. That is what happens when BEGIN failed (nothing was written).
                Msg::Job(job, _) if begin.is_err() => drop(job),
                Msg::Job(job, kind) => {
                    if let Some(e) = run_job(w, job, kind, &mut finishes) {
                        broken.get_or_insert(e);
                    }
                }
            }
        }
        let commit_err = match begin {
            Err(e) => Some(LedgerError::Storage(e.to_string())),
            Ok(()) => {
                let outcome = match broken {
                    Some(e) => Err(e),
                    None => w
                        .balances
                        .flush(&w.conn)
                        .map_err(|e| format!("writing balances: {e}"))
                        .and_then(|()| {
                            exec_cached(&w.conn, "COMMIT").map_err(|e| format!("commit: {e}"))
                        }),
                };
                match outcome {
                    Ok(()) => None,
                    Err(e) => {
                        tracing::error!(error = %e, "ledger group rolled back");
                        let _ = w.conn.execute_batch("ROLLBACK");
                        Some(LedgerError::Storage(format!(
                            "{e}; the group of charges was rolled back"
                        )))
                    }
                }
            }
        };
        if commit_err.is_some() {
            // Nothing of the group stands: forget what it added to the in-memory state.
            for (fp, id) in w.added.drain(..) {
                w.keys.remove(fp, id);
            }
            w.balances.clear();
        } else {
            w.added.clear();
            w.balances.trim();
            // Full means a checkpoint is already due; one pending signal is enough.
            let _ = checkpoint.try_send(());
        }
        for f in finishes {
            f(commit_err.as_ref());
        }
        if let Some(ack) = stop {
            let _ = ack.send(());
            return;
        }
    }
}
