//! The real third-party session in datasets/real, and the pose layouts of robocal-session/2 on it and on simulated sessions.

use robocal_acceptance::real_data;
use robocal_core::session::layout::FlangeLayout;
use robocal_core::session::{RobotColumns, Session};

#[test]
fn rct_circlegrid_session_reads() {
    let dir = real_data().join("rct-circlegrid-10x10");
    let s = Session::read(&dir).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        s.robot_columns,
        RobotColumns::Flange(FlangeLayout::QUATERNION_MM)
    );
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

/// `dir` rewritten in every pose layout of robocal-session/2 (quaternion, W,P,R, A,B,C, rotation
/// vector, matrix, each in millimetres and in metres) and calibrated: the largest difference of
/// X and of Z between layouts, relative (translation over its length; rotation in rad), and the
/// same against the session as recorded.
fn spread_over_layouts(dir: &std::path::Path) -> (f64, f64) {
    use robocal_core::geometry::{Iso3, pose_difference};
    use robocal_core::session::write::{PoseRow, poses_csv_in};
    let session = Session::read(dir).expect("reads");
    let solve = |d: &std::path::Path| {
        let c = robocal_acceptance::calibrate(d, Default::default()).expect("calibrates");
        let xz = c.calibration.refined.hand_eye.as_ref().expect("X, Z");
        (xz.x, xz.z)
    };
    let relative = |a: Iso3, b: Iso3| {
        let (dr, dt) = pose_difference(&a, &b);
        (dt / b.translation.vector.norm()).max(dr)
    };
    let recorded = solve(dir);
    let relative_dir = |p: &std::path::Path| {
        p.strip_prefix(dir)
            .expect("inside")
            .to_string_lossy()
            .into_owned()
    };
    let rows: Vec<PoseRow> = session
        .poses
        .iter()
        .map(|p| PoseRow {
            robot: p.robot,
            board_image: relative_dir(&p.board_image),
            stripe_image: p.stripe_image.as_deref().map(relative_dir),
        })
        .collect();
    let work = tempfile::tempdir().expect("tmp");
    let yaml = std::fs::read_to_string(dir.join("session.yaml")).expect("yaml");
    let (mut between, mut to_recorded) = (0.0f64, 0.0f64);
    let mut first = None;
    for layout in FlangeLayout::all() {
        let d = work.path().join(layout.columns().join("-"));
        robocal_acceptance::copy_dir(dir, &d);
        std::fs::write(
            d.join("session.yaml"),
            yaml.replace("robocal-session/1", "robocal-session/2"),
        )
        .expect("yaml");
        std::fs::write(d.join("poses.csv"), poses_csv_in(&rows, layout)).expect("poses");
        let read = Session::read(&d).unwrap_or_else(|e| panic!("{layout:?}: {e}"));
        assert_eq!(read.robot_columns, RobotColumns::Flange(layout));
        let (x, z) = solve(&d);
        let (x0, z0) = *first.get_or_insert((x, z));
        between = between.max(relative(x, x0)).max(relative(z, z0));
        to_recorded = to_recorded
            .max(relative(x, recorded.0))
            .max(relative(z, recorded.1));
        eprintln!(
            "{layout:?}: X {:e}, Z {:e} from the first layout",
            relative(x, x0),
            relative(z, z0)
        );
    }
    (between, to_recorded)
}

/// The real rct session in every pose layout. Its robot is uncalibrated (6.5 mm chain
/// disagreement), so X and Z come from the pose-space fit, whose optimum the solver finds only
/// to about 1e-8 relative: poses that differ by the round-off of 17-digit decimals (1e-16)
/// move X by up to 1.3e-8 relative there (1.6e-6 mm, 3e-7 of its sd; measured, matrix layout),
/// where the joint refinement of a simulated session holds 7e-12 (next test). Held to 1e-7; a
/// convention error would be degrees and millimetres. The recorded file's 12-decimal quaternions are 1e-12 off unit norm
/// and differ from the rewritten ones by that much: 1e-7 too.
#[test]
fn rct_circlegrid_session_gives_the_same_x_and_z_in_every_pose_layout() {
    let (between, to_recorded) = spread_over_layouts(&real_data().join("rct-circlegrid-10x10"));
    assert!(between < 1e-7, "layouts differ by {between:e} relative");
    assert!(
        to_recorded < 1e-7,
        "against the recorded file: {to_recorded:e}"
    );
}

