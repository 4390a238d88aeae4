//! `cu-infer`: runs a model bundle of `models/` on LiDAR scans through ONNX Runtime.
//!
//! - [`contract`]: the tensor contract and the typed `model.json` (one module);
//! - [`bundle`]: reading and validating a bundle (version, sha256, tensor lists);
//! - [`runtime`]: finding and loading `libonnxruntime.so` (`ort`, `load-dynamic`), sessions;
//! - [`index_ops`]: FPS, ball query, three-NN, ROI pooling, point budget (the graphs' index
//!   inputs, equal to the Python reference on the shared vectors);
//! - [`pre`] / [`post`]: pre- and post-processing as pure functions (no runtime);
//! - [`detector`]: the per-frame pipeline, timed by stage;
//! - [`files`]: frames on disk, KITTI result files and JSON sidecars, many frames in parallel;
//! - [`cache`]: a directory of detections that re-detects only the frames whose model or
//!   inputs changed.
//!
//! Sampling and grouping depend only on coordinates, so Rust computes every index and the
//! graphs hold only standard ONNX operators.
#![cfg_attr(test, allow(clippy::float_cmp))]

pub mod bundle;
pub mod cache;
pub mod contract;
pub mod detector;
pub mod error;
pub mod files;
pub mod index_ops;
pub mod post;
pub mod pre;
pub mod runtime;

pub use bundle::Bundle;
pub use detector::{Detector, DetectorOptions, FrameOutput, Scan, StageTimes};
pub use error::{InferError, Result};
pub use files::{CalibSource, FrameJob, FrameReport, RunSummary};
