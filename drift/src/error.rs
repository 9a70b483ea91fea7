//! The drift analysis's errors; each names the file or directory it concerns.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{}: no calibrations table here (has `robocal run` written any session yet?)", .0.display())]
    NoTables(PathBuf),
    #[error("{}: {message}", path.display())]
    Table { path: PathBuf, message: String },
    #[error("{}: cannot write: {message}", path.display())]
    Write { path: PathBuf, message: String },
    #[error("{}: cannot draw: {message}", path.display())]
    Plot { path: PathBuf, message: String },
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
