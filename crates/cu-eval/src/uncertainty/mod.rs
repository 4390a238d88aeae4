//! The analysis behind `cu explain`: the paper's statistics of the predicted corner
//! uncertainties (Section IV-B) over a dataset split, and calibration checks beyond it, as
//! typed reports. Rendering them (figures, `summary.md`, the rerun recording) is the
//! `cu-explain` crate's, so that evaluation builds without plotters or rerun.
//!
//! - [`input`]: reading a frame (labels, scan in the camera rect frame, `cu detect`'s JSON
//!   sidecar);
//! - [`matching`]: detections to GT boxes by 3D IoU (greedy by score, per class);
//! - [`stats`]: the per-detection record (distance, IoU, variances, KLD-UD, KLD-R, corner
//!   errors) and the aggregates (distance bins, correlations, corner loss, the paper's three
//!   claims);
//! - [`claims_ci`]: the three claims with bootstrap intervals and a verdict;
//! - [`calibration`]: reliability, ECE, NLL and sharpness of the raw corner Laplace
//!   distributions and of the recovered parameter variances (scored by
//!   [`cu_core::uncertainty_maps::score`]);
//! - [`recalibrated`]: the one report of raw against calibrated, as the sidecars of a
//!   calibrated bundle have them (`cu explain`: at 3D IoU >= 0.5 and >= 0.3, per distance
//!   bin) or as freshly fitted maps give them (`cu calibrate`'s in-sample check);
//! - [`origin`]: which bundle wrote the sidecars, and whether its calibration maps apply;
//! - [`recalibration`]: fitting the recalibration maps on one split's records;
//! - `resample`: the bootstrap resamples of records that the claims' and the calibration
//!   scores' intervals share;
//! - [`summary`]: the typed summary (`summary.json`);
//! - [`run`]: the whole analysis over a split ([`analyse`]), with a per-frame hook.
//!
//! Statistics are pure functions of typed inputs; only [`input`] and [`run`] touch files.

pub mod calibration;
pub mod claims_ci;
pub mod error;
pub mod input;
pub mod matching;
pub mod options;
pub mod origin;
pub mod recalibrated;
pub mod recalibration;
mod resample;
pub mod run;
pub mod stats;
pub mod summary;

pub use error::{ExplainError, Result};
pub use options::ExplainOptions;
pub use run::{
    Analysis, ClaimsBootstrap, ExplainConfig, FrameVisitor, Progress, SampleView, analyse,
};
pub use summary::ExplainSummary;
