//! θ0 estimated with X and Z (`--kinematics`): simulated joint-column sessions with θ0 errors
//! and encoder noise, scored against their truth in the gauge the views can determine.
//!
//! θ0_1 and θ0_6 are never identifiable (a rotation of Z about the base z axis, of X about the
//! flange's), so their errors stay in Z, X and the base frame: the truths are moved by the same
//! amount ([`DhChain::end_joint_gauge`]) before scoring. The sphere centre in the board's frame
//! is what a part measured on that table would see; it needs no gauge.

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use robocal::calibrate::{Calibrated, Overrides};
use robocal_core::geometry::pose_difference;
use robocal_core::kinematics::DhChain;
use robocal_core::session::Session;
use robocal_core::session::truth::Truth;
use robocal_datasets::preset::Cell;
use robocal_datasets::simulate::{Options, write_session};

const ERROR_DEG: [f64; 6] = [0.03, -0.03, 0.03, -0.03, 0.03, -0.03];

fn simulate(root: &Path, seed: u64, error: [f64; 6], encoder_sigma_deg: f64) -> PathBuf {
    let cell = Cell::preset("paper").expect("preset");
    let mut opts = Options::new(seed);
    opts.poses = 20;
    opts.encoder_sigma_deg = encoder_sigma_deg;
    opts.theta0_error_deg = error;
    write_session(&cell, &opts, root).expect("simulates")
}

fn calibrated(dir: &Path, kinematics: bool) -> Calibrated {
    let overrides = Overrides {
        kinematics,
        ..Overrides::default()
    };
    robocal_acceptance::calibrate(dir, overrides).expect("calibrates")
}

/// The θ0 fit of a calibration with `--kinematics`.
fn theta0(c: &Calibrated) -> &robocal_core::solve::joint::KinematicFit {
    c.calibration
        .refined
        .kinematics
        .as_ref()
        .expect("θ0 estimated")
}

/// Errors of one calibration: θ0 (deg, per joint, estimated ones), X and Z (deg, mm), the
/// sphere centre in the gauge's base frame (mm) and its diameter (mm).
#[derive(Debug)]
struct Errors {
    theta0: Vec<(usize, f64, f64)>,
    x: (f64, f64),
    z: (f64, f64),
    centre_mm: f64,
    /// The sphere centre in the board's frame (Z⁻¹·c), where no gauge enters.
    centre_board_mm: f64,
    diameter_mm: f64,
    /// The diameter's reported sd (mm).
    diameter_sd_mm: f64,
    /// The centre's error against its reported sd, squared and averaged over the 3 axes.
    centre_nse: f64,
}

fn errors(c: &Calibrated, truth: &Truth, chain: &DhChain, error: &[f64; 6]) -> Errors {
    let r = &c.calibration.refined;
    let xz = r.hand_eye.as_ref().expect("X, Z");
    let (l, rr) = chain.end_joint_gauge(error);
    let x_true = rr * truth.hand_eye.expect("X truth");
    let z_true = l.inverse() * truth.robot_world.expect("Z truth");
    let (xr, xt) = pose_difference(&xz.x, &x_true);
    let (zr, zt) = pose_difference(&xz.z, &z_true);
    let sphere = truth.sphere.as_ref().expect("sphere truth");
    let c_true = l.inverse() * Point3::from(sphere.center_base_mm);
    let Some(Ok(scan)) = &c.scan else {
        panic!("no sphere: {:?}", c.scan)
    };
    let theta0 = match &r.kinematics {
        Some(k) => (0..6)
            .filter_map(|j| {
                Some((
                    j + 1,
                    k.theta0_correction_deg[j]? - error[j],
                    k.theta0_correction_sd_deg[j]?,
                ))
            })
            .collect(),
        None => Vec::new(),
    };
    Errors {
        theta0,
        x: (xr.to_degrees(), xt),
        z: (zr.to_degrees(), zt),
        centre_mm: (scan.sphere.center_mm - c_true).norm(),
        centre_board_mm: (xz.z.inverse() * scan.sphere.center_mm
            - truth.robot_world.expect("Z truth").inverse() * Point3::from(sphere.center_base_mm))
        .norm(),
        diameter_mm: (scan.sphere.diameter_mm - sphere.diameter_mm).abs(),
        diameter_sd_mm: scan.sphere.diameter_sd_mm,
        centre_nse: (0..3)
            .map(|k| ((scan.sphere.center_mm - c_true)[k] / scan.sphere.center_sd_mm[k]).powi(2))
            .sum::<f64>()
            / 3.0,
    }
}

fn written_chain(dir: &Path) -> DhChain {
    let s = Session::read(dir).expect("reads");
    s.meta.robot.and_then(|r| r.dh).expect("a DH table")
}

