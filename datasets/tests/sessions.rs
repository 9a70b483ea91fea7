//! Simulated sessions against the session format and its reader, and scenarios.

use std::path::Path;

use robocal_core::session::layout::FlangeLayout;
use robocal_core::session::truth::Truth;
use robocal_core::session::{RobotColumns, RobotPose, Session};
use robocal_datasets::preset::Cell;
use robocal_datasets::scenario::Scenario;
use robocal_datasets::simulate::{Options, Variant, write_session};

fn small(seed: u64, variant: Variant) -> Options {
    let mut o = Options::new(seed);
    o.poses = 4;
    o.scan_frames = 3;
    o.variant = variant;
    o
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for sub in ["", "board", "stripe", "scan"] {
        let d = dir.join(sub);
        let Ok(rd) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in rd.flatten() {
            if e.path().is_file() {
                out.push((
                    format!("{sub}/{}", e.file_name().to_string_lossy()),
                    std::fs::read(e.path()).expect("read"),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn joint_sessions_pass_the_reader_and_agree_with_truth() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cell = Cell::preset("paper").expect("preset");
    let mut opts = small(3, Variant::Joints);
    opts.theta0_error_deg = [0.01, -0.02, 0.03, 0.0, 0.01, -0.01];
    let dir = write_session(&cell, &opts, tmp.path()).expect("simulate");
    assert_eq!(
        dir,
        tmp.path().join("2026-12-01").join("cell-1-2026-12-01T0200")
    );
    let s = Session::read(&dir).expect("the simulator's session passes the reader");
    assert_eq!(s.robot_columns, RobotColumns::Joints);
    assert_eq!((s.poses.len(), s.scan.as_ref().map(Vec::len)), (4, Some(3)));
    let truth = Truth::read(&dir.join("truth.yaml")).expect("truth passes its reader");
    let (x, z) = (truth.hand_eye.expect("X"), truth.robot_world.expect("Z"));
    // With the true θ0 (written + error), Z = T_i·X·A_i must put the camera in front of the
    // board: camera centre z_w < 0 (docs/session-format.md: no mirrored boards).
    let chain = s.meta.robot.as_ref().and_then(|r| r.dh).expect("dh");
    let chain_true = chain.with_theta0_offsets(&truth.theta0_error_deg.expect("theta0"));
    for p in &s.poses {
        let Some(RobotPose::Joints(q)) = p.robot else {
            panic!("joints")
        };
        let pose_cam_world = (z.inverse() * chain_true.pose_base_flange(&q) * x).inverse();
        let c_w = pose_cam_world.inverse().translation.vector;
        assert!(
            c_w.z < -50.0,
            "pose {}: camera centre z_w = {:.1} mm",
            p.index,
            c_w.z
        );
    }
    let sphere = truth.sphere.expect("sphere");
    // The true ball lies within the certificate's uncertainty of its certified size.
    assert!(
        (sphere.diameter_mm - 44.8614).abs() <= 0.0005 + 1e-12,
        "diameter {}",
        sphere.diameter_mm
    );
}

#[test]
fn flange_and_bench_variants_and_16_bit_pass_the_reader() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cell = Cell::preset("wide").expect("preset");
    let mut o = small(4, Variant::Flange);
    o.bits = 16;
    o.station = "cell-9".into();
    let s = Session::read(&write_session(&cell, &o, tmp.path()).expect("flange"))
        .expect("flange session reads");
    assert_eq!(
        s.robot_columns,
        RobotColumns::Flange(FlangeLayout::QUATERNION_MM)
    );
    assert!(s.meta.robot.as_ref().is_some_and(|r| r.dh.is_none()));
    let png = std::fs::read(&s.poses[0].board_image).expect("png");
    // PNG IHDR: bit depth at byte 24.
    assert_eq!(png[24], 16, "16-bit PNG");

    let mut b = small(5, Variant::Bench);
    b.station = "bench-1".into();
    let dir = write_session(&cell, &b, tmp.path()).expect("bench");
    let s = Session::read(&dir).expect("bench session reads");
    assert_eq!(s.robot_columns, RobotColumns::None);
    assert!(s.scan.is_none() && s.meta.robot.is_none());
    let truth = Truth::read(&dir.join("truth.yaml")).expect("truth");
    assert!(truth.hand_eye.is_none() && truth.sphere.is_none() && truth.laser_plane.is_some());
}

#[test]
fn a_seed_gives_the_same_bytes_and_another_seed_does_not() {
    let cell = Cell::preset("paper").expect("preset");
    let mut o = small(9, Variant::Joints);
    o.scan_frames = 0;
    o.poses = 3;
    let (a, b, c) = (
        tempfile::tempdir().expect("a"),
        tempfile::tempdir().expect("b"),
        tempfile::tempdir().expect("c"),
    );
    let fa = files(&write_session(&cell, &o, a.path()).expect("a"));
    let fb = files(&write_session(&cell, &o, b.path()).expect("b"));
    o.seed = 10;
    let fc = files(&write_session(&cell, &o, c.path()).expect("c"));
    assert!(fa == fb, "same seed, different output");
    assert!(fa != fc, "different seeds, same output");
}

#[test]
fn scenario_applies_drift_on_the_stated_nights() {
    let text = "\
preset: paper
station: cell-2
sensor: ls-07
start: 2026-11-01T02:00:00Z
nights: 30
drift:
  - {param: hand_eye_t_mm, value: [0.3, 0, 0], profile: step, night: 12}
  - {param: laser_plane_rot_deg, value: [0, 0.001, 0], profile: linear}
";
    let sc = Scenario::parse(Path::new("t.yaml"), text).expect("valid scenario");
    let (c0, o0) = sc.night(0).expect("night 0");
    let (c11, _) = sc.night(11).expect("night 11");
    let (c12, o12) = sc.night(12).expect("night 12");
    assert_eq!(o0.recorded_at.text, "2026-11-01T02:00:00Z");
    assert_eq!(o12.recorded_at.text, "2026-11-13T02:00:00Z");
    let dx = |c: &Cell| c.hand_eye.translation.vector.x - c0.hand_eye.translation.vector.x;
    assert!(
        dx(&c11).abs() < 1e-12 && (dx(&c12) - 0.3).abs() < 1e-12,
        "step in X on night 12"
    );
    let tilt = c0
        .laser_plane
        .normal
        .angle(&c12.laser_plane.normal)
        .to_degrees();
    // 0.001°/night × 12 nights, about an axis perpendicular enough to the normal (0.78 of it).
    assert!(
        (tilt - 0.012 * (1.0 - 0.0492f64.powi(2)).sqrt()).abs() < 2e-4,
        "tilt {tilt}°"
    );
    assert_ne!(o0.seed, o12.seed);

    let bad = text.replace("profile: step, night: 12", "profile: step, nigth: 12");
    let err = Scenario::parse(Path::new("t.yaml"), &bad)
        .expect_err("unknown key")
        .to_string();
    assert!(
        err.starts_with("t.yaml: ") && err.contains("nigth") && err.contains("line 7 column 63"),
        "{err}"
    );
}
