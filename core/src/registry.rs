//! The built-in environments and experts, by name.
//!
//! STUB: signatures only; implemented by the core-environments work.