/// Calibrates each seed with and without the correction; returns the errors (on, off) and the
/// corrections' estimated encoder noise.
fn run(seeds: &[u64], error: [f64; 6], encoder_sigma_deg: f64) -> Vec<(Errors, Errors, f64)> {
    let tmp = tempfile::tempdir().expect("tempdir");
    seeds
        .iter()
        .map(|&seed| {
            let dir = simulate(
                &tmp.path().join(seed.to_string()),
                seed,
                error,
                encoder_sigma_deg,
            );
            let truth = Truth::read(&dir.join("truth.yaml")).expect("truth");
            let chain = written_chain(&dir);
            let on = calibrated(&dir, true);
            let off = calibrated(&dir, false);
            let k = theta0(&on);
            let which: Vec<bool> = k
                .identifiability
                .joints
                .iter()
                .map(|j| j.identifiable)
                .collect();
            assert_eq!(which, [false, true, true, true, true, false], "seed {seed}");
            for j in [0, 5] {
                let reason = k.identifiability.joints[j].reason.as_deref().unwrap_or("");
                assert!(reason.contains(&format!("θ0_{}", j + 1)), "{reason}");
            }
            let e_on = errors(&on, &truth, &chain, &error);
            let e_off = errors(&off, &truth, &chain, &error);
            eprintln!("seed {seed}: on {e_on:?}\n         off {e_off:?}");
            (e_on, e_off, k.encoder_sigma_deg.unwrap_or(f64::NAN))
        })
        .collect()
}

fn mean(v: &[(Errors, Errors, f64)], on: bool, f: impl Fn(&Errors) -> f64) -> f64 {
    v.iter()
        .map(|r| f(if on { &r.0 } else { &r.1 }))
        .sum::<f64>()
        / v.len() as f64
}

/// Mean normalised squared error of the θ0 corrections against their reported sd.
fn theta0_nse(v: &[(Errors, Errors, f64)]) -> f64 {
    let n: Vec<f64> = v
        .iter()
        .flat_map(|r| r.0.theta0.iter().map(|(_, e, sd)| (e / sd).powi(2)))
        .collect();
    n.iter().sum::<f64>() / n.len() as f64
}

#[test]
fn theta0_recovered_with_exact_encoders() {
    // θ0 errors of ±0.03° on every joint, exact encoder readings, 20 poses, 1.5 grey levels.
    let v = run(&[1, 2, 3], ERROR_DEG, 0.0);
    for r in &v {
        assert_eq!(r.2, 0.0, "no encoder noise is found where there is none");
        for (j, e, _) in &r.0.theta0 {
            assert!(e.abs() < 0.005, "θ0_{j} off by {e}°");
        }
    }
    // The targets: sphere centre ≤ 0.04 mm, diameter ≤ 0.01 mm; X ≤ 0.011° / 0.012 mm and
    // Z ≤ 0.002° / 0.008 mm (the calibration issue's, in the gauge of the held joints).
    let centre = mean(&v, true, |e| e.centre_mm);
    let diameter = mean(&v, true, |e| e.diameter_mm);
    let (xr, xt) = (mean(&v, true, |e| e.x.0), mean(&v, true, |e| e.x.1));
    let (zr, zt) = (mean(&v, true, |e| e.z.0), mean(&v, true, |e| e.z.1));
    eprintln!(
        "exact encoders: centre {centre:.4} mm (off {:.4}), diameter {diameter:.4} mm (off {:.4}), X {xr:.4}° {xt:.4} mm, Z {zr:.4}° {zt:.4} mm, θ0 NSE {:.2}",
        mean(&v, false, |e| e.centre_mm),
        mean(&v, false, |e| e.diameter_mm),
        theta0_nse(&v)
    );
    assert!(
        centre <= 0.04 && diameter <= 0.01,
        "sphere {centre} {diameter}"
    );
    assert!(xr <= 0.011 && xt <= 0.012, "X {xr}° {xt} mm");
    assert!(zr <= 0.002 && zt <= 0.008, "Z {zr}° {zt} mm");
}

#[test]
fn theta0_with_encoder_noise_is_estimated_honestly() {
    // The same with 0.005° of noise on every reading: the noise and the spread of joint 1 that
    // one board position allows, not the method, limit θ0_2 and θ0_3 (their sd is about 0.008°
    // on 20 poses); what is claimed is what is reported.
    let v = run(&[1, 2, 3, 4, 5, 6], ERROR_DEG, 0.005);
    for r in &v {
        assert!(
            (0.003..0.007).contains(&r.2),
            "encoder noise estimated {}°",
            r.2
        );
        for (j, e, sd) in &r.0.theta0 {
            assert!(e.abs() < 4.0 * sd, "θ0_{j} off by {e}° with sd {sd}°");
        }
    }
    let nse = theta0_nse(&v);
    assert!((0.4..2.0).contains(&nse), "θ0 NSE {nse}");
    // The scan's own encoder noise (each frame displaced by about 0.04 mm) is modelled in the
    // sphere fit with the noise the calibration found: the diameter target (≤ 0.01 mm) holds.
    // Without the model the error was about 0.045 mm against a reported 0.005 (normalised
    // squared error about 30); what is left, about +0.004 mm, is mostly the stripe's bias on
    // the ball (docs/calibration.md), which no sd covers, so the bound is loose.
    let diameter = mean(&v, true, |e| e.diameter_mm);
    let d_nse = v
        .iter()
        .map(|r| (r.0.diameter_mm / r.0.diameter_sd_mm).powi(2))
        .sum::<f64>()
        / v.len() as f64;
    // The centre's sd includes the calibration's own, θ0's among it.
    let c_nse = mean(&v, true, |e| e.centre_nse);
    eprintln!(
        "diameter: {diameter:.4} mm with the correction, NSE {d_nse:.2}; centre NSE {c_nse:.2}"
    );
    assert!(diameter <= 0.01, "diameter {diameter} mm");
    assert!(d_nse < 8.0, "diameter NSE {d_nse}");
    assert!((0.2..3.0).contains(&c_nse), "centre NSE {c_nse}");
    // The correction removes most of the kinematic error from X, Z and the sphere, and the
    // encoder model most of the scan's.
    for (what, f) in [
        (
            "X translation",
            &(|e: &Errors| e.x.1) as &dyn Fn(&Errors) -> f64,
        ),
        ("Z translation", &|e: &Errors| e.z.1),
        ("Z rotation", &|e: &Errors| e.z.0),
        ("sphere centre", &|e: &Errors| e.centre_mm),
        ("sphere centre (board frame)", &|e: &Errors| {
            e.centre_board_mm
        }),
        ("sphere diameter", &|e: &Errors| e.diameter_mm),
    ] {
        let (on, off) = (mean(&v, true, f), mean(&v, false, f));
        eprintln!("{what}: {on:.4} with the correction, {off:.4} without");
        assert!(on < 0.5 * off, "{what}: {on} with, {off} without");
    }
}

