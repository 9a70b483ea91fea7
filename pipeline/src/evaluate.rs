//! Scoring a calibration against a simulator's truth, and the Cramér–Rao bound of the joint
//! model at the truth.
//!
//! The bound uses the noise the detector actually has, measured against the truth: the RMS of
//! bias-corrected circle centroids about the true projections (per coordinate), and of stripe
//! centres about the true laser–board lines (across the line). The sphere's bound propagates
//! the joint bound of camera, X and plane through the scan (`robocal_core::point_model::sensitivity`) and adds
//! the scan points' own noise (their RMS radial distance from the true sphere, measured with
//! the true calibration).

use nalgebra::{DMatrix, DVector, Point3, UnitQuaternion, Vector3};
use robocal_core::camera::Camera;
use robocal_core::centroid_bias;
use robocal_core::geometry::{Iso3, Plane};
use robocal_core::point_model::{self, PointModel, sensitivity};
use robocal_core::session::Target;
use robocal_core::session::truth::Truth;
use robocal_core::solve::joint::{self, Bound, Observations, Refined, Start, stripe_residual};
use robocal_core::solve::params::NormalParam;
use robocal_stages::handeye::symmetry;
use robocal_stages::vocab::{Calibration, Scan};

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

/// The truth a calibration is scored against, as the solvers take it.
struct Truths {
    x: Iso3,
    z: Iso3,
    camera: Camera,
    /// A_i of each used view, through the true X and Z.
    poses: Vec<Iso3>,
    plane: Option<Plane>,
}

