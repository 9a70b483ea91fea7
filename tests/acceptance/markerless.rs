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
