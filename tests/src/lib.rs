//! Paths the acceptance tests share: the repository root and `../shared` beside it.

use std::path::PathBuf;

/// The repository root (the workspace directory).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `../shared` from the repository root: the session format and the real third-party data.
pub fn shared() -> PathBuf {
    repo_root().join("..").join("shared")
}
