//! Stage `sphere_fit`: the reference sphere from the scan's point cloud.
//!
//! 1. **Start.** The table is removed first: the plane that random triples of points find
//!    holding the most points (when it holds a fifth of them or more). Then random samples of
//!    4 nearby points (a seed and three points drawn among those within a sphere's diameter
//!    of it) give algebraic spheres (`|p|² + D·p + E = 0`, linear); the one that
//!    explains most points within a tolerance — and, with a certificate, has about its
//!    diameter — wins. Both searches count on an even sample of a few thousand points.
//! 2. **Geometric least squares** of the radial residuals `|p − c| − r` over the inliers,
//!    with points beyond 3 robust sigmas dropped, repeated.
//! 3. **Geometry cut.** Where the sheet meets the sphere at a grazing angle, or the camera
//!    sees the surface at a grazing angle, the stripe's profile is stretched and skewed by the
//!    curvature (its light falls off with the cosine of incidence across its width), and its
//!    centre no longer marks the sheet's centre: such points are dropped, and the fit repeated.
//! 4. **The encoders' noise** (when the calibration estimated it, and the frames have joint
//!    readings): each frame's readings are off by their own small errors, which move all of
//!    that frame's points together, by about 0.04 mm at 0.005° on the HP3. The plain fit takes
//!    that for independent point noise: its diameter scatters by several hundredths of a mm and
//!    its sds are several times too small. The last fit has each frame's six reading errors as
//!    unknowns under that prior (eliminated frame by frame), and is trimmed again.
//! 5. **Figures** (ISO 10360-style, VDI/VDE 2634): size error PS = fitted − certified diameter,
//!    form error PF = range of the radial residuals (after each frame's correction, where 4
//!    applies), RMS of the residuals; standard deviations of the centre and diameter from the
//!    fit.

use nalgebra::{DMatrix, DVector, Matrix6, Point3, Vector3, Vector6};

use crate::kinematics::point_jacobian;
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
        let (value, row, ok) = radial(&self.points[b], x);
        r[0] = value;
        jac[..4].copy_from_slice(&row);
        ok
    }
    fn one_row_blocks(&self) -> bool {
        true
    }
    fn eval_rows(&self, first: usize, x: &[f64], r: &mut [f64], rows: &mut [f64]) -> bool {
        let mut all = true;
        let points = self.points.iter().skip(first);
        for ((p, r), out) in points.zip(r).zip(rows.chunks_exact_mut(4)) {
            let (value, row, ok) = radial(p, x);
            *r = value;
            out.copy_from_slice(&row);
            all &= ok;
        }
        all
    }
}