/// Scores `cal` (and its `scan`, when it has one) against `truth` and computes the bound.
/// Needs a robot session with truth for X and Z. On a board without markers (`target`) the
/// calibration's world frame is the truth's turned by one of the grid's symmetries (which
/// corner is circle (0, 0) is a choice): the truth is taken in that frame, the symmetry
/// nearest the calibration's Z.
pub fn score(
    cal: &Calibration,
    scan: Option<&Scan>,
    truth: &Truth,
    target: &Target,
) -> Result<Score, String> {
    let (Some(xt), Some(zt)) = (&truth.hand_eye, &truth.robot_world) else {
        return Err("scoring needs a robot session (truth has no hand_eye / robot_world)".into());
    };
    let zt = &match (&target.markers, &cal.refined.hand_eye) {
        (None, Some(h)) => symmetry::symmetries(target)
            .iter()
            .map(|s| zt * s.inverse())
            .min_by(|a, b| {
                let d = |z: &Iso3| {
                    (z.translation.vector - h.z.translation.vector).norm()
                        + z.rotation.angle_to(&h.z.rotation) * 1e3
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(*zt),
        _ => *zt,
    };
    let robot = cal
        .robot
        .as_ref()
        .ok_or("the calibration has no robot poses")?;
    let t = Truths {
        x: *xt,
        z: *zt,
        camera: truth.camera,
        poses: robot
            .iter()
            .map(|r| xt.inverse() * r.inverse() * zt)
            .collect(),
        plane: truth.laser_plane.as_ref().map(|p| Plane {
            normal: p.normal,
            d_mm: p.d_mm,
        }),
    };
    let circle_noise_px = circle_noise(cal, &t)?;
    let stripe_noise_px = stripe_noise(cal, &t);
    let start = Start {
        camera: t.camera,
        hand_eye: Some(t.x),
        robot_world: Some(t.z),
        poses: t.poses.clone(),
        plane: t.plane,
    };
    let obs = Observations {
        views: &cal.views,
        stripes: &cal.stripes,
        robot: Some(robot),
        joints: None,
    };
    let bound = joint::bound(
        obs,
        &start,
        &joint::Params::default(),
        circle_noise_px,
        stripe_noise_px.unwrap_or(1.0),
    )
    .map_err(|e| e.to_string())?;
    let r = &cal.refined;
    let mut figures = camera_figures(r, &t, &bound);
    let nse_hand_eye = hand_eye_figures(r, &t, &bound, &mut figures);
    let nse_plane = plane_figures(r, &t, &bound, &mut figures);
    let scan_noise_mm = match (scan, &truth.sphere) {
        (Some(scan), Some(st)) => sphere_figures(r, scan, st, &t, &bound, &mut figures),
        _ => None,
    };
    Ok(Score {
        figures,
        nse_hand_eye,
        nse_plane,
        circle_noise_px,
        stripe_noise_px,
        scan_noise_mm,
    })
}

/// The RMS of bias-corrected circle centroids about the true projections, per coordinate, px.
fn circle_noise(cal: &Calibration, t: &Truths) -> Result<f64, String> {
    let (mut ssr, mut n) = (0.0, 0usize);
    for (v, view) in cal.views.iter().enumerate() {
        for k in 0..view.world_mm.len() {
            let w = view.world_mm[k];
            let bias = centroid_bias::offset(&t.camera, &t.poses[v], w, view.radius_mm[k])
                .ok_or("a circle is behind the camera")?;
            let q = t
                .camera
                .project(&(t.poses[v] * Point3::new(w.x, w.y, 0.0)))
                .ok_or("a circle is behind the camera")?;
            ssr += (view.pixel[k] - bias - q).norm_squared();
            n += 2;
        }
    }
    Ok((ssr / n as f64).sqrt())
}

/// The RMS of stripe centres about the true laser–board lines (across the line), px.
fn stripe_noise(cal: &Calibration, t: &Truths) -> Option<f64> {
    let plane = t.plane?;
    let (mut s, mut m) = (0.0, 0usize);
    for (v, pts) in cal.stripes.iter().enumerate() {
        for &q in pts {
            if let Some(r) = stripe_residual(&t.camera, &t.poses[v], &plane, q) {
                s += r * r;
                m += 1;
            }
        }
    }
    Some((s / m.max(1) as f64).sqrt())
}

/// Focal lengths (relative) and principal point.
fn camera_figures(r: &Refined, t: &Truths, bound: &Bound) -> Vec<Figure> {
    let k = r.camera.intrinsics;
    let kt = t.camera.intrinsics;
    let bc = &bound.camera_cov;
    vec![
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
    ]
}

/// X's and Z's rotation and translation; X's normalised squared error.
fn hand_eye_figures(
    r: &Refined,
    t: &Truths,
    bound: &Bound,
    figures: &mut Vec<Figure>,
) -> Option<f64> {
    let (e, hb) = (r.hand_eye.as_ref()?, bound.hand_eye_cov.as_ref()?);
    let deg = 180.0 / std::f64::consts::PI;
    let rep = &e.cov;
    let ex_r = rot_err(&t.x.rotation, &e.x.rotation);
    let ez_r = rot_err(&t.z.rotation, &e.z.rotation);
    let ex_t = t.x.translation.vector - e.x.translation.vector;
    let ez_t = t.z.translation.vector - e.z.translation.vector;
    for (name, unit, err, at, scale) in [
        ("X rotation", "°", ex_r.norm() * deg, 0, deg),
        ("X translation", "mm", ex_t.norm(), 3, 1.0),
        ("Z rotation", "°", ez_r.norm() * deg, 6, deg),
        ("Z translation", "mm", ez_t.norm(), 9, 1.0),
    ] {
        figures.push(Figure {
            name,
            unit,
            error: err,
            bound: sqrt_trace(hb, at, 3) * scale,
            reported: Some(sqrt_trace(rep, at, 3) * scale),
        });
    }
    let err = DVector::from_iterator(6, ex_r.iter().chain(ex_t.iter()).copied());
    nse(&err, &rep.view((0, 0), (6, 6)).into_owned())
}

/// The laser plane's normal and d; its normalised squared error.
fn plane_figures(r: &Refined, t: &Truths, bound: &Bound, figures: &mut Vec<Figure>) -> Option<f64> {
    let (p, truth, pb) = (r.plane.as_ref()?, t.plane?, bound.plane_cov.as_ref()?);
    let (n_est, d_est) = (p.plane.normal, p.plane.d_mm);
    let angle = n_est
        .dot(&truth.normal)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    let cov = DMatrix::from_fn(3, 3, |i, j| p.cov[(i, j)]);
    figures.push(Figure {
        name: "laser-plane normal",
        unit: "°",
        error: angle,
        bound: sqrt_trace(pb, 0, 2).to_degrees(),
        reported: Some(sqrt_trace(&cov, 0, 2).to_degrees()),
    });
    figures.push(Figure {
        name: "laser-plane d",
        unit: "mm",
        error: (d_est - truth.d_mm).abs(),
        bound: pb[(2, 2)].sqrt(),
        reported: Some(p.sd[2]),
    });
    let (e1, e2) = p.basis;
    let dn = truth.normal - n_est;
    let e = DVector::from_vec(vec![dn.dot(&e1), dn.dot(&e2), truth.d_mm - d_est]);
    nse(&e, &cov)
}

/// The sphere's diameter and centre, against the bound of the calibration propagated through
/// the scan plus the scan points' own noise; returns that noise (mm, radial RMS about the true
/// sphere through the true calibration).
fn sphere_figures(
    r: &Refined,
    scan: &Scan,
    st: &robocal_core::session::truth::Sphere,
    t: &Truths,
    bound: &Bound,
    figures: &mut Vec<Figure>,
) -> Option<f64> {
    let (plane, xi, pi) = (t.plane?, bound.x_index?, bound.plane_index?);
    let s = &scan.sphere;
    // Every kept point: its pixel and its frame's T_B←H.
    let kept = scan.kept_observations(&r.hand_eye.as_ref().map_or(Iso3::identity(), |e| e.x));
    let np = NormalParam::new(plane.normal);
    let theta0 = point_model::theta(&t.camera, plane.d_mm);
    let c_true = Point3::from(st.center_base_mm);
    let r_true = st.diameter_mm / 2.0;
    let p_true = point_model::points_at(&kept, &t.x, &np, &theta0);
    let radial: Vec<f64> = p_true
        .iter()
        .map(|p| (p - c_true).norm() - r_true)
        .collect();
    let sigma_r = (radial.iter().map(|v| v * v).sum::<f64>() / radial.len().max(1) as f64).sqrt();
    let model = PointModel::new(&t.x, &np, &theta0);
    if let Some((g, jtj_inv)) = model.and_then(|m| sensitivity(&m, &kept, &c_true)) {
        let sigma = point_model::theta_covariance(&bound.full_cov, xi, pi);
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
    Some(sigma_r)
}
