//! Stage `laser_plane`: the laser plane in the camera frame from the stripes on the board.
//!
//! Each stripe centre's viewing ray (through the undistorted normalised point) meets its
//! pose's board plane (paper eq. 16) in a 3-D point. Per pose, the points lie on one line —
//! the plane cuts the flat board in a line — so a robust line (total least squares, points
//! beyond 3 robust sigmas dropped, repeated) rejects what the stripe extractor got wrong.
//!
//! Then the views must agree: a stripe image of another pose, or light on something other than
//! the board, gives a line that is straight but off the plane. Least median of squares over
//! the planes through every two views' lines finds the plane a strict majority of views lie
//! nearest; a view whose line lies further than `max_view_ratio` (10) times the agreeing views'
//! median distance from it, and beyond its own noise, is left out with its reason. Without a
//! strict majority, which views are right cannot be told and the stage fails naming each.
//!
//! The plane is the total-least-squares plane of the agreeing views' points with the same
//! trimming. `n·p_c + d = 0` with |n| = 1 and d < 0 (the plane in front of the camera).

use nalgebra::{Matrix3, SymmetricEigen, Vector2, Vector3};

use robocal_core::camera::Camera;
use robocal_core::geometry::{Iso3, Plane};
use robocal_core::solve::robust_sigma;

use crate::stage::{Ctx, Stage};
use crate::vocab::views::reasons;
use crate::vocab::{CameraEstimate, Dropped, LaserPlane as Fit, Poses, StripeCentres, Views};
use crate::{Error, Result};

/// Parameters of `laser_plane`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "LaserPlaneParams")]
pub struct Params {
    /// Points further than this many robust sigmas from the line or plane are dropped.
    pub trim_sigmas: f64,
    /// A view whose stripe lies further from the plane the other views agree on than this many
    /// times their median distance (and beyond four robust sigmas of its own line) is left out.
    pub max_view_ratio: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            trim_sigmas: 3.0,
            max_view_ratio: 10.0,
        }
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

/// Centred moments of a set of 3-D points: enough to fit a plane to it, or to sets joined,
/// and to give any plane's RMS distance from it, without the points.
#[derive(Debug, Clone, Copy)]
struct Moments {
    n: f64,
    centroid: Vector3<f64>,
    /// Σ (p − c)(p − c)ᵀ.
    scatter: Matrix3<f64>,
}

impl Moments {
    fn of(points: &[Vector3<f64>]) -> Self {
        let (centroid, _) = scatter(points);
        Self {
            n: points.len() as f64,
            centroid,
            scatter: points
                .iter()
                .map(|p| (p - centroid) * (p - centroid).transpose())
                .sum(),
        }
    }

    fn join(&self, o: &Self) -> Self {
        let n = self.n + o.n;
        let centroid = (self.centroid * self.n + o.centroid * o.n) / n;
        let a = self.centroid - centroid;
        let b = o.centroid - centroid;
        Self {
            n,
            centroid,
            scatter: self.scatter
                + o.scatter
                + a * a.transpose() * self.n
                + b * b.transpose() * o.n,
        }
    }

    /// The total-least-squares plane, `(n, d)` with d ≤ 0.
    fn plane(&self) -> (Vector3<f64>, f64) {
        let e = self.scatter.symmetric_eigen();
        let mut normal = e.eigenvectors.column(order(&e)[0]).into_owned().normalize();
        let mut d = -normal.dot(&self.centroid);
        if d > 0.0 {
            normal = -normal;
            d = -d;
        }
        (normal, d)
    }

    /// RMS distance of the points from the plane `n·p + d = 0`, mm.
    fn rms(&self, (normal, d): (Vector3<f64>, f64)) -> f64 {
        let offset = normal.dot(&self.centroid) + d;
        ((normal.dot(&(self.scatter * normal)) / self.n).max(0.0) + offset * offset).sqrt()
    }
}

