//! The sphere from points: the table removed, a consensus start from nearby samples, geometric least squares with trimming and the geometry cut, and the figures.

use nalgebra::{DMatrix, DVector, Point3, Vector3};

use robocal_core::solve::lm::{self, Residuals};

use super::encoders::{Encoders, with_encoder_noise};
use super::{Params, Seen, degenerate, figures, rms_of, thickness};
use crate::Result;
use crate::vocab::scan::Sphere as Fit;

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

pub(super) struct Geometric<'a> {
    pub(super) points: &'a [Point3<f64>],
    pub(super) idx: [usize; 4],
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
pub(super) fn radial(p: &Point3<f64>, x: &[f64]) -> (f64, [f64; 4], bool) {
    let v = p.coords - Vector3::new(x[0], x[1], x[2]);
    let n = v.norm();
    (n - x[3], [-v.x / n, -v.y / n, -v.z / n, -1.0], n > 0.0)
}

/// A small deterministic generator for the sampling (xorshift64*).
pub(super) struct Rng(u64);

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
pub(super) fn count_beating(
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
pub(super) fn without_table(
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

/// Fits the sphere; `certified_mm` is the reference diameter when the session has one,
/// `seen` (one per point) enables the geometry cut and the sheet's thickness effect in the
/// sds (`params.sheet_thickness`, see [`super::thickness`]), and `encoders` models the frames'
/// reading errors in the last fit.
pub fn fit(
    points: &[Point3<f64>],
    seen: Option<&[Seen]>,
    certified_mm: Option<f64>,
    params: &Params,
    encoders: Option<&Encoders<'_>>,
) -> Result<Fit> {
    let (f, pool) = fit_cut(points, seen, certified_mm, params)?;
    // The sheet's thickness: what its modelled bias would do to the fit, as an uncertainty
    // (see `thickness` for why it is not a correction).
    let effect = seen.filter(|_| params.sheet_thickness).and_then(|seen| {
        let r = f.diameter_mm / 2.0;
        let (moved, t) = thickness::moved(points, seen, &f.kept, &f.center_mm, r)?;
        let sub: Vec<Point3<f64>> = pool.iter().map(|&k| moved[k]).collect();
        let g = refine_from(&sub, certified_mm, params, (f.center_mm, r)).ok()?;
        Some(Effect {
            diameter_mm: g.diameter_mm - f.diameter_mm,
            centre_mm: g.center_mm - f.center_mm,
            sigma_mm: t.sigma2_mm2.sqrt(),
        })
    });
    let f = match &effect {
        Some(e) => e.applied(f),
        None => f,
    };
    match encoders {
        Some(enc) if enc.sigma_deg > 0.0 => {
            let g = with_encoder_noise(points, f, &pool, certified_mm, params, enc)?;
            Ok(match &effect {
                Some(e) => e.applied(g),
                None => g,
            })
        }
        _ => Ok(f),
    }
}

/// What correcting each point for the sheet's modelled thickness bias would change in the fit.
struct Effect {
    diameter_mm: f64,
    centre_mm: Vector3<f64>,
    sigma_mm: f64,
}

impl Effect {
    /// The fit `g` with the effect added to its standard deviations (as a standard
    /// uncertainty equal to the whole effect: `thickness` says why) and recorded.
    fn applied(&self, mut g: Fit) -> Fit {
        g.diameter_sd_mm = g.diameter_sd_mm.hypot(self.diameter_mm);
        for k in 0..3 {
            g.center_sd_mm[k] = g.center_sd_mm[k].hypot(self.centre_mm[k]);
        }
        g.sheet = Some(crate::vocab::scan::SheetEffect {
            sigma_mm: self.sigma_mm,
            diameter_effect_mm: self.diameter_mm,
            centre_effect_mm: self.centre_mm.norm(),
        });
        g
    }
}

/// The robust fit and, with `seen`, the geometry cut; also returns the points the cut let
/// through (all of them without `seen`).
pub(super) fn fit_cut(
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
pub(super) fn fit_points(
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
pub(super) const CONSENSUS_POINTS: usize = 4096;

/// The points the random searches (the table's plane, the start sphere) score their candidates
/// on: every k-th point of the cloud, at most [`CONSENSUS_POINTS`], so every frame has its
/// share. A candidate only has to find the table, or a start inside the fit's basin, and a
/// count over a few thousand points ranks candidates as the whole cloud's would, where counting
/// all 20 000 points of a `paper` scan for each of 700 candidates was a third of the stage.
pub(super) fn consensus_sample(points: &[Point3<f64>]) -> Vec<Point3<f64>> {
    let every = points.len().div_ceil(CONSENSUS_POINTS).max(1);
    points.iter().step_by(every).copied().collect()
}

/// Draws per neighbour before a seed is given up as isolated.
pub(super) const NEIGHBOUR_TRIES: usize = 64;

/// The random search for a start: the table removed, then the algebraic sphere of 4 nearby
/// points that explains the most points (of the [`consensus_sample`]).
pub(super) fn search(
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
pub(super) fn refine_from(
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
        let sigma = robocal_core::solve::robust_sigma(&inl_res);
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
