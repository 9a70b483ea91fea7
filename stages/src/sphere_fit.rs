//! Stage `sphere_fit`: the reference sphere from the scan's point cloud.
//!
//! 1. **Start.** The table is removed first: the plane that random triples of points find
//!    holding the most points (when it holds a fifth of them or more). Then random samples of
//!    4 nearby points (a seed and three of its neighbours within a sphere's diameter, from a
//!    kiddo k-d tree) give algebraic spheres (`|p|² + D·p + E = 0`, linear); the one that
//!    explains most points within a tolerance — and, with a certificate, has about its
//!    diameter — wins.
//! 2. **Geometric least squares** of the radial residuals `|p − c| − r` over the inliers,
//!    with points beyond 3 robust sigmas dropped, repeated.
//! 3. **Geometry cut.** Where the sheet meets the sphere at a grazing angle, or the camera
//!    sees the surface at a grazing angle, the stripe's profile is stretched and skewed by the
//!    curvature (its light falls off with the cosine of incidence across its width), and its
//!    centre no longer marks the sheet's centre: such points are dropped, and the fit repeated.
//! 4. **Figures** (ISO 10360-style, VDI/VDE 2634): size error PS = fitted − certified diameter,
//!    form error PF = range of the radial residuals, RMS of the residuals; standard deviations of
//!    the centre and diameter from the fit.

use nalgebra::{DMatrix, DVector, Point3, Vector3};

use crate::solve::lm::{self, Residuals};
use crate::{Error, Result};

/// Parameters of `sphere_fit`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "SphereFitParams")]
pub struct Params {
    /// Inlier tolerance of the start, mm.
    pub start_tolerance_mm: f64,
    /// Points beyond this many robust sigmas are dropped.
    pub trim_sigmas: f64,
    /// Random samples tried for the start.
    pub samples: usize,
    /// With a certificate, start spheres must be within this fraction of its diameter.
    pub diameter_tolerance: f64,
    /// Smallest angle between the laser sheet and the sphere's surface at a kept point, degrees.
    pub min_sheet_angle_deg: f64,
    /// Largest angle between the viewing ray and the surface normal at a kept point, degrees.
    pub max_view_angle_deg: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            start_tolerance_mm: 0.2,
            trim_sigmas: 3.0,
            samples: 500,
            diameter_tolerance: 0.1,
            min_sheet_angle_deg: 45.0,
            max_view_angle_deg: 80.0,
        }
    }
}

/// The fitted sphere.
#[derive(Debug, Clone)]
pub struct Fit {
    pub center_mm: Point3<f64>,
    pub diameter_mm: f64,
    pub center_sd_mm: [f64; 3],
    pub diameter_sd_mm: f64,
    /// PS = fitted − certified diameter (with a certificate).
    pub ps_mm: Option<f64>,
    /// PF = max − min radial residual.
    pub pf_mm: f64,
    pub rms_mm: f64,
    pub inliers: usize,
    pub points: usize,
    /// Indices (into the points given to [`fit`]) of the points the fit kept.
    pub kept: Vec<usize>,
}

fn degenerate(reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage: "sphere_fit",
        reason: reason.into(),
    }
}

/// Algebraic sphere through points (least squares): centre and radius.
pub fn algebraic(points: &[Point3<f64>]) -> Option<(Point3<f64>, f64)> {
    if points.len() < 4 {
        return None;
    }
    let mut a = DMatrix::zeros(points.len(), 4);
    let mut b = DVector::zeros(points.len());
    for (k, p) in points.iter().enumerate() {
        a[(k, 0)] = p.x;
        a[(k, 1)] = p.y;
        a[(k, 2)] = p.z;
        a[(k, 3)] = 1.0;
        b[k] = -(p.coords.norm_squared());
    }
    let x = a.svd(true, true).solve(&b, 1e-12).ok()?;
    let c = Point3::new(-x[0] / 2.0, -x[1] / 2.0, -x[2] / 2.0);
    let r2 = c.coords.norm_squared() - x[3];
    (r2 > 0.0 && r2.is_finite()).then(|| (c, r2.sqrt()))
}

struct Geometric<'a> {
    points: &'a [Point3<f64>],
    idx: [usize; 4],
}

