//! The crate's one error type.
//!
//! Input that violates the session format is reported as [`Diagnostics`]: every problem found
//! in the files of a session at once, each naming its file and, for YAML and CSV, the line and
//! column (1-based), so that a user fixes a session in one pass.

use std::fmt;
use std::path::{Path, PathBuf};

/// One problem in one input file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// The file to blame.
    pub file: PathBuf,
    /// 1-based line, where the file is text.
    pub line: Option<u32>,
    /// 1-based column (in characters), where the file is text.
    pub column: Option<u32>,
    /// What is wrong, in words a user acts on.
    pub message: String,
}

impl Diagnostic {
    /// A problem at a line and column of a text file.
    pub fn at(file: &Path, line: u32, column: u32, message: impl Into<String>) -> Self {
        Self {
            file: file.to_path_buf(),
            line: Some(line),
            column: Some(column),
            message: message.into(),
        }
    }

    /// A problem with a file as a whole (it is missing, unreadable, …).
    pub fn file(file: &Path, message: impl Into<String>) -> Self {
        Self {
            file: file.to_path_buf(),
            line: None,
            column: None,
            message: message.into(),
        }
    }
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
            if let Some(column) = self.column {
                write!(f, ":{column}")?;
            }
        }
        write!(f, ": {}", self.message)
    }
}

/// Every problem found in a set of input files, in file order.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Diagnostics(pub Vec<Diagnostic>);

impl Diagnostics {
    /// The messages, one `file:line:column: message` string each.
    pub fn lines(&self) -> Vec<String> {
        self.0.iter().map(ToString::to_string).collect()
    }
}

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{d}")?;
        }
        Ok(())
    }
}

/// Errors of the geometry core and the session reader.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The input files violate `robocal-session/1` (or the truth / robot file formats).
    #[error("{0}")]
    Invalid(Diagnostics),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The distortion model cannot be inverted at this point (it folds over, or Newton diverged).
    #[error(
        "cannot undistort the normalised point ({x_d:.6}, {y_d:.6}): the distortion model folds over there or Newton's method did not converge"
    )]
    Undistort { x_d: f64, y_d: f64 },
    /// Numerical inverse kinematics found no joint solution for the requested flange pose.
    #[error(
        "inverse kinematics did not reach the target flange pose: residual {position_mm:.3e} mm, {rotation_rad:.3e} rad"
    )]
    InverseKinematics { position_mm: f64, rotation_rad: f64 },
    /// An image could not be decoded or does not match the session.
    #[error("{}: {message}", path.display())]
    Decode { path: PathBuf, message: String },
    /// A stage's input cannot determine what it estimates.
    #[error("{stage}: {reason}")]
    Degenerate { stage: &'static str, reason: String },
}

impl Error {
    /// The file to blame, where one is.
    pub fn file(&self) -> Option<&Path> {
        match self {
            Self::Invalid(d) => d.0.first().map(|d| d.file.as_path()),
            Self::Io { path, .. } | Self::Decode { path, .. } => Some(path),
            _ => None,
        }
    }

    /// An I/O error with the path it concerns.
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
