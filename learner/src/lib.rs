//! The learner (filled in by its own issue).

pub mod report;
