//! The last fit with each frame's encoder reading errors as unknowns under their prior, eliminated frame by frame.

use nalgebra::{Matrix6, Point3, Vector3, Vector6};

use robocal_core::kinematics::point_jacobian;

use super::{Params, degenerate, figures};
use crate::Result;
use crate::vocab::scan::Sphere as Fit;

/// The scan frames' encoder noise, for [`fit`]: each frame's readings are off by an unknown
/// `u_k` (degrees, independent, sd `sigma_deg` on every joint), which moves all of that
/// frame's points together.
#[derive(Debug, Clone, Copy)]
pub struct Encoders<'a> {
    pub sigma_deg: f64,
    /// The frame (index into `axes`) of each point given to [`fit`].
    pub frame_of: &'a [usize],
    /// Each frame's joint axes, base frame (axis, origin in mm), as
    /// [`robocal_core::kinematics::DhChain::joint_axes`] gives them.
    pub axes: &'a [[(Vector3<f64>, Vector3<f64>); 6]],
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
pub(super) fn with_encoder_noise(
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
        let limit = params.trim_sigmas * robocal_core::solve::robust_sigma(&inl).max(1e-9);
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
pub(super) fn solve_frames(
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
pub(super) type JacobianOf = std::collections::HashMap<usize, nalgebra::Matrix3x6<f64>>;

/// The smallest point noise the encoder model assumes, mm.
pub(super) const MIN_POINT_SD_MM: f64 = 1e-4;

/// One frame's points and how they move with its readings.
pub(super) struct Frame {
    pub(super) frame: usize,
    pub(super) points: Vec<Vector3<f64>>,
    /// `∂p/∂q` of each point, mm per degree.
    pub(super) g: Vec<nalgebra::Matrix3x6<f64>>,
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
pub(super) struct Encoded {
    pub(super) s: nalgebra::Vector4<f64>,
    pub(super) u: Vec<Vector6<f64>>,
}

/// The whitened cost at `x`.
pub(super) fn encoded_cost(frames: &[Frame], x: &Encoded, sigma_p: f64, sigma_u: f64) -> f64 {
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
pub(super) type Eliminated = (Matrix6<f64>, nalgebra::SMatrix<f64, 4, 6>, Vector6<f64>);

pub(super) fn reduced_normal_equations(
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
pub(super) fn gauss_newton(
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
