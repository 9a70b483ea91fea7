//! The real third-party session in datasets/real passes the reader.

use robocal_acceptance::real_data;
use robocal_core::session::{RobotColumns, Session};

#[test]
fn rct_circlegrid_session_reads() {
    let dir = real_data().join("rct-circlegrid-10x10");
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
    let dir = real_data().join("rct-circlegrid-10x10");
    let path = dir.to_str().expect("utf-8 path");
    assert_eq!(
        crate::robocal(&["calibrate", path]),
        std::process::ExitCode::SUCCESS
    );
    assert_eq!(
        crate::robocal(&["calibrate", path, "--json"]),
        std::process::ExitCode::SUCCESS
    );
    let cal = robocal_acceptance::calibrate(&dir, Default::default()).expect("calibrates");
    let json = robocal_acceptance::json(&cal);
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
    let archive = real_data().join("rct-circlegrid-10x10");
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

#[test]
fn rct_circlegrid_session_refines_x_and_z_against_a_real_robot() {
    use robocal_core::geometry::pose_difference;
    let dir = real_data().join("rct-circlegrid-10x10");
    let session = Session::read(&dir).expect("reads");
    let calibrated = robocal_acceptance::calibrate(&dir, Default::default()).expect("calibrates");
    let cal = &calibrated.calibration;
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
    let xz = cal.refined.hand_eye.as_ref().expect("X, Z");
    let (x, z) = (xz.x, xz.z);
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
