//! End-to-end tests across the crates live in `tests/`; this library is empty on purpose.