/// One view's stripe on its board plane: the points, the pixels they came from, which the
/// robust line kept, and (with at least 5 kept) their moments and the line's robust sigma.
struct ViewStripe {
    points: Vec<Vector3<f64>>,
    pixels: Vec<Vector2<f64>>,
    keep: Vec<bool>,
    line: Option<(Moments, f64)>,
}

/// A view's stripe pixels on its board plane, and the robust line through them.
fn view_stripe(
    camera: &Camera,
    pose: &Iso3,
    pix: &[Vector2<f64>],
    params: &Params,
) -> Result<ViewStripe> {
    let m = pose.rotation * Vector3::z();
    let mt = m.dot(&pose.translation.vector);
    let mut points = Vec::new();
    let mut pixels = Vec::new();
    for &q in pix {
        let ray = camera.ray(q)?;
        let s = mt / m.dot(&ray);
        if s > 0.0 && s.is_finite() {
            points.push(ray * s);
            pixels.push(q);
        }
    }
    let mut keep = vec![true; points.len()];
    let mut sigma = 0.0;
    for _ in 0..3 {
        let sel = selected(&points, &keep);
        if sel.len() < 5 {
            break;
        }
        let (c, e) = scatter(&sel);
        let dir = e.eigenvectors.column(order(&e)[2]).into_owned();
        let res: Vec<f64> = points
            .iter()
            .map(|p| ((p - c) - dir * dir.dot(&(p - c))).norm())
            .collect();
        retrim(&res, &mut keep, params.trim_sigmas, 1e-9);
        sigma = robust_sigma(&selected(&res, &keep));
    }
    let sel = selected(&points, &keep);
    let line = (sel.len() >= 5).then(|| (Moments::of(&sel), sigma));
    Ok(ViewStripe {
        points,
        pixels,
        keep,
        line,
    })
}

