//! The stages' one error type: the core's errors (bad input files, undistortion, inverse
//! kinematics), and what a stage, the wiring of its node or a user's command can add.

use std::path::Path;

/// Errors of the calibration stages.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An input file, the camera model or a core solver refused (robocal-core's error, as it is).
    #[error(transparent)]
    Core(#[from] robocal_core::Error),
    /// A stage's input cannot determine what it estimates.
    #[error("{stage}: {reason}")]
    Degenerate { stage: &'static str, reason: String },
    /// A node's params do not fit its kind (the pipeline checks them when it plans a graph;
    /// this guards a config edited between the two).
    #[error("{kind}: params: {message}")]
    Params { kind: &'static str, message: String },
    /// A node's input is absent or of another type than its kind declares: a bug of the
    /// runner (it runs a node only with its required inputs, of the types the plan checked).
    #[error(
        "{kind}: input `{port}` is missing or of the wrong type (a bug in robocal, please report it)"
    )]
    Wiring {
        kind: &'static str,
        port: &'static str,
    },
    /// A user's command (stage `external`) could not be run, failed or broke the protocol.
    #[error("external: `{command}`: {reason}")]
    External { command: String, reason: String },
}

impl Error {
    /// The file to blame, where one is.
    pub fn file(&self) -> Option<&Path> {
        match self {
            Self::Core(e) => e.file(),
            _ => None,
        }
    }
}

/// `Result` with this crate's [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
