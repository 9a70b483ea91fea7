//! Incremental state: per session, what was hashed, what it was processed with, and which
//! output files it owns. `OUT/_state/sessions/<key>.json`, one file per session (so that
//! shards never share one), written atomically after the session's tables.
//!
//! A session's input hash is BLAKE3 over its files' relative paths and contents. A file whose
//! size and modification time match the previous state keeps its stored hash, so a nightly
//! run reads only what is new.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

pub const FORMAT: &str = "robocal-state/1";

/// One file of a session as last hashed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileHash {
    /// Relative to the session directory, `/`-separated.
    pub path: String,
    pub size: u64,
    pub mtime_ns: i128,
    pub blake3: String,
}

/// What the last run did with a session.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SessionState {
    pub format: String,
    /// The session's directory relative to the archive.
    pub rel: String,
    pub session_id: String,
    pub input_hash: String,
    pub config_hash: String,
    pub robocal_version: String,
    /// `ok` or `failed`.
    pub status: String,
    pub files: Vec<FileHash>,
    /// The table files written for it, relative to the output root.
    pub outputs: Vec<String>,
}

/// A short stable key of a text: the first 16 hex digits of its BLAKE3 hash.
pub fn key(text: &str) -> String {
    blake3::hash(text.as_bytes()).to_hex()[..16].to_string()
}

pub fn path(out: &Path, rel: &str) -> PathBuf {
    out.join("_state")
        .join("sessions")
        .join(format!("{}.json", key(rel)))
}

/// The previous state of a session, if any readable one exists.
pub fn read(path: &Path) -> Option<SessionState> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str::<SessionState>(&text)
        .ok()
        .filter(|s| s.format == FORMAT)
}

pub fn write(path: &Path, state: &SessionState) -> Result<()> {
    let text = serde_json::to_vec_pretty(state)
        .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
    crate::tables::parquet::write_bytes(path, &text)
}

/// Hashes every file under a session directory (sorted), reusing `previous` hashes of files
/// whose size and modification time are unchanged. Returns the files and the input hash.
pub fn hash_session(
    dir: &Path,
    previous: Option<&SessionState>,
) -> Result<(Vec<FileHash>, String)> {
    let mut files = Vec::new();
    collect(dir, dir, &mut files)?;
    files.sort();
    let mut out = Vec::with_capacity(files.len());
    let mut all = blake3::Hasher::new();
    for rel in files {
        let full = dir.join(&rel);
        let meta = std::fs::metadata(&full).map_err(|e| Error::io(&full, e))?;
        let mtime_ns = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos() as i128);
        let size = meta.len();
        let reuse = previous.and_then(|p| {
            p.files
                .iter()
                .find(|f| f.path == rel && f.size == size && f.mtime_ns == mtime_ns)
        });
        let hash = match reuse {
            Some(f) => f.blake3.clone(),
            None => {
                let mut h = blake3::Hasher::new();
                let file = std::fs::File::open(&full).map_err(|e| Error::io(&full, e))?;
                h.update_reader(file).map_err(|e| Error::io(&full, e))?;
                h.finalize().to_hex().to_string()
            }
        };
        all.update(rel.as_bytes());
        all.update(b"\0");
        all.update(hash.as_bytes());
        all.update(b"\n");
        out.push(FileHash {
            path: rel,
            size,
            mtime_ns,
            blake3: hash,
        });
    }
    Ok((out, all.finalize().to_hex().to_string()))
}

fn collect(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let ty = entry.file_type().map_err(|e| Error::io(&path, e))?;
        if ty.is_dir() {
            // A session inside a session is a session of its own.
            if !path.join("session.yaml").is_file() {
                collect(root, &path, out)?;
            }
        } else if ty.is_file() || (ty.is_symlink() && path.is_file()) {
            out.push(super::discover::relative(root, &path));
        }
    }
    Ok(())
}