impl Residuals for Geometric<'_> {
    fn n_params(&self) -> usize {
        4
    }
    fn n_blocks(&self) -> usize {
        self.points.len()
    }
    fn block_params(&self, _b: usize) -> &[usize] {
        &self.idx
    }
    fn block_len(&self, _b: usize) -> usize {
        1
    }
    fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
        out[0] = (self.points[b].coords - Vector3::new(x[0], x[1], x[2])).norm() - x[3];
    }
    /// `r = |p − c| − R`: `∂r/∂c = −(p − c)/|p − c|`, `∂r/∂R = −1`.
    fn eval_jacobian(&self, b: usize, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> bool {
        let v = self.points[b].coords - Vector3::new(x[0], x[1], x[2]);
        let n = v.norm();
        if !(n > 0.0) {
            return false;
        }
        r[0] = n - x[3];
        jac[0] = -v.x / n;
        jac[1] = -v.y / n;
        jac[2] = -v.z / n;
        jac[3] = -1.0;
        true
    }
}

/// A small deterministic generator for the sampling (xorshift64*).
struct Rng(u64);

impl Rng {
    fn below(&mut self, n: usize) -> usize {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 33) as usize % n
    }
}

/// How many points satisfy `inside`, when that is more than `beat` (any count beats `None`);
/// `None` as soon as the points left cannot make it more. The random searches' candidates
/// mostly lose, and stop early: the same winner, found in about half the time.
///
/// The points are counted in chunks, each without a branch, and the test for giving up runs
/// between chunks: the same answer as point by point, with a loop the compiler vectorises.
fn count_beating(
    points: &[Point3<f64>],
    beat: Option<usize>,
    inside: impl Fn(&Point3<f64>) -> bool,
) -> Option<usize> {
    const CHUNK: usize = 64;
    let mut count = 0;
    let mut left = points.len();
    for chunk in points.chunks(CHUNK) {
        count += chunk.iter().map(|p| usize::from(inside(p))).sum::<usize>();
        left -= chunk.len();
        if let Some(b) = beat
            && count + left <= b
        {
            return None;
        }
    }
    (beat.is_none_or(|b| count > b)).then_some(count)
}

/// The points off the dominant plane (the table), when a plane holds a fifth of them or more.
fn without_table(points: &[Point3<f64>], params: &Params, rng: &mut Rng) -> Vec<Point3<f64>> {
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..200 {
        let (a, b, c) = (
            points[rng.below(points.len())],
            points[rng.below(points.len())],
            points[rng.below(points.len())],
        );
        let n = (b - a).cross(&(c - a));
        if n.norm() < 1e-9 {
            continue;
        }
        let n = n.normalize();
        let d = -n.dot(&a.coords);
        let beat = best.map(|b| b.0);
        if let Some(count) = count_beating(points, beat, |p| {
            (n.dot(&p.coords) + d).abs() < params.start_tolerance_mm
        }) {
            best = Some((count, n, d));
        }
    }
    match best {
        Some((count, n, d)) if count * 5 >= points.len() => points
            .iter()
            .filter(|p| (n.dot(&p.coords) + d).abs() >= 3.0 * params.start_tolerance_mm)
            .copied()
            .collect(),
        _ => points.to_vec(),
    }
}

/// The geometry a scan point was measured with (base frame).
#[derive(Debug, Clone, Copy)]
pub struct Seen {
    pub camera_mm: Point3<f64>,
    pub sheet_normal: Vector3<f64>,
}

/// Fits the sphere; `certified_mm` is the reference diameter when the session has one, and
/// `seen` (one per point) enables the geometry cut.
pub fn fit(
    points: &[Point3<f64>],
    seen: Option<&[Seen]>,
    certified_mm: Option<f64>,
    params: &Params,
) -> Result<Fit> {
    let first = fit_points(points, certified_mm, params, None)?;
    let Some(seen) = seen else { return Ok(first) };
    let c = first.center_mm;
    let (min_sheet, max_view) = (
        params.min_sheet_angle_deg.to_radians(),
        params.max_view_angle_deg.to_radians(),
    );
    let cut: Vec<usize> = (0..points.len())
        .filter(|&k| {
            let (p, g) = (points[k], seen[k]);
            let n = (p - c).normalize();
            let sheet = n.dot(&g.sheet_normal.normalize()).abs().min(1.0).acos();
            let view = n
                .dot(&(g.camera_mm - p).normalize())
                .clamp(-1.0, 1.0)
                .acos();
            sheet >= min_sheet && view <= max_view
        })
        .collect();
    let kept: Vec<Point3<f64>> = cut.iter().map(|&k| points[k]).collect();
    // The kept points are a subset of the same sphere's: the first fit starts the second (a
    // better start than a new random search, and a fifth of the stage's time saved).
    let start = (first.center_mm, first.diameter_mm / 2.0);
    let mut f = fit_points(&kept, certified_mm, params, Some(start))?;
    f.points = points.len();
    f.kept = f.kept.iter().map(|&k| cut[k]).collect();
    Ok(f)
}

