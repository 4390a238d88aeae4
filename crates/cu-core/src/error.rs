//! The error type of `cu-core`.

use crate::box3::Box3;
use std::path::PathBuf;

/// Errors from parsing and validating KITTI files and from geometry preconditions.
///
/// Messages put the file (and line) last, so that a CLI can print them as they are.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    /// A file could not be read or written.
    #[error("{op} failed: {source}: {}", path.display())]
    Io {
        /// What was attempted ("read", "write", ...).
        op: &'static str,
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A line of a text file is malformed.
    #[error("{msg}: {}:{line}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// A file is malformed as a whole (wrong size, missing key, ...).
    #[error("{msg}: {}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// A number that must be finite is NaN or infinite.
    #[error("{what} must be finite, got {value}")]
    NonFinite {
        /// The quantity, with its place (e.g. "box fit: corner 2 component 0").
        what: String,
        /// The offending value.
        value: f64,
    },
    /// A parameter lies outside its documented range.
    #[error("{what} must be {expected}, got {value}")]
    OutOfRange {
        /// The parameter (e.g. "Laplace quantile: probability").
        what: String,
        /// The range it must lie in, in words (e.g. "in [0, 1]", "finite and > 0").
        expected: &'static str,
        /// The offending value.
        value: f64,
    },
    /// A corner's Laplace scale is not finite or not in its range.
    #[error("Laplace scale of corner {corner} component {axis} must be {expected}, got {value}")]
    InvalidScale {
        /// The corner, in the order of [`crate::box3`].
        corner: usize,
        /// The component: 0 = x, 1 = y, 2 = z of the camera rect frame.
        axis: usize,
        /// The range it must lie in, in words ("finite and > 0" or "finite and >= 0").
        expected: &'static str,
        /// The offending scale, metres.
        value: f64,
    },
    /// A box is not finite or has a dimension that is not `> 0` ([`Box3::is_valid`]).
    #[error("{what} needs a finite box with positive dimensions, got {box3:?}")]
    InvalidBox {
        /// What needs it (e.g. "uncertainty recovery").
        what: &'static str,
        /// The box.
        box3: Box3,
    },
    /// The shares of the correlation-aware recovery are not each in `[0, 1]` with a sum of at
    /// most 1 ([`crate::recovery::SharedShare`]).
    #[error(
        "shared shares must be in [0, 1] with a sum <= 1, got translation {translation}, size \
         {size}, yaw {yaw}"
    )]
    InvalidShares {
        /// Share of the shared translation error.
        translation: f64,
        /// Share of the shared size error.
        size: f64,
        /// Share of the shared yaw error.
        yaw: f64,
    },
    /// A matrix that must be inverted is singular, or its inverse is not finite.
    #[error("{what} is singular or ill-conditioned")]
    Singular {
        /// The matrix (e.g. "J^T W J of the box fit").
        what: &'static str,
    },
    /// An iteration stopped being finite.
    #[error("{what}: the iteration diverged")]
    Diverged {
        /// The iteration (e.g. "box fit").
        what: &'static str,
    },
    /// A fit was given nothing to fit.
    #[error("{what}: no samples")]
    NoSamples {
        /// The fit (e.g. "share fit").
        what: &'static str,
    },
    /// A path that must name a file has no file name (e.g. `/` or `..`).
    #[error("not a file path: {}", path.display())]
    NotAFile {
        /// The path.
        path: PathBuf,
    },
    /// An input value violates a documented precondition (the checks that have no variant
    /// of their own).
    #[error("invalid input: {0}")]
    Invalid(String),
    /// A field of a bundle's `calibration` section (the uncertainty maps of
    /// [`crate::uncertainty_maps::CalibrationSection`]) is invalid.
    #[error("invalid input: calibration.{field}: {msg}")]
    CalibrationField {
        /// The field's path below `calibration`, e.g. `maps.params.x.scaling.factor`.
        field: String,
        /// What is wrong with it.
        msg: String,
    },
}

/// `Result` with [`CoreError`].
pub type Result<T, E = CoreError> = std::result::Result<T, E>;

impl CoreError {
    /// An I/O error on `path`.
    pub fn io(op: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            op,
            path: path.into(),
            source,
        }
    }
}
