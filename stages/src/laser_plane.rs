//! Stage `laser_plane`: the laser plane in the camera frame from the stripes on the board.
//!
//! Each stripe centre's viewing ray (through the undistorted normalised point) meets its
//! pose's board plane (paper eq. 16) in a 3-D point. Per pose, the points lie on one line —
//! the plane cuts the flat board in a line — so a robust line (total least squares, points
//! beyond 3 robust sigmas dropped, repeated) rejects what the stripe extractor got wrong. Then
//! the plane is the total-least-squares plane of all poses' points with the same trimming.
//! `n·p_c + d = 0` with |n| = 1 and d < 0 (the plane in front of the camera).

use nalgebra::{Matrix3, SymmetricEigen, Vector2, Vector3};

use robocal_core::camera::Camera;
use robocal_core::geometry::{Iso3, Plane};
use robocal_core::solve::robust_sigma;

use crate::stage::{Ctx, Stage};
use crate::vocab::{CameraEstimate, LaserPlane as Fit, Poses, StripeCentres, Views};
use crate::{Error, Result};

/// Parameters of `laser_plane`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "LaserPlaneParams")]
pub struct Params {
    /// Points further than this many robust sigmas from the line or plane are dropped.
    pub trim_sigmas: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self { trim_sigmas: 3.0 }
    }
}

fn degenerate(reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage: LaserPlane::KIND,
        reason: reason.into(),
    }
}

/// Centroid and eigen-decomposition (ascending) of the scatter of points.
fn scatter(points: &[Vector3<f64>]) -> (Vector3<f64>, SymmetricEigen<f64, nalgebra::U3>) {
    let n = points.len() as f64;
    let c = points.iter().sum::<Vector3<f64>>() / n;
    let m = points
        .iter()
        .map(|p| (p - c) * (p - c).transpose())
        .sum::<Matrix3<f64>>();
    (c, m.symmetric_eigen())
}

fn order(e: &SymmetricEigen<f64, nalgebra::U3>) -> [usize; 3] {
    let mut idx = [0, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    idx
}

/// The entries of `v` still kept.
fn selected<T: Copy>(v: &[T], keep: &[bool]) -> Vec<T> {
    v.iter()
        .zip(keep)
        .filter(|(_, k)| **k)
        .map(|(x, _)| *x)
        .collect()
}

/// Keeps the points whose residual is within `sigmas` robust sigmas of the kept ones' (the
/// sigma floored at `floor`, for exact data).
fn retrim(res: &[f64], keep: &mut [bool], sigmas: f64, floor: f64) {
    let s = robust_sigma(&selected(res, keep)).max(floor);
    for (k, r) in keep.iter_mut().zip(res) {
        *k = r.abs() <= sigmas * s;
    }
}

/// Fits the plane from each view's stripe pixels and board pose.
pub fn fit(
    camera: &Camera,
    poses: &[Iso3],
    stripes: &[Vec<Vector2<f64>>],
    params: &Params,
) -> Result<Fit> {
    let mut all: Vec<Vector3<f64>> = Vec::new();
    let mut owner: Vec<(usize, Vector2<f64>)> = Vec::new();
    let mut directions: Vec<Vector3<f64>> = Vec::new();
    for (v, (pose, pix)) in poses.iter().zip(stripes).enumerate() {
        let m = pose.rotation * Vector3::z();
        let mt = m.dot(&pose.translation.vector);
        let mut pts = Vec::new();
        let mut px = Vec::new();
        for &q in pix {
            let ray = camera.ray(q)?;
            let s = mt / m.dot(&ray);
            if s > 0.0 && s.is_finite() {
                pts.push(ray * s);
                px.push(q);
            }
        }
        // Robust line per view.
        let mut keep = vec![true; pts.len()];
        for _ in 0..3 {
            let sel = selected(&pts, &keep);
            if sel.len() < 5 {
                break;
            }
            let (c, e) = scatter(&sel);
            let dir = e.eigenvectors.column(order(&e)[2]).into_owned();
            let res: Vec<f64> = pts
                .iter()
                .map(|p| ((p - c) - dir * dir.dot(&(p - c))).norm())
                .collect();
            retrim(&res, &mut keep, params.trim_sigmas, 1e-9);
        }
        let sel = selected(&pts, &keep);
        if sel.len() >= 5 {
            let (_, e) = scatter(&sel);
            directions.push(e.eigenvectors.column(order(&e)[2]).into_owned());
        }
        for ((p, q), k) in pts.iter().zip(&px).zip(&keep) {
            if *k {
                all.push(*p);
                owner.push((v, *q));
            }
        }
    }
    if directions.len() < 2 {
        return Err(degenerate(format!(
            "the stripe was found on {} pose(s); the plane needs it on at least 2 (laser off?)",
            directions.len()
        )));
    }
    let spread = directions
        .iter()
        .map(|d| d.cross(&directions[0]).norm())
        .fold(0.0f64, f64::max);
    // Lines of different poses must not all be parallel (then only a pencil of planes fits).
    let (_, e0) = scatter(&all);
    let o = order(&e0);
    if spread < 0.02 && e0.eigenvalues[o[1]] < 1e-6 * e0.eigenvalues[o[2]] {
        return Err(degenerate(
            "the stripe lines of all poses are parallel and coplanar: the plane is not determined",
        ));
    }
    let mut keep = vec![true; all.len()];
    let mut normal = Vector3::z();
    let mut d = 0.0;
    for _ in 0..4 {
        let sel = selected(&all, &keep);
        let (c, e) = scatter(&sel);
        normal = e.eigenvectors.column(order(&e)[0]).into_owned().normalize();
        d = -normal.dot(&c);
        if d > 0.0 {
            normal = -normal;
            d = -d;
        }
        let res: Vec<f64> = all.iter().map(|p| normal.dot(p) + d).collect();
        retrim(&res, &mut keep, params.trim_sigmas, 1e-12);
    }
    let mut kept = vec![Vec::new(); poses.len()];
    let mut ssr = 0.0;
    let mut n = 0usize;
    for ((p, (v, q)), k) in all.iter().zip(&owner).zip(&keep) {
        if *k {
            let r = normal.dot(p) + d;
            ssr += r * r;
            n += 1;
            kept[*v].push(*q);
        }
    }
    Ok(Fit {
        plane: Plane { normal, d_mm: d },
        fit_rms_mm: (ssr / n.max(1) as f64).sqrt(),
        kept,
        points: n,
    })
}

crate::inputs! {
    /// Input of `laser_plane`: the camera, the views with their own poses, and the stripes.
    pub struct Inputs<'a> {
        pub camera: &'a CameraEstimate,
        pub views: &'a Views,
        pub poses: &'a Poses,
        pub stripes: &'a StripeCentres,
    }
}

crate::outputs! {
    /// Output of `laser_plane`.
    pub struct Outputs {
        pub plane: Fit,
    }
}

/// Stage `laser_plane`.
pub struct LaserPlane;

impl Stage for LaserPlane {
    const KIND: &'static str = "laser_plane";
    const SUMMARY: &'static str =
        "stripe points on each pose's board plane, robust lines, total-least-squares plane";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(_ctx: &Ctx<'_>, params: &Params, i: Inputs<'_>) -> Result<Outputs> {
        Ok(Outputs {
            plane: fit(
                &i.camera.camera,
                &i.poses.0,
                &i.stripes.for_views(&i.views.views),
                params,
            )?,
        })
    }
}