/// A point's radial residual at `x = [c, R]` and its derivatives ([`Geometric`]); false at
/// the centre itself, where the direction is undefined.
#[inline(always)]
fn radial(p: &Point3<f64>, x: &[f64]) -> (f64, [f64; 4], bool) {
    let v = p.coords - Vector3::new(x[0], x[1], x[2]);
    let n = v.norm();
    (n - x[3], [-v.x / n, -v.y / n, -v.z / n, -1.0], n > 0.0)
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
/// `probe` is the [`consensus_sample`] of `points`, which the candidates are scored on.
fn without_table(
    points: &[Point3<f64>],
    probe: &[Point3<f64>],
    params: &Params,
    rng: &mut Rng,
) -> Vec<Point3<f64>> {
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
        if let Some(count) = count_beating(probe, beat, |p| {
            (n.dot(&p.coords) + d).abs() < params.start_tolerance_mm
        }) {
            best = Some((count, n, d));
        }
    }
    match best {
        Some((count, n, d)) if count * 5 >= probe.len() => points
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

/// The scan frames' encoder noise, for [`fit`]: each frame's readings are off by an unknown
/// `u_k` (degrees, independent, sd `sigma_deg` on every joint), which moves all of that
/// frame's points together.
#[derive(Debug, Clone, Copy)]
pub struct Encoders<'a> {
    pub sigma_deg: f64,
    /// The frame (index into `axes`) of each point given to [`fit`].
    pub frame_of: &'a [usize],
    /// Each frame's joint axes, base frame (axis, origin in mm), as
    /// [`crate::kinematics::DhChain::joint_axes`] gives them.
    pub axes: &'a [[(Vector3<f64>, Vector3<f64>); 6]],
}

/// Fits the sphere; `certified_mm` is the reference diameter when the session has one,
/// `seen` (one per point) enables the geometry cut, and `encoders` models the frames'
/// reading errors in the last fit.
pub fn fit(
    points: &[Point3<f64>],
    seen: Option<&[Seen]>,
    certified_mm: Option<f64>,
    params: &Params,
    encoders: Option<&Encoders<'_>>,
) -> Result<Fit> {
    let (f, pool) = fit_cut(points, seen, certified_mm, params)?;
    match encoders {
        Some(e) if e.sigma_deg > 0.0 => {
            with_encoder_noise(points, f, &pool, certified_mm, params, e)
        }
        _ => Ok(f),
    }
}

/// The robust fit and, with `seen`, the geometry cut; also returns the points the cut let
/// through (all of them without `seen`).
fn fit_cut(
    points: &[Point3<f64>],
    seen: Option<&[Seen]>,
    certified_mm: Option<f64>,
    params: &Params,
) -> Result<(Fit, Vec<usize>)> {
    let first = fit_points(points, certified_mm, params, None)?;
    let Some(seen) = seen else {
        return Ok((first, (0..points.len()).collect()));
    };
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
    Ok((f, cut))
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

/// Points a candidate of the random searches is scored on (see [`consensus_sample`]).
const CONSENSUS_POINTS: usize = 4096;

/// The points the random searches (the table's plane, the start sphere) score their candidates
/// on: every k-th point of the cloud, at most [`CONSENSUS_POINTS`], so every frame has its
/// share. A candidate only has to find the table, or a start inside the fit's basin, and a
/// count over a few thousand points ranks candidates as the whole cloud's would, where counting
/// all 20 000 points of a `paper` scan for each of 700 candidates was a third of the stage.
fn consensus_sample(points: &[Point3<f64>]) -> Vec<Point3<f64>> {
    let every = points.len().div_ceil(CONSENSUS_POINTS).max(1);
    points.iter().step_by(every).copied().collect()
}

/// Draws per neighbour before a seed is given up as isolated.
const NEIGHBOUR_TRIES: usize = 64;

/// The random search for a start: the table removed, then the algebraic sphere of 4 nearby
/// points that explains the most points (of the [`consensus_sample`]).
fn search(
    points: &[Point3<f64>],
    certified_mm: Option<f64>,
    params: &Params,
) -> Result<(Point3<f64>, f64)> {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let probe = consensus_sample(points);
    let candidates = without_table(points, &probe, params, &mut rng);
    if candidates.len() < 4 {
        return Err(degenerate(format!(
            "{} of {} scan points are off the table plane; a sphere needs 4 or more",
            candidates.len(),
            points.len()
        )));
    }
    let reach = certified_mm.unwrap_or(50.0);
    let reach2 = reach * reach;
    let mut best: Option<(usize, Point3<f64>, f64)> = None;
    for _ in 0..params.samples {
        let seed = candidates[rng.below(candidates.len())];
        // Three points drawn uniformly among the candidates within `reach` of the seed, by
        // rejection: once the table is gone nearly every candidate is on the ball, so a draw
        // or two finds one, where listing the neighbourhood (a k-d tree query) returned most
        // of the cloud for every sample. A seed with too few neighbours is skipped.
        let mut s = vec![seed];
        for _ in 0..3 {
            let near = (0..NEIGHBOUR_TRIES)
                .map(|_| candidates[rng.below(candidates.len())])
                .find(|p| (p - seed).norm_squared() <= reach2);
            match near {
                Some(p) => s.push(p),
                None => break,
            }
        }
        if s.len() < 4 {
            continue;
        }
        let Some((c, r)) = algebraic(&s) else {
            continue;
        };
        if let Some(dc) = certified_mm
            && ((2.0 * r - dc) / dc).abs() > params.diameter_tolerance
        {
            continue;
        }
        let beat = best.map(|b| b.0);
        if let Some(count) = count_beating(&probe, beat, |p| {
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
    let cov = s
        .covariance_unit(4)
        .ok_or_else(|| degenerate("the points do not determine the sphere (too small an arc?)"))?;
    let s2 = rms_of(&res).powi(2) * n / (n - 4.0).max(1.0);
    Ok(figures(
        c,
        x[3],
        |j| cov[(j, j)] * s2,
        &res,
        certified_mm,
        idx,
        points.len(),
    ))
}

fn rms_of(res: &[f64]) -> f64 {
    (res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64).sqrt()
}

/// The fit of centre `c` and radius `r` with variances `var(j)` of (c, r) and the residuals
/// of the `kept` points.
fn figures(
    c: Point3<f64>,
    r: f64,
    var: impl Fn(usize) -> f64,
    res: &[f64],
    certified_mm: Option<f64>,
    kept: Vec<usize>,
    points: usize,
) -> Fit {
    let pf =
        res.iter().copied().fold(f64::MIN, f64::max) - res.iter().copied().fold(f64::MAX, f64::min);
    let sd = |j: usize| var(j).max(0.0).sqrt();
    let diameter = 2.0 * r;
    Fit {
        center_mm: c,
        diameter_mm: diameter,
        center_sd_mm: [sd(0), sd(1), sd(2)],
        diameter_sd_mm: 2.0 * sd(3),
        ps_mm: certified_mm.map(|d| diameter - d),
        pf_mm: pf,
        rms_mm: rms_of(res),
        inliers: kept.len(),
        kept,
        points,
    }
}

/// The last fit with each frame's reading errors as unknowns. The points of frame k are
/// `p + G·u_k`, with `G = ∂p/∂q` (3 × 6, mm per degree, from the frame's joint axes) and `u_k`
/// the frame's reading errors under a prior of sd σ; the fit minimises
///
/// ```text
/// Σ_points (|p + G·u_k − c| − R)² / σ_p²  +  Σ_frames |u_k|² / σ²
/// ```
///
/// by Gauss–Newton with each `u_k` eliminated (a Schur complement per frame), so the cost is
/// linear in the frames. σ_p, the points' own noise, is estimated from the residuals with
/// each `u_k` counted as up to 6 parameters. The covariance of (c, R) is the inverse of the
/// reduced normal matrix: it includes the encoders' noise, which the plain fit leaves out
/// (the plain fit sees one frame's 0.04 mm displacement as 150 independent errors).
fn with_encoder_noise(
    points: &[Point3<f64>],
    plain: Fit,
    pool: &[usize],
    certified_mm: Option<f64>,
    params: &Params,
    enc: &Encoders<'_>,
) -> Result<Fit> {
    for &k in pool {
        let f = *enc
            .frame_of
            .get(k)
            .ok_or_else(|| degenerate(format!("point {k} has no frame in the encoder model")))?;
        if f >= enc.axes.len() {
            return Err(degenerate(format!(
                "point {k}'s frame {f} has no joint axes"
            )));
        }
    }
    // The candidates: the points the geometry cut kept, near the plain fit's sphere (the
    // plain fit's trim, widened by the encoders' scatter, let worse points in and may have
    // dropped good ones of a displaced frame); trimmed again below with the frames corrected.
    let c0 = plain.center_mm;
    let r0 = plain.diameter_mm / 2.0;
    let pool: Vec<usize> = pool
        .iter()
        .copied()
        .filter(|&k| ((points[k] - c0).norm() - r0).abs() < 3.0 * params.start_tolerance_mm)
        .collect();
    // Each candidate's ∂p/∂q, computed once for every round of the trim (every point the
    // rounds fit or test is a candidate or one of the plain fit's).
    let jacobian = |k: usize| point_jacobian(&enc.axes[enc.frame_of[k]], &points[k].coords);
    let g_of: JacobianOf = pool
        .iter()
        .chain(&plain.kept)
        .map(|&k| (k, jacobian(k)))
        .collect();
    let g = |k: usize| g_of.get(&k).copied().unwrap_or_else(|| jacobian(k));
    let mut s = nalgebra::Vector4::new(c0.x, c0.y, c0.z, r0);
    let mut u_of: std::collections::BTreeMap<usize, Vector6<f64>> = Default::default();
    let mut idx = plain.kept.clone();
    let mut solved = None;
    for _ in 0..4 {
        let (frames, x, sigma_p) = solve_frames(points, &idx, s, &u_of, enc, &g)?;
        s = x.s;
        for (f, u) in frames.iter().zip(&x.u) {
            u_of.insert(f.frame, *u);
        }
        let c = Vector3::new(s[0], s[1], s[2]);
        let residual = |k: usize| {
            let p = points[k].coords;
            let moved = match u_of.get(&enc.frame_of[k]) {
                Some(u) => p + g(k) * u,
                None => p,
            };
            (moved - c).norm() - s[3]
        };
        let inl: Vec<f64> = idx.iter().map(|&k| residual(k)).collect();
        let limit = params.trim_sigmas * crate::solve::robust_sigma(&inl).max(1e-9);
        let next: Vec<usize> = pool
            .iter()
            .copied()
            .filter(|&k| residual(k).abs() <= limit)
            .collect();
        let stable = next == idx;
        solved = Some((frames, x, sigma_p, std::mem::replace(&mut idx, next)));
        if stable {
            break;
        }
    }
    let (frames, x, sigma_p, kept) = solved.ok_or_else(|| degenerate("no fit ran"))?;
    let (x, info) = gauss_newton(&frames, x, sigma_p, enc.sigma_deg)?;
    let cov = info.try_inverse().ok_or_else(|| {
        degenerate("the points do not determine the sphere with the encoders' noise")
    })?;
    let res: Vec<f64> = frames
        .iter()
        .zip(&x.u)
        .flat_map(|(f, u)| f.residuals(&x.s, u))
        .collect();
    let c = Point3::new(x.s[0], x.s[1], x.s[2]);
    Ok(figures(
        c,
        x.s[3],
        |j| cov[(j, j)],
        &res,
        certified_mm,
        kept,
        plain.points,
    ))
}

/// Groups the points `idx` by frame and solves the sphere and each frame's reading errors from
/// `s` and the errors `u_of` found so far, with σ_p estimated; returns the frames, the
/// solution and σ_p.
fn solve_frames(
    points: &[Point3<f64>],
    idx: &[usize],
    s: nalgebra::Vector4<f64>,
    u_of: &std::collections::BTreeMap<usize, Vector6<f64>>,
    enc: &Encoders<'_>,
    jacobian: &impl Fn(usize) -> nalgebra::Matrix3x6<f64>,
) -> Result<(Vec<Frame>, Encoded, f64)> {
    let mut by_frame: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
    for &k in idx {
        by_frame.entry(enc.frame_of[k]).or_default().push(k);
    }
    let frames: Vec<Frame> = by_frame
        .into_iter()
        .map(|(f, idx)| Frame::new(f, points, &idx, jacobian))
        .collect();
    let n: usize = frames.iter().map(|f| f.points.len()).sum();
    let used: usize = frames.iter().map(|f| f.points.len().min(6)).sum();
    let dof = n.saturating_sub(4 + used);
    if dof < 10 {
        return Err(degenerate(format!(
            "{n} points in {} frames leave {dof} degrees of freedom once each frame's readings are free",
            frames.len()
        )));
    }
    let mut x = Encoded {
        s,
        u: frames
            .iter()
            .map(|f| u_of.get(&f.frame).copied().unwrap_or_else(Vector6::zeros))
            .collect(),
    };
    let rms = |x: &Encoded| {
        let sum_r2: f64 = frames
            .iter()
            .zip(&x.u)
            .flat_map(|(f, u)| f.residuals(&x.s, u))
            .map(|r| r * r)
            .sum();
        (sum_r2 / dof as f64).sqrt()
    };
    // Below any stripe's noise; the floor keeps the reduced normal equations well conditioned
    // on exact data, where each frame's free readings would otherwise cancel the points'
    // information in the Schur complement.
    let mut sigma_p = rms(&x).max(MIN_POINT_SD_MM);
    for _ in 0..5 {
        x = gauss_newton(&frames, x, sigma_p, enc.sigma_deg)?.0;
        let next = rms(&x).max(MIN_POINT_SD_MM);
        let settled = (next / sigma_p - 1.0).abs() < 1e-3;
        sigma_p = next;
        if settled {
            break;
        }
    }
    Ok((frames, x, sigma_p))
}

/// Each point's `∂p/∂q` (mm per degree), by index.
type JacobianOf = std::collections::HashMap<usize, nalgebra::Matrix3x6<f64>>;

/// The smallest point noise the encoder model assumes, mm.
const MIN_POINT_SD_MM: f64 = 1e-4;

/// One frame's points and how they move with its readings.
struct Frame {
    frame: usize,
    points: Vec<Vector3<f64>>,
    /// `∂p/∂q` of each point, mm per degree.
    g: Vec<nalgebra::Matrix3x6<f64>>,
}

impl Frame {
    fn new(
        frame: usize,
        points: &[Point3<f64>],
        idx: &[usize],
        jacobian: &impl Fn(usize) -> nalgebra::Matrix3x6<f64>,
    ) -> Self {
        let g = idx.iter().map(|&k| jacobian(k)).collect();
        let points: Vec<Vector3<f64>> = idx.iter().map(|&k| points[k].coords).collect();
        Self { frame, points, g }
    }

    fn residuals<'a>(
        &'a self,
        s: &'a nalgebra::Vector4<f64>,
        u: &'a Vector6<f64>,
    ) -> impl Iterator<Item = f64> + 'a {
        let c = Vector3::new(s[0], s[1], s[2]);
        self.points
            .iter()
            .zip(&self.g)
            .map(move |(p, g)| (p + g * u - c).norm() - s[3])
    }
}

/// Sphere (c, R) and each frame's reading errors.
#[derive(Debug, Clone)]
struct Encoded {
    s: nalgebra::Vector4<f64>,
    u: Vec<Vector6<f64>>,
}

/// The whitened cost at `x`.
fn encoded_cost(frames: &[Frame], x: &Encoded, sigma_p: f64, sigma_u: f64) -> f64 {
    frames
        .iter()
        .zip(&x.u)
        .map(|(f, u)| {
            f.residuals(&x.s, u)
                .map(|r| (r / sigma_p).powi(2))
                .sum::<f64>()
                + u.norm_squared() / (sigma_u * sigma_u)
        })
        .sum()
}

/// The normal equations at `x` with each frame's `u_k` eliminated: the reduced matrix and
/// right-hand side of (c, R), and per frame what gives back its step
/// (`H_uu⁻¹`, `H_su`, `g_u`).
type Eliminated = (Matrix6<f64>, nalgebra::SMatrix<f64, 4, 6>, Vector6<f64>);

fn reduced_normal_equations(
    frames: &[Frame],
    x: &Encoded,
    sigma_p: f64,
    sigma_u: f64,
) -> Result<(
    nalgebra::Matrix4<f64>,
    nalgebra::Vector4<f64>,
    Vec<Eliminated>,
)> {
    use nalgebra::{Matrix4, SMatrix, Vector4};
    let prior = Matrix6::identity() / (sigma_u * sigma_u);
    let c = Vector3::new(x.s[0], x.s[1], x.s[2]);
    let mut reduced = Matrix4::zeros();
    let mut rhs = Vector4::zeros();
    let mut eliminated = Vec::with_capacity(frames.len());
    for (f, u) in frames.iter().zip(&x.u) {
        let mut hss = Matrix4::zeros();
        let mut hsu = SMatrix::<f64, 4, 6>::zeros();
        let mut huu = prior;
        let mut gs = Vector4::zeros();
        let mut gu = prior * u;
        for (p, g) in f.points.iter().zip(&f.g) {
            let v = p + g * u - c;
            let d = v.norm();
            if !(d > 0.0) {
                return Err(degenerate("a scan point sits at the sphere's centre"));
            }
            let nrm = v / d;
            let r = (d - x.s[3]) / sigma_p;
            let a = Vector4::new(-nrm.x, -nrm.y, -nrm.z, -1.0) / sigma_p;
            let b = (g.transpose() * nrm) / sigma_p;
            hss += a * a.transpose();
            hsu += a * b.transpose();
            huu += b * b.transpose();
            gs += a * r;
            gu += b * r;
        }
        let huu_inv = huu
            .cholesky()
            .ok_or_else(|| degenerate("a frame's reading errors are not determined"))?
            .inverse();
        let k = hsu * huu_inv;
        reduced += hss - k * hsu.transpose();
        rhs -= gs - k * gu;
        eliminated.push((huu_inv, hsu, gu));
    }
    Ok((reduced, rhs, eliminated))
}

/// Gauss–Newton on the frames' problem with step halving; returns the solution and the
/// reduced normal matrix of (c, R) there (whitened: its inverse is the covariance).
fn gauss_newton(
    frames: &[Frame],
    mut x: Encoded,
    sigma_p: f64,
    sigma_u: f64,
) -> Result<(Encoded, nalgebra::Matrix4<f64>)> {
    let mut cost = encoded_cost(frames, &x, sigma_p, sigma_u);
    if !cost.is_finite() {
        return Err(degenerate("the sphere's residuals are not finite"));
    }
    for _ in 0..50 {
        let (reduced, rhs, eliminated) = reduced_normal_equations(frames, &x, sigma_p, sigma_u)?;
        let ds = reduced
            .cholesky()
            .ok_or_else(|| degenerate("the points do not determine the sphere"))?
            .solve(&rhs);
        let du: Vec<Vector6<f64>> = eliminated
            .iter()
            .map(|(hi, hsu, gu)| -(hi * (gu + hsu.transpose() * ds)))
            .collect();
        let mut step = 1.0;
        let mut accepted = None;
        for _ in 0..20 {
            let trial = Encoded {
                s: x.s + ds * step,
                u: x.u.iter().zip(&du).map(|(u, d)| u + d * step).collect(),
            };
            let tc = encoded_cost(frames, &trial, sigma_p, sigma_u);
            if tc <= cost {
                accepted = Some((trial, tc));
                break;
            }
            step *= 0.5;
        }
        let Some((trial, tc)) = accepted else { break };
        let done = ds.norm() * step < 1e-10 || cost - tc <= 1e-12 * cost;
        x = trial;
        cost = tc;
        if done {
            break;
        }
    }
    let (reduced, _, _) = reduced_normal_equations(frames, &x, sigma_p, sigma_u)?;
    Ok((x, reduced))
}

/// How the fitted sphere moves with the calibration: `G = ∂(centre, radius)/∂θ` (4 × p) for
/// the points of `obs` under `model` (the calibration θ, [`crate::cloud::PointModel`]), from each
/// point's derivatives in closed form and the linearised geometric fit, and `(JᵀJ)⁻¹` of the
/// fit (4 × 4), so that `Cov(centre, radius) = G·Σθ·Gᵀ + σ²·(JᵀJ)⁻¹` for point noise σ along
/// the radius.
///
/// An observation with no point at θ (its ray misses the laser plane, or its pixel cannot be
/// undistorted) is left out of both. Its row used to be NaN, which made every entry of `G`
/// NaN; the uncertainty's `max(0.0)` then turned the calibration's share into nothing, and the
/// sphere's standard deviations were reported without it.
pub fn sensitivity(
    model: &crate::cloud::PointModel,
    obs: &[crate::cloud::Observed],
    center: &Point3<f64>,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let rows: Vec<(Vector3<f64>, _)> = obs
        .iter()
        .filter_map(|o| {
            let (p, jac) = model.point_jacobian(o)?;
            let u = (p - center).normalize();
            Some((u, u.transpose() * jac))
        })
        .collect();
    let mut dr = DMatrix::zeros(rows.len(), crate::cloud::THETA_LEN);
    for (k, (_, row)) in rows.iter().enumerate() {
        dr.row_mut(k).copy_from(row);
    }
    let normals: Vec<Vector3<f64>> = rows.iter().map(|(u, _)| *u).collect();
    response(&normals, &dr)
}

/// The linearised geometric fit's response to radial moves `dr` (n × p) of points whose
/// outward normals are `normals`: `G = −(JᵀJ)⁻¹·Jᵀ·dr` (4 × p), and `(JᵀJ)⁻¹`.
fn response(normals: &[Vector3<f64>], dr: &DMatrix<f64>) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let mut js = DMatrix::zeros(normals.len(), 4);
    for (k, u) in normals.iter().enumerate() {
        js[(k, 0)] = -u.x;
        js[(k, 1)] = -u.y;
        js[(k, 2)] = -u.z;
        js[(k, 3)] = -1.0;
    }
    let jtj_inv = (js.transpose() * &js).try_inverse()?;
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
    /// The frames' encoder noise, when it is to be modelled.
    pub encoders: Option<Encoders<'a>>,
}

impl crate::stage::Stage for SphereFit {
    const KIND: &'static str = "sphere_fit";
    type Params = Params;
    type Input<'a> = Input<'a>;
    type Output = Fit;
    fn run(params: &Params, i: Input<'_>) -> Result<Fit> {
        fit(
            i.points,
            i.seen,
            i.certified_mm,
            params,
            i.encoders.as_ref(),
        )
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
    // The encoders' noise, as the calibration estimated it, moves each frame's points
    // together; with the frames' joint axes the fit models it.
    let sigma_deg = calibration
        .and_then(|c| c.refined.kinematics.as_ref())
        .and_then(|k| k.encoder_sigma_deg)
        .filter(|s| *s > 0.0);
    let axes: Option<Vec<_>> = cloud.points.iter().map(|f| f.joint_axes).collect();
    let frame_of: Vec<usize> = cloud
        .points
        .iter()
        .enumerate()
        .flat_map(|(k, f)| std::iter::repeat_n(k, f.base_mm.len()))
        .collect();
    let encoders = match (sigma_deg, &axes) {
        (Some(sigma_deg), Some(axes)) => Some(Encoders {
            sigma_deg,
            frame_of: &frame_of,
            axes,
        }),
        _ => None,
    };
    let sphere = fit(&all, Some(&seen), certified_mm, params, encoders.as_ref())?;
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

/// Adds the calibration's own uncertainty to the sphere's, which the fit alone would
/// understate: `Cov = G·Σ·Gᵀ + Cov_fit`, over the camera, X, the laser plane and the θ0
/// corrections where they were estimated. Where one fit gave them all (the one-stage problem),
/// Σ has their correlations; after the pose-space fit, the camera and the plane come from the
/// images and X and θ0 from the views' poses, and the two groups are taken as independent.
fn with_calibration_uncertainty(
    mut scan: crate::calibrate::Scan,
    refined: &crate::joint_refine::Refined,
) -> crate::calibrate::Scan {
    use crate::cloud;
    let (Some(x), Some((n, d)), Some(pi), Some((e1, e2))) = (
        refined.hand_eye,
        refined.plane,
        refined.plane_index,
        refined.plane_basis,
    ) else {
        return scan;
    };
    let Some(sigma) = calibration_covariance(refined, pi) else {
        return scan;
    };
    let kept = scan.kept_observations(&x);
    let np = crate::solve::params::NormalParam { n0: n, e1, e2 };
    let theta = cloud::theta(&refined.camera, d);
    let Some(model) = cloud::PointModel::new(&x, &np, &theta) else {
        return scan;
    };
    let Some((g, _)) = sensitivity(&model, &kept, &scan.sphere.center_mm) else {
        return scan;
    };
    let g = if sigma.nrows() > cloud::THETA_LEN {
        let Some(gc) = theta0_response(&scan) else {
            return scan;
        };
        let mut both = DMatrix::zeros(4, cloud::THETA_LEN + 6);
        both.columns_mut(0, cloud::THETA_LEN).copy_from(&g);
        both.columns_mut(cloud::THETA_LEN, 6).copy_from(&gc);
        both
    } else {
        g
    };
    let cal = &g * sigma * g.transpose();
    let s = &mut scan.sphere;
    for k in 0..3 {
        s.center_sd_mm[k] = (s.center_sd_mm[k].powi(2) + cal[(k, k)].max(0.0)).sqrt();
    }
    s.diameter_sd_mm = (s.diameter_sd_mm.powi(2) + 4.0 * cal[(3, 3)].max(0.0)).sqrt();
    scan
}

/// The covariance of `[camera (8), X (6), plane (3)]` (the order of θ, `cloud::THETA_LEN`), then
/// the six θ0 corrections (degrees) when the calibration estimated them; `None` without X's.
fn calibration_covariance(
    r: &crate::joint_refine::Refined,
    plane_index: usize,
) -> Option<DMatrix<f64>> {
    let full = &r.full_cov;
    let kin = r.kinematics.as_ref();
    if let Some(xi) = r.x_index {
        let mut idx: Vec<usize> = (0..8)
            .chain(xi..xi + 6)
            .chain(plane_index..plane_index + 3)
            .collect();
        if let Some(k0) = kin.and_then(|k| k.index) {
            idx.extend(k0..k0 + 6);
        }
        return Some(DMatrix::from_fn(idx.len(), idx.len(), |a, b| {
            full[(idx[a], idx[b])]
        }));
    }
    // X (and θ0) from the pose-space fit; the camera and the plane from the images.
    let xz = r.hand_eye_cov.as_ref()?;
    let theta0 = kin
        .filter(|k| k.index.is_none())
        .and_then(|k| Some((&k.cov_deg2, k.hand_eye_cross_deg.as_ref()?)));
    let len = crate::cloud::THETA_LEN + if theta0.is_some() { 6 } else { 0 };
    let mut s = DMatrix::zeros(len, len);
    let from: Vec<usize> = (0..8).chain(plane_index..plane_index + 3).collect();
    let to: Vec<usize> = (0..8).chain(14..17).collect();
    for (a, &fa) in from.iter().enumerate() {
        for (b, &fb) in from.iter().enumerate() {
            s[(to[a], to[b])] = full[(fa, fb)];
        }
    }
    s.view_mut((8, 8), (6, 6))
        .copy_from(&xz.view((0, 0), (6, 6)));
    if let Some((c, cross)) = theta0 {
        let t0 = crate::cloud::THETA_LEN;
        s.view_mut((t0, t0), (6, 6)).copy_from(c);
        s.view_mut((8, t0), (6, 6)).copy_from(cross);
        s.view_mut((t0, 8), (6, 6)).copy_from(&cross.transpose());
    }
    Some(s)
}

/// `G_c = ∂(centre, radius)/∂c` (4 × 6, per degree) for the θ0 corrections: a kept point
/// moves by `∂p/∂c_j = −(π/180)·ω_j × (p − o_j)` (θ = reading − θ0) with its frame's joint
/// axes. `None` when a frame has no joint readings.
fn theta0_response(scan: &crate::calibrate::Scan) -> Option<DMatrix<f64>> {
    let mut at: Vec<(Point3<f64>, usize)> = Vec::new();
    for (f, frame) in scan.points.iter().enumerate() {
        at.extend(frame.base_mm.iter().map(|&p| (p, f)));
    }
    let c = scan.sphere.center_mm;
    let kept = &scan.sphere.kept;
    let mut normals = Vec::with_capacity(kept.len());
    let mut dr = DMatrix::zeros(kept.len(), 6);
    for (row, &k) in kept.iter().enumerate() {
        let (p, f) = *at.get(k)?;
        let axes = scan.points[f].joint_axes?;
        let n = (p - c).normalize();
        let jac = point_jacobian(&axes, &p.coords);
        for j in 0..6 {
            dr[(row, j)] = -n.dot(&jac.column(j));
        }
        normals.push(n);
    }
    Some(response(&normals, &dr)?.0)
}
