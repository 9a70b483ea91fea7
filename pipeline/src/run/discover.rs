//! Finding the sessions of an archive, choosing a shard's share, and `--sessions` globs.
//!
//! Every directory holding a `session.yaml` is a session (docs/session-format.md); the walk does
//! not descend into a session, nor into hidden directories (a writer's temporaries), nor
//! follow symbolic links to directories, and lists sessions in path order so that every run
//! sees them in the same order.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// A session directory of the archive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Found {
    pub dir: PathBuf,
    /// Relative to the archive, `/`-separated: the session's stable name in the output.
    pub rel: String,
}

/// Every session under `archive`, in path order.
pub fn sessions(archive: &Path) -> Result<Vec<Found>> {
    let meta = std::fs::metadata(archive).map_err(|e| Error::io(archive, e))?;
    if !meta.is_dir() {
        return Err(Error::Invalid(format!(
            "{}: the archive is not a directory",
            archive.display()
        )));
    }
    let mut out = Vec::new();
    walk(archive, archive, &mut out)?;
    out.sort_by(|a, b| a.rel.cmp(&b.rel));
    Ok(out)
}

fn walk(archive: &Path, dir: &Path, out: &mut Vec<Found>) -> Result<()> {
    if dir.join("session.yaml").is_file() {
        let rel = relative(archive, dir);
        out.push(Found {
            dir: dir.to_path_buf(),
            rel: if rel.is_empty() { ".".into() } else { rel },
        });
        return Ok(());
    }
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| Error::io(dir, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        // Hidden directories are a writer's temporaries (the simulator renames a session
        // into place when it is whole), never sessions.
        .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
        .map(|e| e.path())
        .collect();
    entries.sort();
    for e in entries {
        walk(archive, &e, out)?;
    }
    Ok(())
}

/// `path` relative to `root`, `/`-separated whatever the platform: a stable name.
pub fn relative(root: &Path, path: &Path) -> String {
    path.strip_prefix(root)
        .unwrap_or(path)
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// One shard of n: `index` in `0..count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Shard {
    /// `k/n`, k from 0.
    pub fn parse(text: &str) -> Result<Self, String> {
        let (k, n) = text
            .split_once('/')
            .ok_or_else(|| format!("`{text}`: a shard is `k/n`, k from 0 to n − 1"))?;
        let k: u64 = k
            .trim()
            .parse()
            .map_err(|_| format!("`{text}`: `{k}` is not a shard number"))?;
        let n: u64 = n
            .trim()
            .parse()
            .map_err(|_| format!("`{text}`: `{n}` is not a shard count"))?;
        if n == 0 || k >= n {
            return Err(format!(
                "`{text}`: the shard index must be in 0..{n} (k from 0 to n − 1)"
            ));
        }
        Ok(Self { index: k, count: n })
    }

    /// From a job array's environment: Slurm's `SLURM_ARRAY_TASK_ID` and
    /// `SLURM_ARRAY_TASK_COUNT` (offset by `SLURM_ARRAY_TASK_MIN`, so `--array=1-8` works), or
    /// a Kubernetes Indexed Job's `JOB_COMPLETION_INDEX` with `ROBOCAL_SHARDS` (the Job's
    /// `completions`). `Ok(None)` outside a job array.
    pub fn from_env(env: &dyn Fn(&str) -> Option<String>) -> Result<Option<Self>, String> {
        let num = |name: &str| -> Result<Option<u64>, String> {
            match env(name) {
                None => Ok(None),
                Some(v) => v
                    .trim()
                    .parse()
                    .map(Some)
                    .map_err(|_| format!("${name} = `{v}` is not a number")),
            }
        };
        if let (Some(id), Some(count)) =
            (num("SLURM_ARRAY_TASK_ID")?, num("SLURM_ARRAY_TASK_COUNT")?)
        {
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let index = id
                .checked_sub(min)
                .ok_or("SLURM_ARRAY_TASK_ID < SLURM_ARRAY_TASK_MIN")?;
            return Self::parse(&format!("{index}/{count}")).map(Some);
        }
        if let Some(index) = num("JOB_COMPLETION_INDEX")? {
            let count = num("ROBOCAL_SHARDS")?.ok_or(
                "JOB_COMPLETION_INDEX is set but ROBOCAL_SHARDS (the Job's completions) is not",
            )?;
            return Self::parse(&format!("{index}/{count}")).map(Some);
        }
        Ok(None)
    }

    /// Whether the session of this id falls in this shard: a stable hash (BLAKE3) of the id.
    pub fn takes(&self, session_id: &str) -> bool {
        let h = blake3::hash(session_id.as_bytes());
        let mut b = [0u8; 8];
        b.copy_from_slice(&h.as_bytes()[..8]);
        u64::from_le_bytes(b) % self.count == self.index
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// A shell-style glob: `*` any run of characters, `?` one character, the rest literal.
pub fn glob_match(pattern: &str, text: &str) -> bool {
    let p: Vec<char> = pattern.chars().collect();
    let t: Vec<char> = text.chars().collect();
    let (mut i, mut j) = (0usize, 0usize);
    let (mut star, mut mark) = (None::<usize>, 0usize);
    while j < t.len() {
        if i < p.len() && (p[i] == '?' || p[i] == t[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some(i);
            mark = j;
            i += 1;
        } else if let Some(s) = star {
            i = s + 1;
            mark += 1;
            j = mark;
        } else {
            return false;
        }
    }
    while i < p.len() && p[i] == '*' {
        i += 1;
    }
    i == p.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs() {
        assert!(glob_match("cell-7-*", "cell-7-2026-12-01T0030"));
        assert!(glob_match("2026-12-0?/*", "2026-12-01/cell"));
        assert!(!glob_match("cell-8-*", "cell-7-2026"));
        assert!(glob_match("*", ""));
        assert!(glob_match("a*b*c", "axxbyyc"));
        assert!(!glob_match("a*b*c", "axxbyy"));
    }

    #[test]
    fn shards_partition_and_parse() {
        let ids: Vec<String> = (0..200).map(|i| format!("s-{i}")).collect();
        let n = 3;
        for id in &ids {
            let takers = (0..n)
                .filter(|&k| Shard { index: k, count: n }.takes(id))
                .count();
            assert_eq!(takers, 1, "{id}");
        }
        assert_eq!(Shard::parse("2/4"), Ok(Shard { index: 2, count: 4 }));
        assert!(Shard::parse("4/4").is_err());
        assert!(Shard::parse("1").is_err());
        let env = |vars: &'static [(&'static str, &'static str)]| {
            move |k: &str| {
                vars.iter()
                    .find(|(n, _)| *n == k)
                    .map(|(_, v)| v.to_string())
            }
        };
        assert_eq!(
            Shard::from_env(&env(&[
                ("SLURM_ARRAY_TASK_ID", "3"),
                ("SLURM_ARRAY_TASK_COUNT", "4"),
                ("SLURM_ARRAY_TASK_MIN", "1")
            ])),
            Ok(Some(Shard { index: 2, count: 4 }))
        );
        assert_eq!(
            Shard::from_env(&env(&[
                ("JOB_COMPLETION_INDEX", "0"),
                ("ROBOCAL_SHARDS", "2")
            ])),
            Ok(Some(Shard { index: 0, count: 2 }))
        );
        assert!(Shard::from_env(&env(&[("JOB_COMPLETION_INDEX", "0")])).is_err());
        assert_eq!(Shard::from_env(&env(&[])), Ok(None));
    }
}
