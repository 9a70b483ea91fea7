//! The real third-party session in ../shared passes the reader.

use robocal_acceptance::shared;
use robocal_stages::session::{RobotColumns, Session};

#[test]
fn rct_circlegrid_session_reads() {
    let dir = shared().join("datasets/rct-circlegrid-10x10");
    let s = Session::read(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(s.robot_columns, RobotColumns::Flange);
    assert_eq!(s.poses.len(), 15);
    assert_eq!((s.meta.width, s.meta.height), (640, 480));
    assert_eq!(
        s.meta.target.markers.as_ref().map(|m| m.cells.clone()),
        Some(vec![[0, 0]])
    );
}

#[test]
fn rct_circlegrid_session_calibrates_from_the_command_line() {
    let dir = shared().join("datasets/rct-circlegrid-10x10");
    let path = dir.to_str().expect("utf-8 path");
    assert_eq!(
        crate::robocal(&["calibrate", path]),
        std::process::ExitCode::SUCCESS
    );
    assert_eq!(
        crate::robocal(&["calibrate", path, "--json"]),
        std::process::ExitCode::SUCCESS
    );
    let cal = robocal_stages::calibrate::calibrate(
        &Session::read(&dir).expect("reads"),
        &Default::default(),
    )
    .expect("calibrates");
    let json = robocal::report::json(&cal);
    // Flange poses and board images only: camera, X and Z, no laser plane, no sphere.
    assert!(json.get("hand_eye").is_some() && json.get("robot_world").is_some());
    assert!(json.get("laser_plane").is_none() && json.get("sphere").is_none());
    assert_eq!(json["robot_inaccurate"], true);
    assert_eq!(json["poses"].as_array().map(Vec::len), Some(15));
}

#[test]
fn rct_circlegrid_session_runs_through_the_nightly_pipeline() {
    use polars::prelude::*;
    // The real session as a one-session archive; the archive is only read.
    let archive = shared().join("datasets/rct-circlegrid-10x10");
    let out = tempfile::tempdir().expect("tmp");
    let config = robocal_acceptance::repo_root().join("configs/nightly.yaml");
    assert_eq!(
        crate::robocal(&[
            "run",
            config.to_str().expect("utf-8"),
            "--archive",
            archive.to_str().expect("utf-8"),
            "--out",
            out.path().to_str().expect("utf-8"),
        ]),
        std::process::ExitCode::SUCCESS
    );
    let dir = out.path().join("calibrations");
    let cal = LazyFrame::scan_parquet(
        PlRefPath::new(dir.to_str().expect("utf-8")),
        ScanArgsParquet::default(),
    )
    .and_then(LazyFrame::collect)
    .expect("polars reads calibrations");
    assert_eq!(cal.height(), 1);
    let get = |c: &str| {
        cal.column(c)
            .and_then(|s| s.f64().map(|a| a.get(0)))
            .expect(c)
            .expect(c)
    };
    // The same camera as `robocal calibrate` (docs/calibration.md: fu 540.71, fv 542.23 px),
    // within 0.01 px: the pipeline runs the same stage functions.
    assert!((get("fu_px") - 540.71).abs() < 0.01, "fu {}", get("fu_px"));
    assert!((get("fv_px") - 542.23).abs() < 0.01, "fv {}", get("fv_px"));
    let inaccurate = cal
        .column("robot_inaccurate")
        .and_then(|c| c.bool().map(|b| b.get(0)))
        .expect("robot_inaccurate");
    assert_eq!(inaccurate, Some(true));
    let poses = out.path().join("poses");
    assert!(poses.exists() && !out.path().join("spheres").exists());
}