/// The sphere through `points`: from `start` (centre, radius), or from the random search.
fn fit_points(
    points: &[Point3<f64>],
    certified_mm: Option<f64>,
    params: &Params,
    start: Option<(Point3<f64>, f64)>,
) -> Result<Fit> {
    if points.len() < 10 {
        return Err(degenerate(format!(
            "{} scan points; the sphere needs at least 10 (out of view, or the laser off?)",
            points.len()
        )));
    }
    let (c0, r0) = match start {
        Some(s) => s,
        None => search(points, certified_mm, params)?,
    };
    refine_from(points, certified_mm, params, (c0, r0))
}

/// The random search for a start: the table removed, then the algebraic sphere of 4 nearby
/// points that explains the most points.
fn search(
    points: &[Point3<f64>],
    certified_mm: Option<f64>,
    params: &Params,
) -> Result<(Point3<f64>, f64)> {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let candidates = without_table(points, params, &mut rng);
    let coords: Vec<[f64; 3]> = candidates.iter().map(|p| [p.x, p.y, p.z]).collect();
    let tree: kiddo::ImmutableKdTree<f64, 3> = kiddo::ImmutableKdTree::new_from_slice(&coords)
        .map_err(|e| degenerate(format!("k-d tree: {e:?}")))?;
    let reach = certified_mm.unwrap_or(50.0);
    let mut best: Option<(usize, Point3<f64>, f64)> = None;
    for _ in 0..params.samples {
        let seed = candidates[rng.below(candidates.len())];
        let near: Vec<usize> = tree
            .query(&[seed.x, seed.y, seed.z])
            .within::<kiddo::SquaredEuclidean<f64>>(reach * reach)
            .unsorted()
            .execute()
            .into_iter()
            .map(|r| r.item as usize)
            .collect();
        if near.len() < 4 {
            continue;
        }
        let mut s = vec![seed];
        s.extend((0..3).map(|_| candidates[near[rng.below(near.len())]]));
        let Some((c, r)) = algebraic(&s) else {
            continue;
        };
        if let Some(dc) = certified_mm
            && ((2.0 * r - dc) / dc).abs() > params.diameter_tolerance
        {
            continue;
        }
        let beat = best.map(|b| b.0);
        if let Some(count) = count_beating(points, beat, |p| {
            ((p - c).norm() - r).abs() < params.start_tolerance_mm
        }) {
            best = Some((count, c, r));
        }
    }
    let (_, c0, r0) = best.ok_or_else(|| {
        degenerate("no sphere explains the scan points (the sphere is out of view?)")
    })?;
    Ok((c0, r0))
}

