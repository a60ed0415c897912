//! Integration test harness crate (tests live in `integration/`).
