//! Errors of exporting and verifying a bundle: each names the file or the field at fault.

use std::path::PathBuf;

/// An export or verification failure.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A file could not be read or written.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: std::io::Error,
    },
    /// A bundle file exists but its content is wrong (bad header, width, missing tensor, …).
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A JSON file does not parse or does not fit its schema.
    #[error("{path}: {cause}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The cause.
        cause: serde_json::Error,
    },
    /// The environment could not be built or stepped.
    #[error("environment: {0}")]
    Env(#[from] ceer_env::env::EnvError),
    /// The Stage-2 hierarchy could not be built or stepped.
    #[error("hierarchy: {0}")]
    Hier(#[from] ceer_env::hier::HierError),
    /// The policy rejected its input.
    #[error("policy: {0}")]
    Policy(#[from] ceer_learn::LearnError),
    /// An argument does not fit (e.g. a network name that is not a safe file name).
    #[error("{0}")]
    Spec(String),
}

/// Result of this crate.
pub type Result<T> = std::result::Result<T, ExportError>;

impl ExportError {
    /// An [`ExportError::Invalid`] for `path`.
    pub fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.into(),
            message: message.into(),
        }
    }

    /// An [`ExportError::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            cause: source,
        }
    }
}

/// Reads a whole file, naming it on failure.
pub fn read(path: &std::path::Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| ExportError::io(path, e))
}

/// Writes a whole file, naming it on failure.
pub fn write(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|e| ExportError::io(path, e))
}