/// The geometric fit from a start, with trimming.
fn refine_from(
    points: &[Point3<f64>],
    certified_mm: Option<f64>,
    params: &Params,
    (c0, r0): (Point3<f64>, f64),
) -> Result<Fit> {
    let mut idx: Vec<usize> = (0..points.len())
        .filter(|&k| ((points[k] - c0).norm() - r0).abs() < params.start_tolerance_mm * 3.0)
        .collect();
    let mut inl: Vec<Point3<f64>> = idx.iter().map(|&k| points[k]).collect();
    let mut x = vec![c0.x, c0.y, c0.z, r0];
    let mut sol = None;
    for _ in 0..4 {
        if inl.len() < 10 {
            return Err(degenerate(format!(
                "only {} points lie on the sphere",
                inl.len()
            )));
        }
        let p = Geometric {
            points: &inl,
            idx: [0, 1, 2, 3],
        };
        let s = lm::solve(&p, &x, &[false; 4], &lm::Options::default()).map_err(|e| {
            degenerate(format!("the scan points do not determine a sphere ({e:?})"))
        })?;
        x = s.x.clone();
        let c = Vector3::new(x[0], x[1], x[2]);
        let res: Vec<f64> = points
            .iter()
            .map(|p| (p.coords - c).norm() - x[3])
            .collect();
        let inl_res: Vec<f64> = inl.iter().map(|p| (p.coords - c).norm() - x[3]).collect();
        let sigma = crate::solve::robust_sigma(&inl_res);
        let next: Vec<usize> = (0..points.len())
            .filter(|&k| res[k].abs() <= params.trim_sigmas * sigma.max(1e-9))
            .collect();
        let stable = next == idx;
        idx = next;
        inl = idx.iter().map(|&k| points[k]).collect();
        sol = Some(s);
        if stable {
            break;
        }
    }
    let s = sol.ok_or_else(|| degenerate("no fit ran"))?;
    let c = Point3::new(x[0], x[1], x[2]);
    let res: Vec<f64> = inl.iter().map(|p| (p - c).norm() - x[3]).collect();
    let n = res.len() as f64;
    let rms = (res.iter().map(|r| r * r).sum::<f64>() / n).sqrt();
    let pf =
        res.iter().copied().fold(f64::MIN, f64::max) - res.iter().copied().fold(f64::MAX, f64::min);
    let cov = s
        .covariance_unit(4)
        .ok_or_else(|| degenerate("the points do not determine the sphere (too small an arc?)"))?;
    let s2 = rms * rms * n / (n - 4.0).max(1.0);
    let sd = |j: usize| (cov[(j, j)] * s2).max(0.0).sqrt();
    let diameter = 2.0 * x[3];
    Ok(Fit {
        center_mm: c,
        diameter_mm: diameter,
        center_sd_mm: [sd(0), sd(1), sd(2)],
        diameter_sd_mm: 2.0 * sd(3),
        ps_mm: certified_mm.map(|d| diameter - d),
        pf_mm: pf,
        rms_mm: rms,
        inliers: inl.len(),
        kept: idx,
        points: points.len(),
    })
}

/// How the fitted sphere moves with the calibration: `G = ∂(centre, radius)/∂θ` (4 × p) for
/// points that are a function of parameters θ, by central differences of the points and the
/// linearised geometric fit, and `(JᵀJ)⁻¹` of the fit (4 × 4), so that
/// `Cov(centre, radius) = G·Σθ·Gᵀ + σ²·(JᵀJ)⁻¹` for point noise σ along the radius.
pub fn sensitivity(
    points_at: &dyn Fn(&[f64]) -> Vec<Point3<f64>>,
    theta: &[f64],
    steps: &[f64],
    center: &Point3<f64>,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let p0 = points_at(theta);
    let n = p0.len();
    let normals: Vec<Vector3<f64>> = p0.iter().map(|p| (p - center).normalize()).collect();
    let mut js = DMatrix::zeros(n, 4);
    for (k, u) in normals.iter().enumerate() {
        js[(k, 0)] = -u.x;
        js[(k, 1)] = -u.y;
        js[(k, 2)] = -u.z;
        js[(k, 3)] = -1.0;
    }
    let jtj_inv = (js.transpose() * &js).try_inverse()?;
    let mut dr = DMatrix::zeros(n, theta.len());
    let mut t = theta.to_vec();
    for j in 0..theta.len() {
        let h = steps[j];
        t[j] = theta[j] + h;
        let pp = points_at(&t);
        t[j] = theta[j] - h;
        let pm = points_at(&t);
        t[j] = theta[j];
        for k in 0..n {
            dr[(k, j)] = normals[k].dot(&((pp[k] - pm[k]) / (2.0 * h)));
        }
    }
    let g = -(&jtj_inv * js.transpose() * dr);
    Some((g, jtj_inv))
}

/// Stage `sphere_fit`.
pub struct SphereFit;

/// Input of `sphere_fit`.
pub struct Input<'a> {
    pub points: &'a [Point3<f64>],
    /// The geometry of each point (enables the grazing-angle cut).
    pub seen: Option<&'a [Seen]>,
    /// The certified diameter, when the session has a reference.
    pub certified_mm: Option<f64>,
}

