//! Reports of learning runs: curve files, plots and the end-of-run table.
//!
//! - `curve`: the check of a [`CurvePoint`] (the learner's, one evaluation of one run) and the
//!   atomic writes of the curve files.
//! - `csv`, `jsonl`: curve files (CSV with a header for pandas, JSON lines), written atomically.
//! - `band`: aggregation over seeds onto a common cost grid with a seeded bootstrap band of the mean.
//! - `plot`: the papers' figure (return vs cumulative cost, bands, expert line) as PNG or SVG.
//! - `font`: the embedded DejaVu Sans font plotters needs to draw text on machines without fonts.
//! - `summary`: [`SummaryRow`] and the aligned terminal table.
//! - `paired`: every variant against the reference over paired seeds, with 95 % intervals.
//! - `error`: [`ReportError`].

mod band;
mod csv;
mod curve;
mod error;
mod font;
mod jsonl;
mod paired;
mod plot;
mod summary;
#[cfg(test)]
mod test_dir;

pub use band::{AlgoCurve, BandOptions, BandPoint, aggregate_curves, bootstrap_mean_band};
pub use csv::{CSV_HEADER, read_curve_csv, write_curve_csv};
pub use curve::validate_point;
pub use error::ReportError;
pub(crate) use font::{FAMILY, ensure_font};
pub use jsonl::{read_curve_jsonl, write_curve_jsonl};
pub use paired::{
    PAIRED_LEVEL, PAIRED_RESAMPLES, PairedDifference, PairedReach, PairedRow, REACH_FRACTIONS,
    paired_rows, paired_table,
};
pub(crate) use paired::{area_difference, paired_between, reach_difference, reached};
pub use plot::{PlotOptions, X_LABEL, Y_LABEL, plot_curves, plot_curves_with};
pub use stagger_learner::curve::CurvePoint;
pub use summary::{
    EXPERT_TOLERANCE, SummaryRow, ToExpert, expert_threshold, summarize_curves, summary_table,
};
