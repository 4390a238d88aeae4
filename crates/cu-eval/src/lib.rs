//! `cu-eval`: KITTI object-detection evaluation with the semantics of the official devkit.
//!
//! - [`kitti_ap`]: the AP computation itself (2D bbox, BEV, 3D, AOS; R11 and R40), on
//!   in-memory frames.
//! - [`dataset`]: loading a split's labels and result files from a KITTI object root.
//! - [`diagnose`]: per-object recall, false positives and box errors ([`diagnose::Diagnosis`]).
//! - [`frames`]: frames from column arrays (Python annotation dicts) or a bare label directory.
//! - [`calibrate`]: fitting a bundle's post-hoc calibration on a split that is not val
//!   (`cu calibrate`).
//! - [`report`]: the typed report ([`EvalReport`]) that the CLI renders as a table or JSON.
//! - [`bootstrap`]: bootstrap intervals of every AP (resampling frames or groups of frames)
//!   and the paired comparison of two prediction sets ([`bootstrap::compare`]).
//! - [`uncertainty`]: the uncertainty analysis behind `cu explain` and `cu calibrate`
//!   (matching, the paper's statistics, calibration scores), as typed reports that the
//!   `cu-explain` crate renders.
#![cfg_attr(test, allow(clippy::float_cmp))]

pub mod bootstrap;
pub mod calibrate;
pub mod check;
pub mod dataset;
pub mod diagnose;
pub mod frames;
pub mod kitti_ap;
pub mod report;
pub mod uncertainty;

pub use dataset::{EvalError, LabelWarning, LoadedSplit, load_frames, load_split};
pub use kitti_ap::{Class, FrameData, Metric, evaluate_frames};
pub use report::{ApValues, EvalReport, LooseAp, evaluate};
