//! `cu-core`: the geometry, uncertainty maths and KITTI file formats that every part of `cu`
//! shares.
//!
//! - [`angle`]: the one angle convention, [-pi, pi) ([`angle::wrap_angle`], `f32` or `f64`).
//! - [`box3`]: the one box type ([`Box3`], KITTI camera-rect convention) and its corner order.
//! - [`calib`]: KITTI calibration, velodyne <-> camera rect <-> image.
//! - [`iou`]: rotated IoU (2D image boxes, bird's-eye view and 3D) in f64.
//! - [`points`]: which points lie in a box.
//! - [`kitti`]: label / result / velodyne / split-list files.
//! - [`layout`]: where those files are in a KITTI object root ([`KittiRoot`]).
//! - [`laplace`]: the Laplace corner-uncertainty model (NLL, CDF, quantiles, intervals).
//! - [`recovery`]: uncertainty of the 7 box parameters from the 24 corner scales (`pairs`,
//!   `wls`, and the correlation-aware `correlated`).
//! - [`uncertainty_maps`]: uncertainty calibration, the post-hoc maps of the predicted
//!   distributions (variance scaling, isotonic CDF), their scores and the `calibration`
//!   section of `model.json` (not the sensor calibration of [`calib`]).
//! - [`kld`]: the paper's KLD-UD / KLD-R statistics of the corner uncertainties.
//! - [`sidecar`]: the detection sidecar `cu detect` writes and `cu explain` reads (one
//!   versioned serde type, [`Sidecar`]).
//!
//! cu-core depends on no other crate of the workspace and never on `ort`, `clap` or `rerun`.
#![cfg_attr(test, allow(clippy::float_cmp))]

pub mod angle;
pub mod box3;
pub mod calib;
pub mod error;
pub mod iou;
pub mod kitti;
pub mod kld;
pub mod laplace;
pub mod layout;
pub mod points;
pub mod recovery;
pub mod sidecar;
pub mod uncertainty_maps;

pub use box3::{Box3, CenteredBox, Corners, Vec3};
pub use calib::Calib;
pub use error::{CoreError, Result};
pub use laplace::{CornerScales, Laplace};
pub use layout::KittiRoot;
pub use sidecar::{Sidecar, SidecarDetection};
