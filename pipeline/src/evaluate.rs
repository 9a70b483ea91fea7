//! Scoring a calibration against a simulator's truth, and the Cramér–Rao bound of the joint
//! model at the truth.
//!
//! The bound uses the noise the detector actually has, measured against the truth: the RMS of
//! bias-corrected circle centroids about the true projections (per coordinate), and of stripe
//! centres about the true laser–board lines (across the line). The sphere's bound propagates
//! the joint bound of camera, X and plane through the scan (`sphere_fit::sensitivity`) and adds
//! the scan points' own noise (their RMS radial distance from the true sphere, measured with
//! the true calibration).

use nalgebra::{DMatrix, DVector, Point3, UnitQuaternion, Vector3};
use robocal_stages::calibrate::Calibration;
use robocal_stages::camera::Camera;
use robocal_stages::centroid_bias;
use robocal_stages::cloud;
use robocal_stages::geometry::Iso3;
use robocal_stages::joint_refine::{self, Observations, Start, stripe_residual};
use robocal_stages::session::truth::Truth;
use robocal_stages::solve::params::NormalParam;
use robocal_stages::sphere_fit;

/// One scored quantity.
#[derive(Debug, Clone)]
pub struct Figure {
    pub name: &'static str,
    pub unit: &'static str,
    /// |estimate − truth| (a norm for vectors).
    pub error: f64,
    /// The bound's standard deviation of the same quantity (√trace for vectors).
    pub bound: f64,
    /// The reported standard deviation (√trace), where the calibration reports one.
    pub reported: Option<f64>,
}

/// Scores of one session.
#[derive(Debug, Clone)]
pub struct Score {
    pub figures: Vec<Figure>,
    /// Normalised squared errors eᵀΣ⁻¹e / dim with the reported covariance: X (6), plane (3).
    pub nse_hand_eye: Option<f64>,
    pub nse_plane: Option<f64>,
    /// Detector noise measured against the truth.
    pub circle_noise_px: f64,
    pub stripe_noise_px: Option<f64>,
    pub scan_noise_mm: Option<f64>,
}

