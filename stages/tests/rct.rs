//! The real eye-in-hand session datasets/real/rct-circlegrid-10x10: a cluttered scene,
//! a consumer camera, flange poses from a real robot.

use std::path::PathBuf;

use robocal_core::decode;
use robocal_core::session::Session;
use robocal_stages::circles::{self, Circle};

pub fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../datasets/real/rct-circlegrid-10x10")
}

pub fn detect_all() -> (Session, Vec<Result<Vec<Circle>, String>>) {
    let session = Session::read(&dir()).expect("the rct session reads");
    let found = session
        .poses
        .iter()
        .map(|p| {
            let img = decode::decode(
                &p.board_image,
                session.meta.width,
                session.meta.height,
                &decode::Params::default(),
            )
            .expect("decodes");
            circles::detect(
                &img.image,
                &session.meta.target,
                &circles::Params::default(),
            )
        })
        .collect();
    (session, found)
}

#[test]
fn every_view_is_detected_and_labelled() {
    let (session, found) = detect_all();
    for (p, f) in session.poses.iter().zip(&found) {
        match f {
            Ok(c) => {
                let marker = c.iter().find(|c| (c.row, c.col) == (0, 0)).map(|c| c.pixel);
                eprintln!(
                    "pose {}: {} circles, marker at {:?}",
                    p.index,
                    c.len(),
                    marker
                );
            }
            Err(e) => eprintln!("pose {}: {e}", p.index),
        }
    }
    assert!(
        found
            .iter()
            .all(|f| f.as_ref().is_ok_and(|c| c.len() >= 99))
    );
}