#[test]
fn no_kinematic_error_changes_nothing_beyond_its_uncertainty() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for seed in [4, 5] {
        let dir = simulate(&tmp.path().join(seed.to_string()), seed, [0.0; 6], 0.0);
        let (on, off) = (calibrated(&dir, true), calibrated(&dir, false));
        let k = theta0(&on);
        for j in 0..6 {
            if let (Some(c), Some(sd)) = (k.theta0_correction_deg[j], k.theta0_correction_sd_deg[j])
            {
                assert!(c.abs() < 4.0 * sd, "θ0_{}: {c}° with sd {sd}°", j + 1);
            }
        }
        // X and the sphere move by less than their reported uncertainty allows.
        let (x_on, x_off) = (
            on.calibration.refined.hand_eye.as_ref().expect("X"),
            off.calibration.refined.hand_eye.as_ref().expect("X"),
        );
        let (_, dt) = pose_difference(&x_on.x, &x_off.x);
        let sd: f64 = x_off.x_sd[3..].iter().map(|s| s * s).sum::<f64>().sqrt();
        assert!(dt < 4.0 * sd.max(1e-4), "X moved {dt} mm, sd {sd}");
        let (Some(Ok(a)), Some(Ok(b))) = (&on.scan, &off.scan) else {
            panic!("spheres")
        };
        let dd = (a.sphere.diameter_mm - b.sphere.diameter_mm).abs();
        assert!(dd < 4.0 * b.sphere.diameter_sd_mm, "diameter moved {dd} mm");
        let dc = (a.sphere.center_mm - b.sphere.center_mm).norm();
        let csd = b
            .sphere
            .center_sd_mm
            .iter()
            .map(|s| s * s)
            .sum::<f64>()
            .sqrt();
        assert!(dc < 4.0 * csd, "centre moved {dc} mm, sd {csd}");
    }
}

#[test]
fn calibrate_with_kinematics_prints_the_corrections_and_what_was_held() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cell = Cell::preset("paper").expect("preset");
    let mut opts = Options::new(9);
    opts.scan_frames = 10;
    opts.theta0_error_deg = ERROR_DEG;
    let dir = write_session(&cell, &opts, tmp.path()).expect("simulates");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_robocal-under-test"))
        .args([
            "calibrate",
            dir.to_str().expect("utf-8"),
            "--kinematics",
            "--json",
        ])
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).expect("one JSON document");
    let c = doc["theta0_correction_deg"]
        .as_array()
        .expect("six entries");
    let sd = doc["theta0_correction_deg_sd"].as_array().expect("six sds");
    assert_eq!((c.len(), sd.len()), (6, 6));
    // θ0_1 and θ0_6 are null, the rest within 0.005° of the truth (8 poses, exact encoders).
    for j in 0..6 {
        if j == 0 || j == 5 {
            assert!(
                c[j].is_null() && sd[j].is_null(),
                "joint {}: {}",
                j + 1,
                c[j]
            );
        } else {
            let v = c[j].as_f64().expect("a number");
            assert!((v - ERROR_DEG[j]).abs() < 0.005, "joint {}: {v}", j + 1);
        }
    }
    let id = &doc["identifiability"];
    let joints = id["joints"].as_array().expect("per joint");
    for j in [0, 5] {
        assert_eq!(joints[j]["identifiable"], false);
        let reason = joints[j]["reason"].as_str().expect("a reason");
        assert!(reason.contains("held at the written table"), "{reason}");
    }
    assert_eq!(joints[1]["identifiable"], true);
    assert!(id["rank_all_free"].as_u64() < id["params_all_free"].as_u64());
    assert!(id["condition"].as_f64().is_some_and(f64::is_finite));
}