/// A simulated flange session (an accurate robot: X and Z from the joint refinement) in every
/// pose layout: the same X and Z to 1e-9 relative.
#[test]
fn a_simulated_flange_session_gives_the_same_x_and_z_in_every_pose_layout() {
    use robocal_datasets::preset::Cell;
    use robocal_datasets::simulate::{Options, Variant, write_session};
    let work = tempfile::tempdir().expect("tmp");
    let mut opts = Options::new(7);
    opts.variant = Variant::Flange;
    opts.scan_frames = 0;
    opts.poses = 6;
    let dir = write_session(&Cell::preset("paper").expect("preset"), &opts, work.path())
        .expect("simulates");
    let (between, to_recorded) = spread_over_layouts(&dir);
    assert!(between < 1e-9, "layouts differ by {between:e} relative");
    assert!(
        to_recorded < 1e-9,
        "against the recorded file: {to_recorded:e}"
    );
}

/// A simulated flange session with a scan, written by the simulator in KUKA's A,B,C with
/// metres and in the quaternion with millimetres (the same seed: the same images): the same
/// X, Z and sphere, 1e-9 relative. scan.csv goes through the layout too.
#[test]
fn a_scan_session_in_kukas_layout_measures_the_same_sphere() {
    use robocal_core::geometry::pose_difference;
    use robocal_core::session::layout::{LengthUnit, RotationColumns};
    use robocal_datasets::preset::Cell;
    use robocal_datasets::simulate::{Options, Variant, write_session};
    let work = tempfile::tempdir().expect("tmp");
    let cell = Cell::preset("paper").expect("preset");
    let run = |layout: FlangeLayout, station: &str| {
        let mut opts = Options::new(9);
        opts.variant = Variant::Flange;
        opts.poses = 6;
        opts.scan_frames = 12;
        opts.pose_layout = layout;
        opts.station = station.into();
        let dir = write_session(&cell, &opts, work.path()).expect("simulates");
        let s = Session::read(&dir).expect("reads");
        assert_eq!(s.robot_columns, RobotColumns::Flange(layout));
        let c = robocal_acceptance::calibrate(&dir, Default::default()).expect("calibrates");
        let xz = c.calibration.refined.hand_eye.as_ref().expect("X, Z");
        let (x, z) = (xz.x, xz.z);
        let sphere = c
            .scan
            .as_ref()
            .and_then(|s| s.as_deref().ok())
            .expect("a sphere")
            .sphere
            .clone();
        (x, z, sphere)
    };
    let (x0, z0, s0) = run(FlangeLayout::QUATERNION_MM, "quaternion");
    let kuka = FlangeLayout {
        rotation: RotationColumns::Abc,
        unit: LengthUnit::Metre,
    };
    let (x, z, s) = run(kuka, "kuka");
    for (name, a, b) in [("X", x, x0), ("Z", z, z0)] {
        let (dr, dt) = pose_difference(&a, &b);
        let rel = dt / b.translation.vector.norm();
        assert!(rel < 1e-9 && dr < 1e-9, "{name}: {rel:e}, {dr:e} rad");
    }
    let dc = (s.center_mm - s0.center_mm).norm() / s0.center_mm.coords.norm();
    let dd = (s.diameter_mm - s0.diameter_mm).abs() / s0.diameter_mm;
    assert!(
        dc < 1e-9 && dd < 1e-9,
        "sphere: centre {dc:e}, diameter {dd:e}"
    );
}
