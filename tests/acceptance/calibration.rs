//! Simulated sessions calibrated end to end and scored against their truth and the
//! Cramér–Rao bound; degenerate sessions refused with their reason.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use robocal::calibrate::Overrides;
use robocal::evaluate::score;
use robocal_acceptance::{calibrate, copy_dir, json};
use robocal_core::geometry::Plane;
use robocal_core::session::Session;
use robocal_core::session::truth::Truth;
use robocal_datasets::preset::Cell;
use robocal_datasets::simulate::{Options, write_session};

use crate::robocal;

fn simulate(root: &Path, preset: &str, seed: u64) -> PathBuf {
    let cell = Cell::preset(preset).expect("preset");
    let mut opts = Options::new(seed);
    opts.scan_frames = 30;
    write_session(&cell, &opts, root).expect("simulates")
}

#[test]
fn paper_session_within_its_bound() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = simulate(tmp.path(), "paper", 11);
    let calibrated = calibrate(&dir, Overrides::default()).expect("calibrates");
    let truth = Truth::read(&dir.join("truth.yaml")).expect("truth");
    let scan = calibrated.scan.as_ref().and_then(|s| s.as_deref().ok());
    let target = Session::read(&dir).expect("reads").meta.target;
    let s = score(&calibrated.calibration, scan, &truth, &target).expect("scores");
    for f in &s.figures {
        eprintln!(
            "{}: error {:.3e} {}, bound {:.3e}",
            f.name, f.error, f.unit, f.bound
        );
        // A single session: the error of a 1-D estimate exceeds 4 bound sigmas with
        // probability 6e-5, and the 2- and 3-D norms are compared with √trace, which is
        // stricter still. The sphere is allowed 6: its measured RMS/bound is 1.6–1.9
        // (residual stripe-centre bias on the curved surface).
        let k = if f.name.starts_with("sphere") {
            6.0
        } else {
            4.0
        };
        assert!(
            f.error < k * f.bound,
            "{}: {} > {k} × {}",
            f.name,
            f.error,
            f.bound
        );
    }
    assert_eq!(
        s.figures.len(),
        11,
        "every parameter scored, the sphere included"
    );
    let json = json(&calibrated);
    assert_eq!(json["format"], "robocal-calibration/1");
    for key in [
        "intrinsics",
        "hand_eye",
        "robot_world",
        "laser_plane",
        "sphere",
        "poses",
    ] {
        assert!(json.get(key).is_some(), "JSON has {key}");
    }
    assert!(
        json["poses"]
            .as_array()
            .is_some_and(|p| p.iter().all(|p| p["used"] == true))
    );
    assert_eq!(
        robocal(&["calibrate", dir.to_str().expect("utf-8"), "--json"]),
        ExitCode::SUCCESS
    );
}

#[test]
fn board_out_of_view_and_laser_off_are_refused_with_the_reason() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = simulate(tmp.path(), "paper", 12);
    let session = Session::read(&dir).expect("reads");
    // Laser off: the stripe images show the board only.
    let laser_off = tmp.path().join("laser-off");
    copy_dir(&dir, &laser_off);
    for p in &session.poses {
        let stripe = p.stripe_image.as_ref().expect("stripe image");
        let rel = stripe.strip_prefix(&dir).expect("inside");
        std::fs::copy(&p.board_image, laser_off.join(rel)).expect("copy");
    }
    let e = calibrate(&laser_off, Overrides::default()).expect_err("no laser plane");
    assert!(e.error.contains("laser off"), "{e:?}");
    // Board out of view: every board image blank.
    let blank = tmp.path().join("blank");
    copy_dir(&dir, &blank);
    let grey = image::GrayImage::from_pixel(
        session.meta.width,
        session.meta.height,
        image::Luma([128u8]),
    );
    for p in &session.poses {
        let rel = p.board_image.strip_prefix(&dir).expect("inside");
        grey.save(blank.join(rel)).expect("write png");
    }
    let e = calibrate(&blank, Overrides::default()).expect_err("no board");
    let msg = e.error;
    assert!(
        msg.contains("identified in 0 of 8 views") && msg.contains("pose 0 (circles):"),
        "{msg}"
    );
    assert_eq!(
        robocal(&["calibrate", blank.to_str().expect("utf-8")]),
        ExitCode::from(1)
    );
}