/// The median of `v` (not empty).
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Which views' stripes agree on one plane. Least median of squares over the planes through
/// two views' stripes (and through all): the plane that the closest strict majority of views
/// lie nearest. A view agrees when its stripe's RMS distance from the plane (refitted to the
/// agreeing views) is within `max_view_ratio` times the agreeing views' median, or within four
/// robust line sigmas (the noise alone), or 1 nm (exact data).
///
/// A plane between two groups of views that each agree on a plane of their own (half the
/// stripes on the board, half on something else) has every view at a middling distance, and
/// least squares of a majority prefers it. So the agreement is tested against two planes, one
/// per group: when they fit ten times tighter, the larger group is the one that agrees.
///
/// Returns, per view, `None` when it agrees, and its distance and the agreeing views' median
/// when it does not.
fn consensus(lines: &[&(Moments, f64)], params: &Params) -> Vec<Option<(f64, f64)>> {
    let n = lines.len();
    let distances = |plane: (Vector3<f64>, f64)| -> Vec<f64> {
        lines.iter().map(|(m, _)| m.rms(plane)).collect()
    };
    let all = lines
        .iter()
        .skip(1)
        .fold(lines[0].0, |acc, (m, _)| acc.join(m));
    let majority = n / 2 + 1;
    let mut pairs = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            pairs.push(distances(lines[i].0.join(&lines[j].0).plane()));
        }
    }
    let mut best = (f64::INFINITY, distances(all.plane()));
    for d in std::iter::once(&best.1.clone()).chain(&pairs) {
        let mut sorted = d.clone();
        sorted.sort_by(f64::total_cmp);
        if sorted[majority - 1] < best.0 {
            best = (sorted[majority - 1], d.clone());
        }
    }
    let noise = 4.0 * median(&mut lines.iter().map(|(_, s)| *s).collect::<Vec<_>>());
    let floor = noise.max(1e-9);
    let typical_of = |d: &[f64], agree: &[bool]| {
        let mut close: Vec<f64> = d
            .iter()
            .zip(agree)
            .filter(|(_, a)| **a)
            .map(|(x, _)| *x)
            .collect();
        median(&mut close)
    };
    // The agreeing views from a first guess: those within the tolerance of the plane refitted
    // to the guess, twice.
    let settle = |mut agree: Vec<bool>| -> (Vec<bool>, Vec<f64>, f64) {
        let mut d = Vec::new();
        let mut typical = 0.0;
        for _ in 0..3 {
            let joined = lines
                .iter()
                .zip(&agree)
                .filter(|(_, a)| **a)
                .map(|(l, _)| l.0)
                .reduce(|a, b| a.join(&b))
                .unwrap_or(all);
            d = distances(joined.plane());
            typical = typical_of(&d, &agree);
            let tol = (params.max_view_ratio * typical).max(floor);
            agree = d.iter().map(|x| *x <= tol).collect();
        }
        (agree, d, typical)
    };
    let mut sorted = best.1.clone();
    sorted.sort_by(f64::total_cmp);
    let first: Vec<bool> = best.1.iter().map(|x| *x <= sorted[majority - 1]).collect();
    let (mut agree, mut d, mut typical) = settle(first);
    // Two groups, each on a plane of its own: the views a plane through two holds within a
    // `max_view_ratio`-th of the agreeing views' median, settled, and the rest. When two
    // planes, one per group (each of three views or more), fit ten times tighter than the one
    // (by the median distance), the views do not agree on one plane, and the larger group is
    // the one that does.
    let tight = (typical / params.max_view_ratio).max(floor);
    let held = |d: &Vec<f64>| d.iter().filter(|x| **x <= tight).count();
    if let Some(q) = pairs
        .iter()
        .filter(|d| held(d) >= 3)
        .max_by_key(|d| held(d))
    {
        let (a, da, _) = settle(q.iter().map(|x| *x <= tight).collect());
        let b: Vec<bool> = a.iter().map(|x| !x).collect();
        let (na, nb) = (
            a.iter().filter(|x| **x).count(),
            n - a.iter().filter(|x| **x).count(),
        );
        if na >= 3 && nb >= 3 {
            let joined = lines
                .iter()
                .zip(&b)
                .filter(|(_, x)| **x)
                .map(|(l, _)| l.0)
                .reduce(|x, y| x.join(&y))
                .unwrap_or(all);
            let db = distances(joined.plane());
            let mut two: Vec<f64> = (0..n).map(|v| if a[v] { da[v] } else { db[v] }).collect();
            if params.max_view_ratio * median(&mut two) < typical {
                let (keep, dk) = if na >= nb { (a, da) } else { (b, db) };
                typical = typical_of(&dk, &keep);
                (agree, d) = (keep, dk);
            }
        }
    }
    d.iter()
        .zip(&agree)
        .map(|(x, a)| (!a).then_some((*x, typical)))
        .collect()
}

