//! Paths the acceptance tests share: the repository root and its real third-party data.

use std::path::PathBuf;

/// The repository root (the workspace directory).
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `datasets/real` in the repository: the real third-party recordings (each with its licence;
/// datasets/real/README.md).
pub fn real_data() -> PathBuf {
    repo_root().join("datasets").join("real")
}

/// Copies a directory tree (files and directories; what a session holds).
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read dir") {
        let e = e.expect("entry");
        let target = to.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).expect("copy");
        }
    }
}

/// Every file under `dir` (relative path, `/`-separated) with its bytes, in path order.
pub fn tree(dir: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    fn walk(
        root: &std::path::Path,
        d: &std::path::Path,
        out: &mut std::collections::BTreeMap<String, Vec<u8>>,
    ) {
        let Ok(entries) = std::fs::read_dir(d) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p
                    .strip_prefix(root)
                    .expect("inside")
                    .to_string_lossy()
                    .replace('\\', "/");
                out.insert(rel, std::fs::read(&p).expect("read"));
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// A session calibrated through the embedded nightly graph with the command line's overrides,
/// as `robocal calibrate` does it; the failure names the stage.
pub fn calibrate(
    dir: &std::path::Path,
    overrides: robocal::calibrate::Overrides,
) -> Result<robocal::calibrate::Calibrated, robocal::exec::Failure> {
    let session = robocal_core::session::Session::read(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let (_, plan) = robocal::calibrate::plan(None, &overrides).expect("the embedded graph plans");
    robocal::calibrate::run(&plan, &session)
}

/// The JSON document `robocal calibrate --json` prints for a calibrated session.
pub fn json(c: &robocal::calibrate::Calibrated) -> serde_json::Value {
    robocal::report::json(
        &c.calibration,
        c.scan
            .as_ref()
            .map(|s| s.as_deref().map_err(String::as_str)),
    )
}