#[test]
fn bench_and_flange_sessions_report_what_they_have() {
    use robocal_datasets::simulate::Variant;
    let tmp = tempfile::tempdir().expect("tempdir");
    let cell = Cell::preset("paper").expect("preset");
    for (variant, robot) in [(Variant::Bench, false), (Variant::Flange, true)] {
        let mut opts = Options::new(21);
        opts.scan_frames = 0;
        opts.variant = variant;
        opts.station = format!("{variant:?}");
        let dir = write_session(&cell, &opts, tmp.path()).expect("simulates");
        let calibrated = calibrate(&dir, Overrides::default()).expect("calibrates");
        let json = json(&calibrated);
        let cal = &calibrated.calibration;
        assert_eq!(
            json.get("hand_eye").is_some(),
            robot,
            "{variant:?}: hand_eye"
        );
        assert_eq!(
            json.get("robot_world").is_some(),
            robot,
            "{variant:?}: robot_world"
        );
        assert!(
            json.get("sphere").is_none(),
            "{variant:?}: no scan, no sphere"
        );
        assert!(
            json.get("laser_plane").is_some(),
            "{variant:?}: stripes give the plane"
        );
        let truth = Truth::read(&dir.join("truth.yaml")).expect("truth");
        let k = cal.camera().intrinsics;
        // Both calibrate the camera near its bound (≈ 2e-5 relative, 0.06 px): 10× margin.
        assert!(
            (k.fu - truth.camera.intrinsics.fu).abs() / k.fu < 2e-4,
            "{variant:?}: fu {}",
            k.fu
        );
        let plane = truth.laser_plane.expect("plane truth");
        let Plane { normal: n, d_mm: d } = cal.refined.plane.as_ref().expect("plane").plane;
        assert!(
            n.dot(&plane.normal).acos().to_degrees() < 0.03 && (d - plane.d_mm).abs() < 0.03,
            "{variant:?}"
        );
    }
}

#[test]
fn a_noisy_robot_keeps_the_camera_and_plane_from_the_images() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cell = Cell::preset("paper").expect("preset");
    let mut opts = Options::new(31);
    opts.scan_frames = 20;
    // 0.005° on every encoder: about 0.04 mm at the flange, 0.5 px through the robot — far
    // above the images' 0.006 px.
    opts.encoder_sigma_deg = 0.005;
    let dir = write_session(&cell, &opts, tmp.path()).expect("simulates");
    let calibrated = calibrate(&dir, Overrides::default()).expect("calibrates");
    let cal = &calibrated.calibration;
    assert!(cal.robot_inaccurate, "flagged");
    assert!(
        cal.warnings.iter().any(|w| w.contains("pose space")),
        "{:?}",
        cal.warnings
    );
    let truth = Truth::read(&dir.join("truth.yaml")).expect("truth");
    // The camera and the plane are those of the images alone, at their own precision (the
    // bench bound on paper: fu ≈ 3e-5 relative, plane 0.003° and 0.002 mm; 5× margin).
    let k = cal.camera().intrinsics;
    assert!(
        cal.refined.camera_sd[0] > 0.0,
        "the camera's uncertainty is reported"
    );
    assert!(
        (k.fu - truth.camera.intrinsics.fu).abs() / k.fu < 1.5e-4,
        "fu {}",
        k.fu
    );
    let plane = truth.laser_plane.expect("plane truth");
    let Plane { normal: n, d_mm: d } = cal
        .refined
        .plane
        .as_ref()
        .expect("the plane is estimated")
        .plane;
    assert!(n.dot(&plane.normal).acos().to_degrees() < 0.015, "normal");
    assert!((d - plane.d_mm).abs() < 0.01, "d {d} vs {}", plane.d_mm);
    // X comes from the pose-space fit, within the robot's own error (0.04 mm, 0.005°).
    let (x, xt) = (
        cal.refined.hand_eye.as_ref().expect("X").x,
        truth.hand_eye.expect("X truth"),
    );
    assert!(
        (x.translation.vector - xt.translation.vector).norm() < 0.2,
        "X {x:?}"
    );
    assert!(
        matches!(calibrated.scan, Some(Ok(_))),
        "the sphere is measured"
    );
}

/// The same session calibrates to the same bytes, run after run: nothing may depend on a hash
/// map's per-process order (the circle lattice's iteration order once moved `wide`'s fu by
/// 0.13 sd between two runs of one session).
#[test]
fn one_session_calibrates_to_the_same_bytes_every_time() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cell = Cell::preset("wide").expect("preset");
    let mut opts = Options::new(1);
    opts.poses = 6;
    opts.scan_frames = 0;
    let dir = write_session(&cell, &opts, tmp.path()).expect("simulates");
    let session = Session::read(&dir).expect("reads");
    let (_, plan) = robocal::calibrate::plan(None, &Overrides::default()).expect("plan");
    let once = || {
        let cal = robocal::calibrate::run(&plan, &session).expect("calibrates");
        robocal::report::json(&cal.calibration, None).to_string()
    };
    let first = once();
    for _ in 0..3 {
        assert!(once() == first, "a second run of the same session differs");
    }
}
