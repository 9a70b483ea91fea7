//! Boards without markers (robocal-session/2): the grid's labels are known up to its
//! symmetry; a bench session needs nothing more, a robot session resolves it from the robot.

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use robocal::calibrate::Overrides;
use robocal_acceptance::calibrate;
use robocal_core::geometry::{Iso3, pose_difference};
use robocal_core::session::Session;
use robocal_core::session::truth::Truth;
use robocal_datasets::preset::Cell;
use robocal_datasets::simulate::{Options, Variant, write_session};

/// The preset's cell with a board whose circles are all alike (no markers).
fn bare_cell(preset: &str) -> Cell {
    let mut cell = Cell::preset(preset).expect("preset");
    cell.target.markers = None;
    cell
}

/// The 180° turn of a rows × cols grid about its centre (world → world).
fn half_turn(rows: u32, cols: u32, pitch_mm: f64) -> Iso3 {
    let c = Vector3::new(
        f64::from(cols - 1) * pitch_mm / 2.0,
        f64::from(rows - 1) * pitch_mm / 2.0,
        0.0,
    );
    Translation3::from(c)
        * Iso3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI),
        )
        * Translation3::from(-c)
}

/// The same robot session (poses, optics, noise seed) on a board with markers and on one
/// without: the marker-less one gives the X of the other, and its Z up to the grid's half turn
/// (which corner is circle (0, 0) is a choice without markers). The labelling itself: every
/// view's own pose equals the marker session's, turned by that one global half turn, within
/// 0.01° (a view labelled the other way is 180° off). X and Z are not bit for bit the same: the
/// images differ in the marker circles, which on `wide` are four of ten millimetres, a good
/// part of the information (measured: `paper` X 0.84 sd and `wide` Z ~2 sd apart from the
/// marker session's, each session within 2.1 sd of the truth). So X and Z are held to 4 sd of
/// the truth, and the labelling is what is compared.
#[test]
fn a_robot_session_without_markers_resolves_the_labels_from_the_robot() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for (preset, seed) in [("paper", 51), ("wide", 52)] {
        let mut opts = Options::new(seed);
        opts.scan_frames = 0;
        opts.poses = 10;
        opts.station = format!("{preset}-markers");
        let cell = Cell::preset(preset).expect("preset");
        let dir = write_session(&cell, &opts, tmp.path()).expect("simulates");
        opts.station = format!("{preset}-bare");
        let bare = write_session(&bare_cell(preset), &opts, tmp.path()).expect("simulates");
        let meta = Session::read(&bare).expect("reads").meta;
        assert!(meta.target.markers.is_none() && meta.format_version == 2);
        let with = calibrate(&dir, Overrides::default()).expect("with markers");
        let without = calibrate(&bare, Overrides::default()).expect("without markers");
        let (a, b) = (&with.calibration, &without.calibration);
        let used = |c: &robocal_stages::vocab::Calibration| {
            c.poses.iter().filter(|p| p.rejected.is_none()).count()
        };
        assert_eq!(used(a), used(b), "{preset}: every view labelled and used");
        let s = {
            let t = &meta.target;
            half_turn(t.rows, t.cols, t.pitch_mm)
        };
        let own = |c: &robocal_stages::vocab::Calibration| -> Vec<Iso3> {
            c.poses.iter().filter_map(|p| p.pose_cam_world).collect()
        };
        let turn_of = |k: usize| {
            let (pa, pb) = (own(a), own(b));
            [Iso3::identity(), s].iter().position(|s| {
                pose_difference(&pb[k], &(pa[k] * s.inverse())).0 < 1e-2f64.to_radians()
            })
        };
        let turns: Vec<Option<usize>> = (0..used(a)).map(turn_of).collect();
        assert!(
            turns.iter().all(|t| t.is_some() && *t == turns[0]),
            "{preset}: each view's labelling against the marker session's: {turns:?}"
        );
        let ha = a.refined.hand_eye.as_ref().expect("X, Z");
        let hb = b.refined.hand_eye.as_ref().expect("X, Z");
        let sd_rot = |s: &[f64; 6]| s[..3].iter().fold(0.0f64, |m, x| m.max(*x));
        let sd_t = |s: &[f64; 6]| s[3..].iter().fold(0.0f64, |m, x| m.max(*x));
        let truth = Truth::read(&dir.join("truth.yaml")).expect("truth");
        let tx = truth.hand_eye.expect("X truth");
        let tz = truth.robot_world.expect("Z truth");
        let (dr, dt) = pose_difference(&hb.x, &ha.x);
        let (er, et) = pose_difference(&hb.x, &tx);
        eprintln!(
            "{preset}: X differs by {dr:e} rad, {dt:e} mm from the marker session's, {er:e} rad, {et:e} mm from the truth (sd {:e} rad, {:e} mm)",
            sd_rot(&ha.x_sd),
            sd_t(&ha.x_sd)
        );
        assert!(
            er < 4.0 * sd_rot(&hb.x_sd) && et < 4.0 * sd_t(&hb.x_sd),
            "{preset}: X truth"
        );
        let turned = |z: &Iso3, want: &Iso3| {
            [Iso3::identity(), s]
                .iter()
                .map(|s| pose_difference(z, &(want * s.inverse())))
                .min_by(|p, q| p.1.total_cmp(&q.1))
                .expect("two")
        };
        let (dr, dt) = turned(&hb.z, &ha.z);
        let (er, et) = turned(&hb.z, &tz);
        eprintln!(
            "{preset}: Z up to the half turn differs by {dr:e} rad, {dt:e} mm from the marker session's, {er:e} rad, {et:e} mm from the truth"
        );
        assert!(
            er < 4.0 * sd_rot(&hb.z_sd) && et < 4.0 * sd_t(&hb.z_sd),
            "{preset}: Z truth"
        );
        // Another night of the same cell (other poses, other noise): the same world frame,
        // so Z itself, not a turn of it, agrees with the first night's (within 4 combined
        // sds; a turn is 180°).
        opts.seed += 100;
        opts.station = format!("{preset}-bare-night-2");
        let night = write_session(&bare_cell(preset), &opts, tmp.path()).expect("simulates");
        let n2 = calibrate(&night, Overrides::default()).expect("night 2");
        let h2 = n2.calibration.refined.hand_eye.as_ref().expect("X, Z");
        let (dr, dt) = pose_difference(&h2.z, &hb.z);
        let (sr, st) = (
            sd_rot(&hb.z_sd).hypot(sd_rot(&h2.z_sd)),
            sd_t(&hb.z_sd).hypot(sd_t(&h2.z_sd)),
        );
        assert!(
            dr < 4.0 * sr && dt < 4.0 * st,
            "{preset}: night 2's Z is {dr} rad, {dt} mm from night 1's"
        );
    }
}

