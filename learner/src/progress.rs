//! Where a run reports its progress: nowhere (tests), or a terminal progress bar.

use indicatif::{ProgressBar, ProgressStyle};

/// Receives progress of a run.
pub trait Progress {
    /// Credits spent so far out of the budget.
    fn spent(&mut self, spent: u64, budget: u64);
    /// The current policy was evaluated.
    fn evaluated(&mut self, mean_return: f64);
}

/// Reports nothing.
pub struct NoProgress;

impl Progress for NoProgress {
    fn spent(&mut self, _: u64, _: u64) {}
    fn evaluated(&mut self, _: f64) {}
}

/// A terminal progress bar over the credits of one run.
pub struct BarProgress {
    bar: ProgressBar,
    prefix: String,
}

impl BarProgress {
    /// A bar labelled `prefix`, added to `multi` when given.
    pub fn new(prefix: &str, budget: u64, multi: Option<&indicatif::MultiProgress>) -> Self {
        let bar = ProgressBar::new(budget);
        let bar = match multi {
            Some(m) => m.add(bar),
            None => bar,
        };
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix:>24} [{bar:30}] {pos}/{len} credits {msg} ({elapsed})",
            )
            .expect("static template")
            .progress_chars("=> "),
        );
        bar.set_prefix(prefix.to_string());
        Self {
            bar,
            prefix: prefix.to_string(),
        }
    }

    /// Marks the run finished with a final message.
    pub fn finish(&self, message: &str) {
        self.bar.finish_with_message(message.to_string());
    }

    /// The bar's label.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
}

impl Progress for BarProgress {
    fn spent(&mut self, spent: u64, budget: u64) {
        self.bar.set_length(budget);
        self.bar.set_position(spent.min(budget));
    }
    fn evaluated(&mut self, mean_return: f64) {
        self.bar.set_message(format!("return {mean_return:.1}"));
    }
}
