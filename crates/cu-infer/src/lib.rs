//! `cu-infer`: runs a model bundle of `models/` on LiDAR scans.
//!
//! So far it holds the index operations ([`index_ops`]) that the ONNX graphs take as inputs:
//! sampling and grouping depend only on coordinates, so Rust computes every index and the
//! graphs hold only standard ONNX operators. The ONNX Runtime session, bundle validation and
//! the detection pipeline come with issue 5.
#![cfg_attr(test, allow(clippy::float_cmp))]

pub mod index_ops;
