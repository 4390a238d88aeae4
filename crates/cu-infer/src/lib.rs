//! `cu-infer`: runs a model bundle of `models/` on LiDAR scans through ONNX Runtime.
//!
//! - [`contract`]: the tensor contract and the typed `model.json` (one module);
//! - [`bundle`]: reading and validating a bundle (version, sha256, tensor lists);
//! - [`runtime`]: finding and loading `libonnxruntime.so` (`ort`, `load-dynamic`), sessions;
//! - [`index_ops`]: FPS, ball query, three-NN, ROI pooling, point budget (the graphs' index
//!   inputs, equal to the Python reference on the shared vectors);
//! - [`pre`] / [`post`]: pre- and post-processing as pure functions (no runtime);
//! - [`detector`]: the per-frame pipeline, timed by stage;
//! - [`files`]: frames on disk, KITTI result files and JSON sidecars, many frames in parallel,
//!   and one frame's detection into them for callers that bring their own loop (`cu_kitti`'s
//!   `Detector` and Ray Data actors: [`files::detect_frame`], [`files::write_frame`]);
//! - [`cache`]: a directory of detections that re-detects only the frames whose model,
//!   inputs or code changed;
//! - [`run`]: detection runs as the `cu` commands start them (the embedded default bundle,
//!   the scans of `cu detect`, a split into its detection cache), observed, never printed;
//! - [`code_identity`]: the digest of this build's sources ([`CODE_IDENTITY`]).
//!
//! Sampling and grouping depend only on coordinates, so Rust computes every index and the
//! graphs hold only standard ONNX operators.
#![cfg_attr(test, allow(clippy::float_cmp))]

pub mod bundle;
pub mod cache;
pub mod code_identity;
pub mod contract;
pub mod detector;
pub mod error;
pub mod files;
pub mod index_ops;
pub mod post;
pub mod pre;
pub mod run;
pub mod runtime;

/// This build's code identity: the first 16 hex digits of [`code_identity::digest`] over
/// [`code_identity::inputs`], computed by `build.rs` (`version-<crate version>` where the
/// sources were not there to hash, as in a packaged crate). Detection caches and sidecars
/// carry it.
pub const CODE_IDENTITY: &str = env!("CU_CODE_IDENTITY");

pub use bundle::Bundle;
pub use detector::{Detector, DetectorOptions, FrameOutput, Scan, StageTimes};
pub use error::{InferError, Result};
pub use files::{CalibSource, FrameJob, FrameReport, RunSummary};
