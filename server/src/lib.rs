//! The annotation server (filled in by its own issue).