/// Fits the plane from each view's stripe pixels and board pose; `ids` names each view (its
/// pose index) in the reasons. A view whose stripe disagrees with the plane the others agree
/// on is left out with its reason; when no strict majority of the views with a stripe agree,
/// which are right cannot be told, and the fit fails naming each.
pub fn fit(
    camera: &Camera,
    poses: &[Iso3],
    stripes: &[Vec<Vector2<f64>>],
    ids: &[usize],
    params: &Params,
) -> Result<Fit> {
    let views: Vec<ViewStripe> = poses
        .iter()
        .zip(stripes)
        .map(|(pose, pix)| view_stripe(camera, pose, pix, params))
        .collect::<Result<_>>()?;
    let with_line: Vec<usize> = (0..views.len())
        .filter(|&v| views[v].line.is_some())
        .collect();
    if with_line.len() < 2 {
        return Err(degenerate(format!(
            "the stripe was found on {} pose(s); the plane needs it on at least 2 (laser off?)",
            with_line.len()
        )));
    }
    // Lines of different poses must not all be parallel (then only a pencil of planes fits).
    let directions: Vec<Vector3<f64>> = with_line
        .iter()
        .filter_map(|&v| views[v].line.as_ref())
        .map(|(m, _)| {
            let e = m.scatter.symmetric_eigen();
            e.eigenvectors.column(order(&e)[2]).into_owned()
        })
        .collect();
    let spread = directions
        .iter()
        .map(|d| d.cross(&directions[0]).norm())
        .fold(0.0f64, f64::max);
    let kept_points = |v: &ViewStripe| selected(&v.points, &v.keep);
    let every: Vec<Vector3<f64>> = views.iter().flat_map(kept_points).collect();
    let (_, e0) = scatter(&every);
    let o = order(&e0);
    if spread < 0.02 && e0.eigenvalues[o[1]] < 1e-6 * e0.eigenvalues[o[2]] {
        return Err(degenerate(
            "the stripe lines of all poses are parallel and coplanar: the plane is not determined",
        ));
    }
    let lines: Vec<&(Moments, f64)> = with_line
        .iter()
        .filter_map(|&v| views[v].line.as_ref())
        .collect();
    let mut dropped: Vec<Option<Dropped>> = views
        .iter()
        .map(|v| {
            (v.line.is_none() && !v.points.is_empty()).then(|| {
                Dropped::new(
                    LaserPlane::KIND,
                    format!(
                        "{} stripe point(s) on the board, too few for its line",
                        v.points.len()
                    ),
                )
            })
        })
        .collect();
    for (&v, off) in with_line.iter().zip(consensus(&lines, params)) {
        if let Some((d, typical)) = off {
            dropped[v] = Some(Dropped::new(
                LaserPlane::KIND,
                format!(
                    "its stripe lies {d:.3} mm (RMS) from the plane the other poses' stripes agree on, {:.0}× their typical {typical:.4} mm: is it another pose's stripe image, or is something other than the board lit?",
                    d / typical.max(1e-300)
                ),
            ));
        }
    }
    let agreeing = with_line.iter().filter(|&&v| dropped[v].is_none()).count();
    if 2 * agreeing <= with_line.len() || agreeing < 2 {
        return Err(degenerate(format!(
            "only {agreeing} of the {} poses with a stripe agree on one laser plane, too few to tell which are right ({})",
            with_line.len(),
            reasons(
                with_line.iter().filter_map(|&v| Some((
                    ids.get(v).copied().unwrap_or(v),
                    dropped[v].as_ref()?
                )))
            )
        )));
    }
    // The plane: total least squares over the agreeing views' kept points, trimmed.
    let mut all: Vec<Vector3<f64>> = Vec::new();
    let mut owner: Vec<(usize, Vector2<f64>)> = Vec::new();
    for (v, view) in views.iter().enumerate() {
        if view.line.is_none() || dropped[v].is_some() {
            continue;
        }
        for ((p, q), k) in view.points.iter().zip(&view.pixels).zip(&view.keep) {
            if *k {
                all.push(*p);
                owner.push((v, *q));
            }
        }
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
        dropped,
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
        let stripes = i.stripes.for_views(&i.views.views);
        let found = stripes.iter().filter(|s| !s.is_empty()).count();
        if found < 2 {
            // Why each pose has none, from the stripe stage.
            let why =
                reasons(i.views.views.iter().filter_map(|v| {
                    Some((v.pose, i.stripes.by_index.get(&v.pose)?.as_ref().err()?))
                }));
            return Err(degenerate(format!(
                "the stripe was found on {found} pose(s); the plane needs it on at least 2 ({why})"
            )));
        }
        Ok(Outputs {
            plane: fit(
                &i.camera.camera,
                &i.poses.0,
                &stripes,
                &i.views.views.iter().map(|v| v.pose).collect::<Vec<_>>(),
                params,
            )?,
        })
    }
}