impl crate::stage::Stage for SphereFit {
    const KIND: &'static str = "sphere_fit";
    type Params = Params;
    type Input<'a> = Input<'a>;
    type Output = Fit;
    fn run(params: &Params, i: Input<'_>) -> Result<Fit> {
        fit(i.points, i.seen, i.certified_mm, params)
    }
}

pub const INFO: crate::stage::KindInfo = crate::stage::KindInfo {
    kind: "sphere_fit",
    summary: "sphere by RANSAC and geometric least squares; PS, PF, RMS with uncertainty (the calibration's own included when given)",
    inputs: &[
        crate::stage::port("points", "PointCloud"),
        crate::stage::optional("calibration", "Calibration"),
    ],
    outputs: &[crate::stage::port("sphere", "Sphere")],
    check: crate::stage::check::<Params>,
    schema: crate::stage::schema::<Params>,
    run: node,
};

fn node(
    ctx: &crate::flow::Ctx<'_>,
    params: &serde_json::Value,
    inputs: &crate::flow::Inputs<'_>,
) -> Result<Vec<crate::flow::Value>> {
    use crate::flow::Value;
    let params: Params = crate::stage::params(params)?;
    let certified_mm = ctx.session.meta.reference.as_ref().map(|r| r.diameter_mm);
    Ok(vec![Value::Sphere(std::sync::Arc::new(scan(
        inputs.get("points", Value::as_point_cloud)?,
        inputs.opt("calibration", Value::as_calibration),
        certified_mm,
        &params,
    )?))])
}

/// The sphere of a scan's point cloud; with the calibration, its uncertainty includes the
/// calibration's own.
pub fn scan(
    cloud: &crate::flow::PointCloud,
    calibration: Option<&crate::calibrate::Calibration>,
    certified_mm: Option<f64>,
    params: &Params,
) -> Result<crate::calibrate::Scan> {
    let all: Vec<Point3<f64>> = cloud
        .points
        .iter()
        .flat_map(|p| p.base_mm.iter().copied())
        .collect();
    let seen: Vec<Seen> = cloud
        .points
        .iter()
        .flat_map(|f| {
            std::iter::repeat_n(
                Seen {
                    camera_mm: f.camera_base_mm,
                    sheet_normal: f.sheet_normal_base,
                },
                f.base_mm.len(),
            )
        })
        .collect();
    let sphere = fit(&all, Some(&seen), certified_mm, params)?;
    let scan = crate::calibrate::Scan {
        frames: cloud.frames,
        frames_without_stripe: cloud.frames_without_stripe.clone(),
        points: cloud.points.clone(),
        sphere,
    };
    Ok(match calibration {
        Some(c) => with_calibration_uncertainty(scan, &c.refined),
        None => scan,
    })
}

/// Adds the calibration's own uncertainty (camera, X, plane, with their correlations) to the
/// sphere's, which the fit alone would understate: `Cov = G·Σθ·Gᵀ + Cov_fit`.
fn with_calibration_uncertainty(
    mut scan: crate::calibrate::Scan,
    refined: &crate::joint_refine::Refined,
) -> crate::calibrate::Scan {
    use crate::cloud;
    let (Some(x), Some((n, d)), Some(xi), Some(pi), Some((e1, e2))) = (
        refined.hand_eye,
        refined.plane,
        refined.x_index,
        refined.plane_index,
        refined.plane_basis,
    ) else {
        return scan;
    };
    let kept = scan.kept_observations(&x);
    let np = crate::solve::params::NormalParam { n0: n, e1, e2 };
    let theta = cloud::theta(&refined.camera, d);
    let rays = cloud::RayBase::new(&kept, &theta);
    let at = |th: &[f64]| cloud::points_at(&kept, &x, &np, th, Some(&rays));
    let Some((g, _)) = sensitivity(&at, &theta, &cloud::THETA_STEPS, &scan.sphere.center_mm) else {
        return scan;
    };
    let sigma = cloud::theta_covariance(&refined.full_cov, xi, pi);
    let cal = &g * sigma * g.transpose();
    let s = &mut scan.sphere;
    for k in 0..3 {
        s.center_sd_mm[k] = (s.center_sd_mm[k].powi(2) + cal[(k, k)].max(0.0)).sqrt();
    }
    s.diameter_sd_mm = (s.diameter_sd_mm.powi(2) + 4.0 * cal[(3, 3)].max(0.0)).sqrt();
    scan
}