fn rot_err(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> Vector3<f64> {
    (a * b.inverse()).scaled_axis()
}

fn sqrt_trace(m: &DMatrix<f64>, at: usize, n: usize) -> f64 {
    (at..at + n).map(|k| m[(k, k)]).sum::<f64>().max(0.0).sqrt()
}

fn nse(e: &DVector<f64>, cov: &DMatrix<f64>) -> Option<f64> {
    let inv = cov.clone().cholesky()?.inverse();
    Some((e.transpose() * inv * e)[(0, 0)] / e.len() as f64)
}

/// Scores `cal` against `truth` and computes the bound. Needs a robot session with truth for
/// X and Z.
pub fn score(cal: &Calibration, truth: &Truth) -> Result<Score, String> {
    let (Some(xt), Some(zt)) = (&truth.hand_eye, &truth.robot_world) else {
        return Err("scoring needs a robot session (truth has no hand_eye / robot_world)".into());
    };
    let robot = cal
        .robot
        .as_ref()
        .ok_or("the calibration has no robot poses")?;
    let (x_true, z_true) = (*xt, *zt);
    let cam_true: Camera = truth.camera;
    let poses_true: Vec<Iso3> = robot
        .iter()
        .map(|t| x_true.inverse() * t.inverse() * z_true)
        .collect();
    // Detector noise against the truth.
    let (mut ssr, mut n) = (0.0, 0usize);
    for (v, view) in cal.views.iter().enumerate() {
        for k in 0..view.world_mm.len() {
            let w = view.world_mm[k];
            let bias = centroid_bias::offset(&cam_true, &poses_true[v], w, view.radius_mm[k])
                .ok_or("a circle is behind the camera")?;
            let q = cam_true
                .project(&(poses_true[v] * Point3::new(w.x, w.y, 0.0)))
                .ok_or("a circle is behind the camera")?;
            ssr += (view.pixel[k] - bias - q).norm_squared();
            n += 2;
        }
    }
    let circle_noise_px = (ssr / n as f64).sqrt();
    let plane_true = truth.laser_plane.as_ref().map(|p| (p.normal, p.d_mm));
    let stripe_noise_px = plane_true.map(|(nt, dt)| {
        let (mut s, mut m) = (0.0, 0usize);
        for (v, pts) in cal.stripes.iter().enumerate() {
            for &q in pts {
                if let Some(r) = stripe_residual(&cam_true, &poses_true[v], &nt, dt, q) {
                    s += r * r;
                    m += 1;
                }
            }
        }
        (s / m.max(1) as f64).sqrt()
    });
    let params = joint_refine::Params::default();
    let start = Start {
        camera: cam_true,
        hand_eye: Some(x_true),
        robot_world: Some(z_true),
        poses: poses_true.clone(),
        plane: plane_true,
    };
    let obs = Observations {
        views: &cal.views,
        stripes: &cal.stripes,
        robot: Some(robot),
        joints: None,
    };
    let bound = joint_refine::bound(
        obs,
        &start,
        &params,
        circle_noise_px,
        stripe_noise_px.unwrap_or(1.0),
    )
    .map_err(|e| e.to_string())?;
    let r = &cal.refined;
    let k = r.camera.intrinsics;
    let kt = cam_true.intrinsics;
    let bc = &bound.camera_cov;
    let mut figures = vec![
        Figure {
            name: "fu (relative)",
            unit: "",
            error: (k.fu - kt.fu).abs() / kt.fu,
            bound: bc[(0, 0)].sqrt() / kt.fu,
            reported: Some(r.camera_sd[0] / kt.fu),
        },
        Figure {
            name: "fv (relative)",
            unit: "",
            error: (k.fv - kt.fv).abs() / kt.fv,
            bound: bc[(1, 1)].sqrt() / kt.fv,
            reported: Some(r.camera_sd[1] / kt.fv),
        },
        Figure {
            name: "principal point",
            unit: "px",
            error: ((k.u0 - kt.u0).powi(2) + (k.v0 - kt.v0).powi(2)).sqrt(),
            bound: sqrt_trace(bc, 2, 2),
            reported: Some((r.camera_sd[2].powi(2) + r.camera_sd[3].powi(2)).sqrt()),
        },
    ];
    let mut nse_hand_eye = None;
    if let (Some(x), Some(z), Some(hb)) = (&r.hand_eye, &r.robot_world, &bound.hand_eye_cov) {
        let deg = 180.0 / std::f64::consts::PI;
        let rep = r.hand_eye_cov.as_ref();
        let ex_r = rot_err(&x_true.rotation, &x.rotation);
        let ez_r = rot_err(&z_true.rotation, &z.rotation);
        let ex_t = x_true.translation.vector - x.translation.vector;
        let ez_t = z_true.translation.vector - z.translation.vector;
        for (name, unit, e, at, scale) in [
            ("X rotation", "°", ex_r.norm() * deg, 0, deg),
            ("X translation", "mm", ex_t.norm(), 3, 1.0),
            ("Z rotation", "°", ez_r.norm() * deg, 6, deg),
            ("Z translation", "mm", ez_t.norm(), 9, 1.0),
        ] {
            figures.push(Figure {
                name,
                unit,
                error: e,
                bound: sqrt_trace(hb, at, 3) * scale,
                reported: rep.map(|c| sqrt_trace(c, at, 3) * scale),
            });
        }
        if let Some(c) = rep {
            let e = DVector::from_iterator(6, ex_r.iter().chain(ex_t.iter()).copied());
            nse_hand_eye = nse(&e, &c.view((0, 0), (6, 6)).into_owned());
        }
    }
    let mut nse_plane = None;
    if let (Some((n_est, d_est)), Some((n_true, d_true)), Some(pb), Some((e1, e2))) =
        (&r.plane, plane_true, &bound.plane_cov, &r.plane_basis)
    {
        let angle = n_est.dot(&n_true).clamp(-1.0, 1.0).acos().to_degrees();
        figures.push(Figure {
            name: "laser-plane normal",
            unit: "°",
            error: angle,
            bound: sqrt_trace(pb, 0, 2).to_degrees(),
            reported: r
                .plane_cov
                .as_ref()
                .map(|c| sqrt_trace(c, 0, 2).to_degrees()),
        });
        figures.push(Figure {
            name: "laser-plane d",
            unit: "mm",
            error: (d_est - d_true).abs(),
            bound: pb[(2, 2)].sqrt(),
            reported: r.plane_sd.map(|s| s[2]),
        });
        if let Some(c) = &r.plane_cov {
            let dn = n_true - n_est;
            let e = DVector::from_vec(vec![dn.dot(e1), dn.dot(e2), d_true - d_est]);
            nse_plane = nse(&e, c);
        }
    }
    let mut scan_noise_mm = None;
    if let (Some(Ok(scan)), Some(st), Some((nt, dt)), Some(xi), Some(pi)) = (
        &cal.scan,
        &truth.sphere,
        plane_true,
        bound.x_index,
        bound.plane_index,
    ) {
        let s = &scan.sphere;
        // Every kept point: its pixel and its frame's T_B←H.
        let kept = scan.kept_observations(&r.hand_eye.unwrap_or_else(Iso3::identity));
        let np = NormalParam::new(nt);
        let theta0 = cloud::theta(&cam_true, dt);
        let c_true = Point3::from(st.center_base_mm);
        let r_true = st.diameter_mm / 2.0;
        let p_true = cloud::points_at(&kept, &x_true, &np, &theta0);
        let radial: Vec<f64> = p_true
            .iter()
            .map(|p| (p - c_true).norm() - r_true)
            .collect();
        let sigma_r =
            (radial.iter().map(|v| v * v).sum::<f64>() / radial.len().max(1) as f64).sqrt();
        scan_noise_mm = Some(sigma_r);
        let model = cloud::PointModel::new(&x_true, &np, &theta0);
        if let Some((g, jtj_inv)) = model.and_then(|m| sphere_fit::sensitivity(&m, &kept, &c_true))
        {
            let sigma = cloud::theta_covariance(&bound.full_cov, xi, pi);
            let cov = &g * sigma * g.transpose() + jtj_inv * (sigma_r * sigma_r);
            let c = s.center_mm;
            figures.push(Figure {
                name: "sphere diameter",
                unit: "mm",
                error: (s.diameter_mm - st.diameter_mm).abs(),
                bound: 2.0 * cov[(3, 3)].max(0.0).sqrt(),
                reported: Some(s.diameter_sd_mm),
            });
            figures.push(Figure {
                name: "sphere centre",
                unit: "mm",
                error: (c - c_true).norm(),
                bound: sqrt_trace(&cov, 0, 3),
                reported: Some(s.center_sd_mm.iter().map(|v| v * v).sum::<f64>().sqrt()),
            });
        }
    }
    Ok(Score {
        figures,
        nse_hand_eye,
        nse_plane,
        circle_noise_px,
        stripe_noise_px,
        scan_noise_mm,
    })
}
