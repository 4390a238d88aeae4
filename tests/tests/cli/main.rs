//! End-to-end tests of the `cu` binary, one module per command.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::float_cmp,
    missing_docs
)]

mod calibrate;
mod check;
mod conventions;
mod detect;
mod eval;
mod explain;
mod integrity;
mod robust;
mod synth;
