//! The real eye-in-hand session ../shared/datasets/rct-circlegrid-10x10: a cluttered scene,
//! a consumer camera, flange poses from a real robot.

use std::path::PathBuf;

use robocal_stages::circles::{self, Circle};
use robocal_stages::decode;
use robocal_stages::session::Session;

pub fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/datasets/rct-circlegrid-10x10")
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

#[test]
fn rct_calibrates() {
    use robocal_stages::calibrate::{Params, calibrate};
    use robocal_stages::geometry::pose_difference;
    let session = Session::read(&dir()).expect("reads");
    let cal = calibrate(&session, &Params::default()).expect("calibrates");
    let k = cal.camera().intrinsics;
    let d = cal.camera().distortion;
    let k0 = cal.camera_alone.camera.intrinsics;
    eprintln!(
        "rct joint: fu {:.3} fv {:.3} u0 {:.3} v0 {:.3} k {:?} rms {:.4}; alone: fu {:.3} fv {:.3} u0 {:.3} v0 {:.3} rms {:.4}",
        k.fu,
        k.fv,
        k.u0,
        k.v0,
        d,
        cal.refined.rms_px,
        k0.fu,
        k0.fv,
        k0.u0,
        k0.v0,
        cal.camera_alone.rms_px
    );
    let (lx, lz) = cal.linear.expect("robot session");
    assert!(
        cal.robot_inaccurate,
        "a real robot without kinematic calibration"
    );
    let (x, z) = (
        cal.refined.hand_eye.expect("X"),
        cal.refined.robot_world.expect("Z"),
    );
    let robot: Vec<_> = session
        .poses
        .iter()
        .map(|p| {
            session
                .pose_base_flange(p.robot.as_ref().expect("robot"))
                .expect("flange")
        })
        .collect();
    let (mut lin, mut fin) = (Vec::new(), Vec::new());
    for (p, t) in cal.poses.iter().zip(&robot) {
        let own = p.own_pose_cam_world.expect("used");
        let a_lin = lx.inverse() * t.inverse() * lz;
        let a_fin = x.inverse() * t.inverse() * z;
        lin.push(pose_difference(&own, &a_lin));

        fin.push(pose_difference(&own, &a_fin));
    }
    let rms = |v: &[(f64, f64)]| (v.iter().map(|d| d.1 * d.1).sum::<f64>() / v.len() as f64).sqrt();
    let rms_deg = |v: &[(f64, f64)]| {
        (v.iter().map(|d| d.0 * d.0).sum::<f64>() / v.len() as f64)
            .sqrt()
            .to_degrees()
    };
    eprintln!(
        "chain vs own A_i: linear {:.3} mm {:.3}°, refined {:.3} mm {:.3}°; X {:?} Z {:?}",
        rms(&lin),
        rms_deg(&lin),
        rms(&fin),
        rms_deg(&fin),
        x,
        z
    );
    eprintln!("warnings: {:?}", cal.warnings);
    // Published upstream (pinhole, no distortion): 542.324, 543.515, 320.474, 226.039.
    // Our model has distortion, which trades with the focal length and principal point by a
    // pixel or so on a consumer lens: 2 px, as the issue states.
    assert!((k0.fu - 542.324).abs() < 2.0, "fu {}", k0.fu);
    assert!((k0.fv - 543.515).abs() < 2.0, "fv {}", k0.fv);
    assert!((k0.u0 - 320.474).abs() < 2.0, "u0 {}", k0.u0);
    assert!((k0.v0 - 226.039).abs() < 2.0, "v0 {}", k0.v0);
    // Refining X and Z on the images must bring the chain closer to each view's own pose
    // than the linear solution does.
    assert!(
        rms(&fin) < rms(&lin),
        "refined {} mm vs linear {} mm",
        rms(&fin),
        rms(&lin)
    );
    // The robot's own errors, not the solver, set the floor: millimetres, not the tens of
    // millimetres a wrong labelling or pitch gives (see the dataset's README).
    assert!(
        rms(&fin) < 10.0,
        "refined chain disagreement {} mm",
        rms(&fin)
    );
}
