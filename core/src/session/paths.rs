//! Paths named inside a session: relative to the session directory, and never leaving it.

use std::path::{Component, Path, PathBuf};

/// Checks a path written in a CSV file and returns it joined to the session directory.
/// `canonical_dir` is the canonicalised session directory (symbolic links resolved).
pub fn check_inside(
    session_dir: &Path,
    canonical_dir: &Path,
    written: &str,
) -> Result<PathBuf, String> {
    if written.is_empty() {
        return Err("empty value; an image path is required".to_string());
    }
    let rel = Path::new(written);
    if rel.is_absolute() || written.starts_with('/') || written.starts_with('\\') || rel.has_root()
    {
        return Err(format!(
            "`{written}` is an absolute path; paths are relative to the session directory"
        ));
    }
    if rel
        .components()
        .any(|c| matches!(c, Component::ParentDir | Component::Prefix(_)))
    {
        return Err(format!(
            "`{written}` has a `..` component; paths must stay inside the session directory"
        ));
    }
    let full = session_dir.join(rel);
    if std::fs::symlink_metadata(&full).is_err() {
        return Err(format!("`{written}` does not exist"));
    }
    let canonical = std::fs::canonicalize(&full)
        .map_err(|_| format!("`{written}` does not exist (a dangling symbolic link?)"))?;
    if !canonical.starts_with(canonical_dir) {
        return Err(format!(
            "`{written}` leaves the session directory through a symbolic link"
        ));
    }
    if !canonical.is_file() {
        return Err(format!("`{written}` is not a file"));
    }
    Ok(full)
}
