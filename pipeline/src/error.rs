//! The pipeline library's errors. Each names the file it concerns.

use std::path::PathBuf;

/// An error of the pipeline (not of one session: those become `failures` rows).
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Table { path: PathBuf, message: String },
    /// Another run holds the output's lock.
    #[error("{}: {message}", path.display())]
    Locked { path: PathBuf, message: String },
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