/// A bench session on a board without markers calibrates the camera and the laser plane as
/// well as with them (each view has its own pose, so any labelling serves).
#[test]
fn a_bench_session_without_markers_calibrates() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut opts = Options::new(53);
    opts.scan_frames = 0;
    opts.variant = Variant::Bench;
    let dir = write_session(&bare_cell("paper"), &opts, tmp.path()).expect("simulates");
    let truth = Truth::read(&dir.join("truth.yaml")).expect("truth");
    let cal = calibrate(&dir, Overrides::default()).expect("calibrates");
    let k = cal.calibration.camera().intrinsics;
    // The camera near its bound (≈ 2e-5 relative): 10× margin, as with markers.
    assert!(
        (k.fu - truth.camera.intrinsics.fu).abs() / k.fu < 2e-4,
        "fu {}",
        k.fu
    );
    assert!(cal.calibration.refined.plane.is_some());
}

/// `b`'s camera is `a`'s within `sds` of `a`'s standard deviations (fu, fv, u0, v0).
fn same_camera(
    a: &robocal_stages::vocab::Calibration,
    b: &robocal_stages::vocab::Calibration,
    sds: f64,
) {
    let (ka, kb) = (a.camera().intrinsics, b.camera().intrinsics);
    let sd = &a.refined.camera_sd;
    for (name, x, y, s) in [
        ("fu", ka.fu, kb.fu, sd[0]),
        ("fv", ka.fv, kb.fv, sd[1]),
        ("u0", ka.u0, kb.u0, sd[2]),
        ("v0", ka.v0, kb.v0, sd[3]),
    ] {
        assert!((x - y).abs() < sds * s, "{name}: {x} against {y} (sd {s})");
    }
}

