//! The output's lock: two runs never write the same output at once.
//!
//! A whole-archive run holds `OUT/.lock` exclusively. A shard's run holds it shared, plus
//! `OUT/.lock.shard-K-of-N` exclusively: the shards of one job array run side by side, a
//! second run of the same shard or a whole-archive run waits or is refused. The locks are
//! advisory `flock`s, released by the kernel when the process ends however it ends (NFSv4 and
//! Lustre carry them across a cluster).

use std::fs::{File, OpenOptions, TryLockError};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::discover::Shard;
use crate::error::{Error, Result};

/// Held locks; dropping them releases.
#[derive(Debug)]
pub struct Held {
    _files: Vec<File>,
}

fn open(path: &Path) -> Result<File> {
    OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(path)
        .map_err(|e| Error::io(path, e))
}

fn take(path: &Path, shared: bool, wait: bool) -> Result<File> {
    let file = open(path)?;
    let got = match (shared, wait) {
        (true, true) => file.lock_shared().map_err(TryLockError::Error),
        (false, true) => file.lock().map_err(TryLockError::Error),
        (true, false) => file.try_lock_shared(),
        (false, false) => file.try_lock(),
    };
    match got {
        Ok(()) => Ok(file),
        Err(TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(path).unwrap_or_default();
            let holder = holder.trim();
            Err(Error::Locked {
                path: path.to_path_buf(),
                message: format!(
                    "another robocal run is writing to this output{}; wait for it, or pass --wait to queue behind it",
                    if holder.is_empty() {
                        String::new()
                    } else {
                        format!(" ({holder})")
                    }
                ),
            })
        }
        Err(TryLockError::Error(e)) => Err(Error::io(path, e)),
    }
}

fn note_holder(file: &mut File, what: &str) {
    let _ = file.set_len(0);
    let _ = writeln!(file, "{what}, pid {}", std::process::id());
}

/// Takes the locks of a run on `out` (created if absent).
pub fn acquire(out: &Path, shard: Option<Shard>, wait: bool) -> Result<Held> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let main: PathBuf = out.join(".lock");
    match shard {
        None => {
            let mut f = take(&main, false, wait)?;
            note_holder(&mut f, "whole-archive run");
            Ok(Held { _files: vec![f] })
        }
        Some(s) => {
            let m = take(&main, true, wait)?;
            let sp = out.join(format!(".lock.shard-{}-of-{}", s.index, s.count));
            let mut f = take(&sp, false, wait)?;
            note_holder(&mut f, &format!("shard {s}"));
            Ok(Held { _files: vec![m, f] })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_run_is_refused_and_shards_coexist() {
        let dir = tempfile::tempdir().expect("tmp");
        let first = acquire(dir.path(), None, false).expect("first");
        let e = acquire(dir.path(), None, false).expect_err("second");
        let m = e.to_string();
        assert!(
            m.contains(".lock")
                && m.contains("another robocal run")
                && m.contains("whole-archive run, pid"),
            "{m}"
        );
        assert!(acquire(dir.path(), Some(Shard { index: 0, count: 2 }), false).is_err());
        drop(first);
        let a = acquire(dir.path(), Some(Shard { index: 0, count: 2 }), false).expect("shard 0");
        let b = acquire(dir.path(), Some(Shard { index: 1, count: 2 }), false).expect("shard 1");
        assert!(acquire(dir.path(), Some(Shard { index: 1, count: 2 }), false).is_err());
        assert!(acquire(dir.path(), None, false).is_err());
        drop((a, b));
        acquire(dir.path(), None, false).expect("free again");
    }
}
