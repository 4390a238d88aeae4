//! The error type of `cu-core`.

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
    /// An input value violates a documented precondition.
    #[error("invalid input: {0}")]
    Invalid(String),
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
