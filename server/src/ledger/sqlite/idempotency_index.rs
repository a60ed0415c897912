//! The writer's in-memory index of idempotency keys: `(account, key)` fingerprint to the entry ids
//! of the charges that used it.
//!
//! The charge rows are the durable records (key, payload hash, response); this index only finds
//! them without a B-tree on random client keys, and is rebuilt from `charges` when the ledger opens.
//! A fingerprint is a keyed SipHash (random per process, so clients cannot aim collisions); a hit
//! is always confirmed against the stored row, so a collision costs one extra row read and never
//! a wrong answer. Memory: one `u64 -> i64` slot per charge, 24-40 bytes with the table's spare
//! capacity (`cargo bench -p stagger-server --bench ledger_open`: 38 MB and 0.6 s to open a ledger
//! of a million charges).

use std::collections::HashMap;
use std::hash::{BuildHasher, RandomState};

use rusqlite::Connection;

/// Fingerprint of `(account, key)` to entry ids.
pub(super) struct KeyIndex {
    hasher: RandomState,
    first: HashMap<u64, i64>,
    /// Further entries whose fingerprint collided with an earlier one (almost always empty).
    more: HashMap<u64, Vec<i64>>,
}

impl KeyIndex {
    /// Reads the key of every charge.
    pub(super) fn load(conn: &Connection) -> rusqlite::Result<Self> {
        let mut index = Self {
            hasher: RandomState::new(),
            first: HashMap::new(),
            more: HashMap::new(),
        };
        let count: i64 = conn.query_row("SELECT COUNT(*) FROM charges", [], |r| r.get(0))?;
        index.first.reserve(usize::try_from(count).unwrap_or(0));
        let mut stmt = conn.prepare("SELECT entry_id, account_id, idempotency_key FROM charges")?;
        let mut rows = stmt.query([])?;
        while let Some(r) = rows.next()? {
            let fp = index.fingerprint(r.get_ref(1)?.as_str()?, r.get_ref(2)?.as_str()?);
            index.insert(fp, r.get(0)?);
        }
        Ok(index)
    }

    /// The fingerprint of `(account, key)`.
    pub(super) fn fingerprint(&self, account: &str, key: &str) -> u64 {
        self.hasher.hash_one((account, key))
    }

    /// Entry ids that may hold `fp`'s key, oldest first.
    pub(super) fn candidates(&self, fp: u64) -> impl Iterator<Item = i64> + '_ {
        self.first
            .get(&fp)
            .copied()
            .into_iter()
            .chain(self.more.get(&fp).into_iter().flatten().copied())
    }

    /// Records that entry `id` used the key of `fp`.
    pub(super) fn insert(&mut self, fp: u64, id: i64) {
        if let Some(&old) = self.first.get(&fp)
            && old != id
        {
            self.more.entry(fp).or_default().push(id);
        } else {
            self.first.insert(fp, id);
        }
    }

    /// Forgets entry `id` (its charge was rolled back).
    pub(super) fn remove(&mut self, fp: u64, id: i64) {
        if let Some(more) = self.more.get_mut(&fp)
            && let Some(at) = more.iter().position(|&e| e == id)
        {
            more.remove(at);
            if more.is_empty() {
                self.more.remove(&fp);
            }
            return;
        }
        if self.first.get(&fp) == Some(&id) {
            match self.more.get_mut(&fp) {
                // Promote the next colliding entry.
                Some(more) => {
                    self.first.insert(fp, more.remove(0));
                    if more.is_empty() {
                        self.more.remove(&fp);
                    }
                }
                None => {
                    self.first.remove(&fp);
                }
            }
        }
    }

    /// Number of entries indexed.
    #[cfg(test)]
    fn len(&self) -> usize {
        self.first.len() + self.more.values().map(Vec::len).sum::<usize>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn collisions_keep_every_entry_and_removal_undoes_exactly_one() {
        let conn = Connection::open_in_memory().unwrap();
        conn.execute_batch(
            "CREATE TABLE charges (entry_id INTEGER PRIMARY KEY, account_id TEXT, idempotency_key TEXT);
             INSERT INTO charges VALUES (1, 'a', 'k1'), (2, 'a', 'k2'), (3, 'b', 'k1');",
        )
        .unwrap();
        let mut ix = KeyIndex::load(&conn).unwrap();
        assert_eq!(ix.len(), 3);
        let a1 = ix.fingerprint("a", "k1");
        assert_eq!(ix.candidates(a1).collect::<Vec<_>>(), vec![1]);
        // Accounts scope keys: ("b", "k1") is another fingerprint.
        assert_ne!(a1, ix.fingerprint("b", "k1"));
        // A forced collision: both ids are candidates, in order.
        ix.insert(a1, 7);
        ix.insert(a1, 9);
        assert_eq!(ix.candidates(a1).collect::<Vec<_>>(), vec![1, 7, 9]);
        ix.remove(a1, 1);
        assert_eq!(ix.candidates(a1).collect::<Vec<_>>(), vec![7, 9]);
        ix.remove(a1, 9);
        assert_eq!(ix.candidates(a1).collect::<Vec<_>>(), vec![7]);
        ix.remove(a1, 7);
        assert_eq!(ix.candidates(a1).count(), 0);
        // Removing an id that is not there changes nothing.
        ix.remove(ix.fingerprint("a", "k2"), 99);
        assert_eq!(ix.len(), 2);
    }
}
