//! The run against hostile storage: a full disk while the tables are written, a read-only
//! output directory, a read-only archive. Each fails cleanly (or, for the archive, works), and
//! the tables of earlier runs survive whole. These tests mount a small tmpfs and read-only bind
//! mounts, so they need root, as CI has; without it they fail and say so.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use robocal_acceptance::{copy_dir, tree};

use crate::pipeline::{archive, frame, nightly_without_drift};
use crate::run_in_process;

/// A mount that is undone when dropped (also when the test panics).
struct Mount(PathBuf);

/// `mount ARGS… AT`, which must succeed.
fn mount(args: &[&str], at: &Path) {
    let o = Command::new("mount")
        .args(args)
        .arg(at)
        .output()
        .expect("run mount");
    assert!(
        o.status.success(),
        "this test needs to mount ({args:?} at {}), which needs root: {}",
        at.display(),
        String::from_utf8_lossy(&o.stderr)
    );
}

impl Mount {
    fn run(args: &[&str], at: &Path) -> Self {
        std::fs::create_dir_all(at).expect("mount point");
        mount(args, at);
        Mount(at.to_path_buf())
    }

    /// A tmpfs of `kib` KiB at `at`.
    fn tmpfs(at: &Path, kib: u64) -> Self {
        Self::run(&["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"], at)
    }

    /// `src` seen read-only at `at`.
    fn read_only(src: &Path, at: &Path) -> Self {
        let m = Self::run(&["--bind", src.to_str().expect("utf-8")], at);
        mount(&["-o", "remount,bind,ro"], at);
        m
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// The table files (the runs table excepted), with their bytes.
fn tables(out: &Path) -> BTreeMap<String, Vec<u8>> {
    tree(out)
        .into_iter()
        .filter(|(k, _)| k.ends_with(".parquet") && !k.starts_with("runs/"))
        .collect()
}

/// Two good nights of the shared archive, and their tables from a first run.
fn two_nights(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let arch = dir.join("archive");
    for night in ["2026-10-05", "2026-10-06"] {
        copy_dir(&archive().join(night), &arch.join(night));
    }
    let config = nightly_without_drift(dir);
    let out = dir.join("first");
    assert_eq!(run_in_process(&config, &arch, &out, &[]), ExitCode::SUCCESS);
    (arch, out, config)
}

#[test]
fn a_full_disk_fails_the_run_cleanly_and_keeps_the_earlier_tables() {
    let work = tempfile::tempdir().expect("tmp");
    let (arch, first, config) = two_nights(work.path());
    let out = work.path().join("full");
    let _m = Mount::tmpfs(&out, 4096);
    copy_dir(&first, &out);
    let before = tables(&out);
    assert_eq!(before.len(), 6, "two sessions, three tables");
    // Fill what is left of the 4 MiB.
    let filler = out.join("filler");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&filler).expect("filler");
        let block = vec![0u8; 64 * 1024];
        while f.write_all(&block).is_ok() {}
        let _ = f.sync_all();
    }
    let code = run_in_process(&config, &arch, &out, &["--force"]);
    assert_ne!(code, ExitCode::SUCCESS, "a full disk cannot be a success");
    // Every table file from before is there, byte for byte, and readable; no temporaries.
    assert_eq!(tables(&out), before, "the earlier tables survive whole");
    for t in ["calibrations", "poses", "spheres"] {
        assert_eq!(frame(&out, t).height(), if t == "poses" { 10 } else { 2 });
    }
    assert!(
        tree(&out).keys().all(|k| !k.contains(".tmp-")),
        "no temporaries left: {:?}",
        tree(&out).keys().collect::<Vec<_>>()
    );
    // With room again, the same run succeeds.
    std::fs::remove_file(&filler).expect("remove filler");
    assert_eq!(
        run_in_process(&config, &arch, &out, &["--force"]),
        ExitCode::SUCCESS
    );
    assert_eq!(frame(&out, "calibrations").height(), 2);
}

#[test]
fn a_read_only_output_refuses_the_run_and_keeps_the_tables() {
    let work = tempfile::tempdir().expect("tmp");
    let (arch, first, config) = two_nights(work.path());
    let out = work.path().join("ro");
    let before = tables(&first);
    let _m = Mount::read_only(&first, &out);
    let o = Command::new(env!("CARGO_BIN_EXE_robocal-under-test"))
        .arg("run")
        .arg(&config)
        .arg("--archive")
        .arg(&arch)
        .arg("--out")
        .arg(&out)
        .arg("--force")
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&out.display().to_string()) && err.contains("Read-only file system"),
        "the message names the output and why: {err}"
    );
    assert_eq!(tables(&out), before);
}

#[test]
fn a_read_only_archive_is_read_as_any_other() {
    // The archive is only ever read: mounted read-only, the run succeeds and gives the same
    // tables as from a writable copy.
    let work = tempfile::tempdir().expect("tmp");
    let (arch, first, config) = two_nights(work.path());
    let ro = work.path().join("archive-ro");
    let _m = Mount::read_only(&arch, &ro);
    let out = work.path().join("out");
    assert_eq!(run_in_process(&config, &ro, &out, &[]), ExitCode::SUCCESS);
    assert_eq!(
        tables(&out),
        tables(&first),
        "the same tables, byte for byte"
    );
}
