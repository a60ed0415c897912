//! A scratch directory for the module's tests, removed on drop.

use std::path::PathBuf;

/// A fresh directory under the system temp dir, unique per process and name.
pub(crate) struct TestDir(PathBuf);

impl TestDir {
    /// Creates (or empties) the directory for one test.
    pub(crate) fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("stagger-report-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create test dir");
        TestDir(dir)
    }

    /// A path inside the directory.
    pub(crate) fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for TestDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A curve point with the given identity and value; lo/hi are `value -+ 5`.
pub(crate) fn point(algo: &str, seed: u64, cost: u64, value: f64) -> super::CurvePoint {
    super::CurvePoint {
        algo: algo.to_string(),
        seed,
        offline: cost / 3,
        interactive: cost - cost / 3,
        cost,
        eval_mean: value,
        eval_std: 2.5,
        eval_lo: value - 5.0,
        eval_hi: value + 5.0,
    }
}
