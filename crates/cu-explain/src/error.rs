//! The error type of the rendering.

use cu_eval::uncertainty::ExplainError;
use std::path::PathBuf;

/// Errors of `cu explain`: of the analysis (cu-eval) or of drawing and writing its outputs.
/// Messages put the file last, as cu-core's do.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// Loading the inputs, the analysis itself, or writing a file failed.
    #[error(transparent)]
    Analysis(#[from] ExplainError),
    /// Drawing or encoding a figure failed.
    #[error("drawing a figure failed ({msg}): {}", path.display())]
    Plot {
        /// The PNG that was being written.
        path: PathBuf,
        /// The plotting backend's message.
        msg: String,
    },
    /// Writing the rerun recording failed.
    #[error("{op} failed: {msg}: {}", path.display())]
    Rerun {
        /// What was attempted.
        op: &'static str,
        /// The recording (its `.part` file while it is written).
        path: PathBuf,
        /// The SDK's message.
        msg: String,
    },
    /// A configuration value is out of range or unsupported by this build.
    #[error("invalid configuration: {0}")]
    Config(String),
}

impl From<cu_core::CoreError> for RenderError {
    fn from(e: cu_core::CoreError) -> Self {
        Self::Analysis(ExplainError::Core(e))
    }
}

/// `Result` with [`RenderError`].
pub type Result<T, E = RenderError> = std::result::Result<T, E>;
