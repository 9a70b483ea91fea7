//! The session reader on arbitrary session.yaml, poses.csv, scan.csv and truth.yaml: the
//! input is split at its first three NUL bytes into the four files (missing parts: no file).
//! It must answer (a session, or diagnostics) and never panic or hang.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let dir = common::scratch().join("session");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::create_dir_all(dir.join("board"));
    let _ = std::fs::create_dir_all(dir.join("stripe"));
    let _ = std::fs::create_dir_all(dir.join("scan"));
    // A few image files for the CSVs to name (their content is not read here).
    for f in ["board/pose_000.png", "stripe/pose_000.png", "scan/frame_0000.png"] {
        let _ = std::fs::write(dir.join(f), b"");
    }
    let mut parts = data.splitn(4, |&b| b == 0);
    for name in ["session.yaml", "poses.csv", "scan.csv", "truth.yaml"] {
        if let Some(p) = parts.next() {
            let _ = std::fs::write(dir.join(name), p);
        }
    }
    let _ = robocal_core::session::Session::read(&dir);
    let _ = robocal_core::session::truth::Truth::read(&dir.join("truth.yaml"));
});
