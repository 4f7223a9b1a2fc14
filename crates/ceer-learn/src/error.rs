//! The error type of the learning crate.

use std::path::PathBuf;

/// Everything that can go wrong in `ceer-learn`.
#[derive(Debug, thiserror::Error)]
pub enum LearnError {
    /// A TOML config could not be parsed or has a bad key/value (the message names it).
    #[error("bad config {path}: {message}")]
    Config {
        /// File the config came from (`<string>` for in-memory text).
        path: PathBuf,
        /// The parser's message, naming the offending key and line.
        message: String,
    },
    /// An invalid value in an otherwise well-formed config.
    #[error("invalid config: {0}")]
    InvalidConfig(String),
    /// The requested compute backend is unknown or was not compiled in.
    #[error("device `{0}` is not available: {1}")]
    Device(String, String),
    /// The environment does not match what the trainer expects.
    #[error("environment mismatch: {0}")]
    Env(String),
    /// An environment step failed (for example its GPU physics backend lost the device).
    #[error("environment step failed in iteration {iteration}: {message}")]
    EnvStep {
        /// The iteration (1-based) whose rollout failed; 0 outside training.
        iteration: usize,
        /// The environment's message.
        message: String,
    },
    /// A collective operation of a data-parallel run failed (a rank died, hung or diverged;
    /// the message names it).
    #[error("data-parallel run: {0}")]
    Collective(String),
    /// I/O failure, with the path involved.
    #[error("I/O error on {path}: {cause}")]
    Io {
        /// Path being read or written.
        path: PathBuf,
        /// Underlying error.
        cause: std::io::Error,
    },
    /// A checkpoint is truncated, corrupt, or of another version.
    #[error("corrupt checkpoint {path}: {message}")]
    CorruptCheckpoint {
        /// Checkpoint file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A checkpoint was written for a different network shape.
    #[error("checkpoint {path} has a different network shape: {message}")]
    ShapeMismatch {
        /// Checkpoint file.
        path: PathBuf,
        /// Which dimensions differ.
        message: String,
    },
    /// A burn record (model / optimiser state) failed to (de)serialise.
    #[error("record error: {0}")]
    Record(String),
    /// Writing logs, CSV or the learning-curve plot failed.
    #[error("logging error: {0}")]
    Logging(String),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, LearnError>;

impl LearnError {
    /// Wraps an I/O error with the path it happened on.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            cause: source,
        }
    }
}
