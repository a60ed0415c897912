//! The progress bars of a command that runs several runs at once, one line each.

use stagger_learner::{BarProgress, Progress};

/// A bar that marks itself finished when its run is dropped.
pub struct FinishingBar(pub BarProgress);

impl Progress for FinishingBar {
    fn spent(&mut self, spent: u64, budget: u64) {
        self.0.spent(spent, budget);
    }
    fn evaluated(&mut self, mean_return: f64) {
        self.0.evaluated(mean_return);
    }
}

impl Drop for FinishingBar {
    fn drop(&mut self) {
        self.0.finish("done");
    }
}
