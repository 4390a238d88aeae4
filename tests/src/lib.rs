//! End-to-end tests of the `cu` binary live in `tests/`.
