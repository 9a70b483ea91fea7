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
