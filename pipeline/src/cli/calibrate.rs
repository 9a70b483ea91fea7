//! `robocal calibrate SESSION_DIR [--json]`: one session through the nightly graph (the embedded
//! `configs/nightly.yaml`, or `--config`'s) and the result printed: a short summary, or one JSON
//! document on stdout. Exit 0 on success, 1 when the session cannot be calibrated (the reason on
//! stderr), 78 when the config is invalid.

use std::path::PathBuf;
use std::process::ExitCode;

use robocal_core::geometry::rotvec;
use robocal_core::session::Session;
use robocal_core::solve::params::DistortionModel;
use robocal_stages::vocab::Calibration;
use robocal_stages::vocab::scan::Scan;

use crate::calibrate::{Overrides, plan, run as calibrate};

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Model {
    None,
    K1,
    K1K2,
    K1K2P1P2,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The session directory (holds session.yaml).
    pub session: PathBuf,
    /// Print one JSON document (keys and units as in truth.yaml).
    #[arg(long)]
    pub json: bool,
    /// Distortion model (default: the graph's, k1k2p1p2 in configs/nightly.yaml).
    #[arg(long, value_enum)]
    pub distortion: Option<Model>,
    /// Also estimate the robot's encoder offsets θ0 (joint-column sessions; those the views
    /// cannot identify are held and reported).
    #[arg(long)]
    pub kinematics: bool,
    /// The pipeline configuration whose graph to run (default: configs/nightly.yaml as built
    /// into robocal).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

impl Model {
    pub fn distortion(self) -> DistortionModel {
        match self {
            Model::None => DistortionModel::None,
            Model::K1 => DistortionModel::K1,
            Model::K1K2 => DistortionModel::K1K2,
            Model::K1K2P1P2 => DistortionModel::K1K2P1P2,
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let session = match Session::read(&args.session) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return Ok(ExitCode::from(1));
        }
    };
    let overrides = Overrides {
        distortion: args.distortion.map(Model::distortion),
        kinematics: args.kinematics,
    };
    let (_, plan) = match plan(args.config.as_deref(), &overrides) {
        Ok(p) => p,
        Err(d) => {
            eprintln!("{d}");
            return Ok(ExitCode::from(78));
        }
    };
    let calibrated = match calibrate(&plan, &session) {
        Ok(c) => c,
        Err(f) => {
            eprintln!("{}: {}", args.session.display(), f.error);
            return Ok(ExitCode::from(1));
        }
    };
    let cal = &calibrated.calibration;
    let scan = calibrated
        .scan
        .as_ref()
        .map(|s| s.as_deref().map_err(String::as_str));
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&crate::report::json(cal, scan))?
        );
        return Ok(ExitCode::SUCCESS);
    }
    print_summary(cal, scan);
    Ok(ExitCode::SUCCESS)
}

/// The text summary: poses used and left out, camera, X and Z, θ0, plane, sphere, warnings.
fn print_summary(cal: &Calibration, scan: Option<Result<&Scan, &str>>) {
    let r = &cal.refined;
    let k = r.camera.intrinsics;
    let d = r.camera.distortion;
    let used = cal.poses.iter().filter(|p| p.rejected.is_none()).count();
    println!(
        "{}: {} of {} poses used",
        cal.session_id,
        used,
        cal.poses.len()
    );
    for p in &cal.poses {
        match (&p.rejected, &p.stripe_problem) {
            (Some(why), _) => println!(
                "  pose {}: left out by {} — {}",
                p.pose, why.stage, why.reason
            ),
            (None, Some(why)) if why.stage != "stripe" => println!(
                "  pose {}: its stripe left out by {} — {}",
                p.pose, why.stage, why.reason
            ),
            _ => {}
        }
    }
    println!(
        "  camera   fu {:.3} fv {:.3} u0 {:.3} v0 {:.3} px (sd {:.3} {:.3} {:.3} {:.3}); k1 {:.5} k2 {:.5} p1 {:.6} p2 {:.6}",
        k.fu,
        k.fv,
        k.u0,
        k.v0,
        r.camera_sd[0],
        r.camera_sd[1],
        r.camera_sd[2],
        r.camera_sd[3],
        d.k1,
        d.k2,
        d.p1,
        d.p2
    );
    println!(
        "  reprojection RMS {:.4} px (circle noise {:.4} px)",
        r.rms_px, r.circle_sigma_px
    );
    let xz = r.hand_eye.as_ref();
    for (name, t) in [
        ("X = T_H<-C", xz.map(|e| e.x)),
        ("Z = T_B<-W", xz.map(|e| e.z)),
    ] {
        if let Some(t) = t {
            let v = t.translation.vector;
            let rv = rotvec(&t.rotation);
            println!(
                "  {name}  t [{:.3}, {:.3}, {:.3}] mm, rotvec [{:.5}, {:.5}, {:.5}] rad",
                v.x, v.y, v.z, rv.x, rv.y, rv.z
            );
        }
    }
    if let Some(kin) = &r.kinematics {
        let cells: Vec<String> = kin
            .theta0_correction_deg
            .iter()
            .zip(&kin.theta0_correction_sd_deg)
            .enumerate()
            .map(|(j, (c, sd))| match (c, sd) {
                (Some(c), Some(sd)) => format!("{}: {c:+.4}±{sd:.4}", j + 1),
                _ => format!("{}: held", j + 1),
            })
            .collect();
        println!("  θ0 correction (deg)  {}", cells.join("  "));
        for j in kin
            .identifiability
            .joints
            .iter()
            .filter(|j| !j.identifiable)
        {
            println!("    {}", j.reason.as_deref().unwrap_or("not identifiable"));
        }
    }
    if let Some(p) = &r.plane {
        let n = p.plane.normal;
        println!(
            "  laser plane n [{:.6}, {:.6}, {:.6}], d {:.4} mm{}",
            n.x,
            n.y,
            n.z,
            p.plane.d_mm,
            cal.plane_alone
                .as_ref()
                .map(|f| format!(", fit RMS {:.4} mm over {} points", f.fit_rms_mm, f.points))
                .unwrap_or_default()
        );
    }
    if let Some(Err(e)) = &scan {
        println!("  sphere   not measured: {e}");
    }
    if let Some(Ok(scan)) = &scan {
        let s = &scan.sphere;
        println!(
            "  sphere   centre [{:.4}, {:.4}, {:.4}] mm, diameter {:.4} mm{}, PF {:.4} mm, RMS {:.4} mm ({} points)",
            s.center_mm.x,
            s.center_mm.y,
            s.center_mm.z,
            s.diameter_mm,
            s.ps_mm
                .map(|p| format!(" (PS {p:+.4} mm)"))
                .unwrap_or_default(),
            s.pf_mm,
            s.rms_mm,
            s.inliers
        );
    }
    for w in &cal.warnings {
        println!("  warning: {w}");
    }
}
