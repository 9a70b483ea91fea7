//! Stage `laser_plane`: the laser plane in the camera frame from the stripes on the board.
//!
//! Each stripe centre's viewing ray (through the undistorted normalised point) meets its
//! pose's board plane (paper eq. 16) in a 3-D point. Per pose, the points lie on one line —
//! the plane cuts the flat board in a line — so a robust line (total least squares, points
//! beyond 3 robust sigmas dropped, repeated) rejects what the stripe extractor got wrong. Then
//! the plane is the total-least-squares plane of all poses' points with the same trimming.
//! `n·p_c + d = 0` with |n| = 1 and d < 0 (the plane in front of the camera).

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector2, Vector3};

use crate::camera::Camera;
use crate::geometry::Iso3;
use crate::solve::robust_sigma;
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

/// The fitted plane.
#[derive(Debug, Clone)]
pub struct Fit {
    pub normal: Vector3<f64>,
    pub d_mm: f64,
    /// RMS distance of the kept points from the plane, mm.
    pub fit_rms_mm: f64,
    /// Per view, the stripe pixels kept.
    pub kept: Vec<Vec<Vector2<f64>>>,
    pub points: usize,
}

fn degenerate(reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage: "laser_plane",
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
        normal,
        d_mm: d,
        fit_rms_mm: (ssr / n.max(1) as f64).sqrt(),
        kept,
        points: n,
    })
}

/// The point where a pixel's ray meets the plane, in the camera frame.
pub fn intersect(
    camera: &Camera,
    normal: &Vector3<f64>,
    d_mm: f64,
    q: Vector2<f64>,
) -> Result<Option<Point3<f64>>> {
    Ok(intersect_ray(normal, d_mm, &camera.ray(q)?))
}

/// Where the viewing ray `ray` (camera frame, any length) meets the plane `n·p + d = 0` in
/// front of the camera; `None` when it runs parallel to it or meets it behind.
pub fn intersect_ray(normal: &Vector3<f64>, d_mm: f64, ray: &Vector3<f64>) -> Option<Point3<f64>> {
    let denom = normal.dot(ray);
    if denom.abs() < 1e-12 {
        return None;
    }
    let s = -d_mm / denom;
    (s > 0.0).then(|| Point3::from(ray * s))
}

/// Stage `laser_plane`.
pub struct LaserPlane;

/// Input of `laser_plane`.
pub struct Input<'a> {
    pub camera: &'a Camera,
    /// A_i per view.
    pub poses: &'a [Iso3],
    /// Stripe centres per view (empty where the view has none).
    pub stripes: &'a [Vec<Vector2<f64>>],
}

impl crate::stage::Stage for LaserPlane {
    const KIND: &'static str = "laser_plane";
    type Params = Params;
    type Input<'a> = Input<'a>;
    type Output = Fit;
    fn run(params: &Params, input: Input<'_>) -> Result<Fit> {
        fit(input.camera, input.poses, input.stripes, params)
    }
}

pub const INFO: crate::stage::KindInfo = crate::stage::KindInfo {
    kind: "laser_plane",
    summary: "stripe points on each pose's board plane, robust lines, total-least-squares plane",
    inputs: &[
        crate::stage::port("camera", "Camera"),
        crate::stage::port("views", "Views"),
        crate::stage::port("poses", "Poses"),
        crate::stage::port("stripes", "StripeCentres"),
    ],
    outputs: &[crate::stage::port("plane", "LaserPlane")],
    check: crate::stage::check::<Params>,
    schema: crate::stage::schema::<Params>,
    run: node,
};

fn node(
    _ctx: &crate::flow::Ctx<'_>,
    params: &serde_json::Value,
    inputs: &crate::flow::Inputs<'_>,
) -> Result<Vec<crate::flow::Value>> {
    use crate::flow::Value;
    let params: Params = crate::stage::params(params)?;
    let camera = inputs.get("camera", Value::as_camera)?;
    let views = inputs.get("views", Value::as_views)?;
    let poses = inputs.get("poses", Value::as_poses)?;
    let stripes = inputs.get("stripes", Value::as_stripe_centres)?;
    Ok(vec![Value::LaserPlane(std::sync::Arc::new(fit(
        &camera.camera,
        &poses.0,
        &stripes.for_views(&views.views),
        &params,
    )?))])
}
