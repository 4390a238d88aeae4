//! `cu explain`: the paper's analysis of the predicted corner uncertainties (Section IV-B)
//! over a dataset split, and calibration checks beyond it.
//!
//! - [`input`]: reading a frame (labels, scan in the camera rect frame, `cu detect`'s JSON
//!   sidecar);
//! - [`matching`]: detections to GT boxes by 3D IoU (greedy by score, per class);
//! - [`stats`]: the per-detection record (distance, IoU, variances, KLD-UD, KLD-R, corner
//!   errors) and the aggregates (distance bins, correlations, corner loss, the paper's three
//!   claims);
//! - [`calibration`]: reliability, ECE, NLL and sharpness of the corner Laplace
//!   distributions and of the recovered parameter variances;
//! - [`plots`]: the PNG figures (plotters, with an embedded font);
//! - [`summary`]: the typed summary and its Markdown rendering;
//! - [`run`]: the whole pipeline over a split;
//! - `rerun` (with the `rerun` feature): the `.rrd` recording, one step per frame.
//!
//! Statistics are pure functions of typed inputs; only [`input`], [`plots`] and [`run`]
//! touch files.

pub mod calibration;
pub mod error;
pub mod input;
pub mod matching;
pub mod plots;
#[cfg(feature = "rerun")]
pub mod rerun;
pub mod run;
pub mod stats;
pub mod summary;

pub use error::{ExplainError, Result};
pub use run::{ExplainConfig, ExplainOutput, explain};
pub use summary::ExplainSummary;
