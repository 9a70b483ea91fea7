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