/// The real rct session (a square 10 × 10 grid: four labellings, a real robot 6.5 mm off its
/// images) read as if its board had no marker: every view labelled from the robot and used,
/// and the same camera, X and Z (Z up to the grid's turn) as with the marker, within 0.25 of
/// their sds (measured: fu 0.07, v0 0.14, X 0.02 sd). The only difference is the marker
/// circle, as large as the pitch: its centroid bias is now corrected for the ordinary radius.
#[test]
fn the_real_rct_session_without_its_marker_calibrates_alike() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = robocal_acceptance::real_data().join("rct-circlegrid-10x10");
    let bare = tmp.path().join("rct-bare");
    robocal_acceptance::copy_dir(&dir, &bare);
    let yaml = std::fs::read_to_string(dir.join("session.yaml")).expect("yaml");
    let without = yaml
        .replace(
            "  markers:\n    cells: [[0, 0]]\n    diameter_mm: 25.4\n",
            "",
        )
        .replace("robocal-session/1", "robocal-session/2");
    assert_ne!(without.len(), yaml.len());
    std::fs::write(bare.join("session.yaml"), without).expect("write");
    let a = calibrate(&dir, Overrides::default()).expect("with the marker");
    let b = calibrate(&bare, Overrides::default()).expect("without");
    let (a, b) = (&a.calibration, &b.calibration);
    assert!(
        b.poses.iter().all(|p| p.rejected.is_none()),
        "every view used"
    );
    same_camera(a, b, 0.25);
    let ha = a.refined.hand_eye.as_ref().expect("X, Z");
    let hb = b.refined.hand_eye.as_ref().expect("X, Z");
    let max = |s: &[f64]| s.iter().fold(0.0f64, |m, x| m.max(*x));
    let (dr, dt) = pose_difference(&hb.x, &ha.x);
    assert!(
        dr < 0.25 * max(&ha.x_sd[..3]) && dt < 0.25 * max(&ha.x_sd[3..]),
        "X: {dr} rad, {dt} mm"
    );
    let target = Session::read(&bare).expect("reads").meta.target;
    let (dr, dt) = robocal_stages::handeye::symmetry::symmetries(&target)
        .iter()
        .map(|s| pose_difference(&hb.z, &(ha.z * s.inverse())))
        .min_by(|p, q| p.1.total_cmp(&q.1))
        .expect("four");
    assert!(
        dr < 0.25 * max(&ha.z_sd[..3]) && dt < 0.25 * max(&ha.z_sd[3..]),
        "Z: {dr} rad, {dt} mm"
    );
}

/// The real rct images as a marker-less bench session (no robot, no marker): each view keeps
/// the labelling the detector gives it, and the camera is the marker session's within 0.25 of
/// its sds (the same figures as the robot session's reading above).
#[test]
fn the_real_rct_images_calibrate_as_a_bench_session_without_markers() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = robocal_acceptance::real_data().join("rct-circlegrid-10x10");
    let bench = tmp.path().join("rct-bench");
    robocal_acceptance::copy_dir(&dir, &bench);
    let yaml = std::fs::read_to_string(dir.join("session.yaml")).expect("yaml");
    let yaml: String = yaml
        .replace(
            "  markers:\n    cells: [[0, 0]]\n    diameter_mm: 25.4\n",
            "",
        )
        .lines()
        .filter(|l| !l.starts_with("robot:") && !l.starts_with("  model: unknown-6dof"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(bench.join("session.yaml"), yaml).expect("write");
    let poses = std::fs::read_to_string(dir.join("poses.csv")).expect("poses");
    let poses: String = poses
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            format!("{},{}\n", f[0], f[f.len() - 1])
        })
        .collect();
    std::fs::write(bench.join("poses.csv"), poses).expect("write");
    let s = Session::read(&bench).unwrap_or_else(|e| panic!("{e}"));
    assert!(s.meta.robot.is_none() && s.meta.target.markers.is_none());
    let a = calibrate(&dir, Overrides::default()).expect("with the marker");
    let b = calibrate(&bench, Overrides::default()).expect("bench, no marker");
    let (a, b) = (&a.calibration, &b.calibration);
    assert!(
        b.poses.iter().all(|p| p.rejected.is_none()),
        "every view used"
    );
    same_camera(a, b, 0.25);
}
