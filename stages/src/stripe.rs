//! Stage `stripe`: sub-pixel centres of the laser stripe.
//!
//! The stripe is measured across itself: along image rows when it runs closer to vertical,
//! along columns otherwise (a centre found along any transversal of a straight, symmetric
//! profile lies on its centre line). Each profile's centre is the centroid of the laser's
//! light over a window of ±3 profile widths around its peak, re-centred once.
//!
//! - **Calibration poses** have a board image at the same pose. The stripe image's ambient
//!   light may be dimmer than the board image's, so the laser's light is `S − k·B` with the
//!   ratio `k` fitted (robustly) away from the stripe — never assumed to be 1. Windows that
//!   touch a circle's edge in the board image are dropped: there the print's reflectance
//!   changes across the profile and would pull its centre.
//! - **Scan frames** have no such companion: each profile's background is the straight line
//!   through the window's two ends, and the scan direction is the one along which the stripe
//!   moves with depth, given by the laser plane. Where the stripe bends round the sphere, rows
//!   cross it obliquely and their centroids are biased; that bias is predicted from the
//!   neighbouring profiles and removed (`correct_obliquity`).
//!
//! Pixel coordinates as everywhere: centre of the top-left pixel at (0, 0).

use nalgebra::{Vector2, Vector3};

use crate::decode::Gray;

/// Parameters of `stripe`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "StripeParams")]
pub struct Params {
    /// A profile is measured when its peak exceeds this fraction of the stripe's typical peak.
    pub min_peak: f64,
    /// ... and this many times the noise of the laser image.
    pub min_snr: f64,
    /// Half-width of the centroid window in profile widths (sigma).
    pub window_sigmas: f64,
    /// Correct centres measured obliquely across a curved or shaded stripe (see
    /// `correct_obliquity`).
    pub oblique_correction: bool,
    /// Profiles crossing the stripe more obliquely than this (degrees from its normal) are
    /// dropped when the correction is on: beyond it the first-order model does not hold.
    pub max_obliquity_deg: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            min_peak: 0.25,
            min_snr: 8.0,
            window_sigmas: 3.0,
            oblique_correction: true,
            max_obliquity_deg: 50.0,
        }
    }
}

/// Stripe centres of one image.
#[derive(Debug, Clone, Default)]
pub struct Centres {
    pub pixels: Vec<Vector2<f64>>,
    /// Profiles measured along rows (true) or columns.
    pub along_rows: bool,
    /// Estimated profile width (Gaussian sigma), pixels.
    pub width_px: f64,
}

/// A grey level of a [`Plane`]: the decoded image's own `f32` (scan frames, read as they are)
/// or `f64` (the board's stripe image less its ambient light). Every computation is in `f64`
/// but the ridge search's response, `c − (l + r)/2`, which is in the level's own type: twice
/// the lanes per vector for `f32`, and exact there for the integer grey levels every decoder
/// but the colour ones gives (below 2²⁴; a luma of RGB is rounded to f32's 1e-7 already).
trait Level:
    Copy
    + Default
    + Into<f64>
    + PartialOrd
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
{
    const HALF: Self;
    const LOWEST: Self;
}
impl Level for f32 {
    const HALF: Self = 0.5;
    const LOWEST: Self = f32::MIN;
}
impl Level for f64 {
    const HALF: Self = 0.5;
    const LOWEST: Self = f64::MIN;
}

/// A float image for the profiles.
struct Plane<'a, P: Level> {
    w: usize,
    h: usize,
    data: &'a [P],
}

impl<P: Level> Plane<'_, P> {
    /// Line `line`'s pixel `k` as `f64` (along a row, or down a column), the orientation
    /// decided once: the pixel is `data[start + k·step]`.
    fn line_reader(&self, along_rows: bool, line: usize) -> impl Fn(usize) -> f64 + '_ {
        let (start, step) = if along_rows {
            (line * self.w, 1)
        } else {
            (line, self.w)
        };
        move |k| self.data[start + k * step].into()
    }
    fn lines(&self, along_rows: bool) -> (usize, usize) {
        if along_rows {
            (self.h, self.w)
        } else {
            (self.w, self.h)
        }
    }
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    percentile_in(&mut v, p)
}

/// [`percentile`] of values in a buffer the caller keeps (which is left reordered).
fn percentile_in(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    crate::solve::order_statistic(v, rank(v.len(), p)).unwrap_or(0.0)
}

/// The rank (0-based) [`percentile`] takes for fraction `p` of `len ≥ 1` values.
fn rank(len: usize, p: f64) -> usize {
    ((len - 1) as f64 * p).round() as usize
}

/// Stripe centres of a calibration pose, from its stripe image and its board image.
/// `Err` says why no stripe could be measured.
pub fn extract_on_board(
    stripe: &Gray,
    board: &Gray,
    params: &Params,
) -> std::result::Result<Centres, String> {
    let (w, h) = (stripe.width, stripe.height);
    if (board.width, board.height) != (w, h) {
        return Err("the stripe and board images differ in size".into());
    }
    // Ambient ratio k: the median of S/B over well-lit pixels (the stripe is a small part).
    let k = ambient_ratio(stripe, board)
        .ok_or("the board image is dark: the ambient light cannot be removed")?;
    let laser: Vec<f64> = stripe
        .data
        .iter()
        .zip(&board.data)
        .map(|(s, b)| f64::from(*s) - k * f64::from(*b))
        .collect();
    // Edges of the print: large board-image gradients.
    let range = {
        let sample: Vec<f64> = board
            .data
            .iter()
            .step_by(5)
            .map(|&v| f64::from(v))
            .collect();
        percentile(sample.clone(), 0.99) - percentile(sample, 0.01)
    };
    let limit = (2.0 * 0.04 * range).max(0.0);
    let edges = PrintEdges {
        board: &board.data,
        w,
        h,
        limit2: limit * limit,
    };
    let plane = Plane { w, h, data: &laser };
    let along_rows = orientation(&plane).ok_or("no laser stripe in the image (laser off?)")?;
    measure(&plane, along_rows, params, Some(&edges), None)
}

/// The ambient ratio of a stripe image to its board image: the median of `S/B` over every
/// third pixel where the board is lit (`B` above a tenth of its full level); `None` for fewer
/// than 100 such pixels.
///
/// 8-bit images (every level a whole number to 255, checked first) have at most
/// 256² distinct pairs `(S, B)`: the pairs are counted, their ratios sorted, and the counts'
/// running sum passes the median's rank at the answer. Each ratio is computed as the
/// selection computes it, so the result is the selection's to the bit, without moving
/// 150 000 values several times.
fn ambient_ratio(stripe: &Gray, board: &Gray) -> Option<f64> {
    let lit = |b: f32| b > 0.1 * board.max_level;
    let samples = || stripe.data.iter().zip(&board.data).step_by(3);
    let ratio = |s: f32, b: f32| f64::from(s) / f64::from(b);
    let counted = board.max_level <= 255.0
        && stripe.max_level <= 255.0
        && bytes(&board.data)
        && bytes(&stripe.data);
    if !counted {
        let ratios: Vec<f64> = samples()
            .filter(|(_, b)| lit(**b))
            .map(|(s, b)| ratio(*s, *b))
            .collect();
        return (ratios.len() >= 100).then(|| percentile(ratios, 0.5));
    }
    let mut counts = vec![0u32; 256 * 256];
    let mut n = 0usize;
    for (&s, &b) in samples() {
        if lit(b) {
            counts[(byte_of(s) << 8 | byte_of(b)) & 0xffff] += 1;
            n += 1;
        }
    }
    if n < 100 {
        return None;
    }
    let median_rank = rank(n, 0.5);
    let mut pairs: Vec<(f64, u32)> = counts
        .iter()
        .enumerate()
        .filter(|(_, c)| **c > 0)
        .map(|(i, &c)| (ratio((i / 256) as f32, (i % 256) as f32), c))
        .collect();
    pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut below = 0usize;
    pairs.into_iter().find_map(|(r, c)| {
        below += c as usize;
        (below > median_rank).then_some(r)
    })
}

/// A level `x` read through `x + 2²³`, whose low mantissa bits are `x` itself when `x` is a
/// whole number below 2²³ (a float-to-integer conversion is a dozen instructions of range
/// checks).
const BYTE_SHIFT: f32 = 8_388_608.0;

/// Whether every level is a whole number from +0 to 255: one pass that vectorises (each
/// level's round trip through `x + 2²³` and its range or'ed together). A fraction, −0, a NaN,
/// a negative number or one above 255 fails it.
fn bytes(levels: &[f32]) -> bool {
    let shift = BYTE_SHIFT.to_bits();
    let bad = levels.iter().fold(0u32, |acc, &x| {
        let y = x + BYTE_SHIFT;
        acc | ((y - BYTE_SHIFT).to_bits() ^ x.to_bits()) | (y.to_bits().wrapping_sub(shift) & !0xff)
    });
    bad == 0
}

/// The level of a [`bytes`] image as an index.
fn byte_of(x: f32) -> usize {
    ((x + BYTE_SHIFT)
        .to_bits()
        .wrapping_sub(BYTE_SHIFT.to_bits())
        & 0xff) as usize
}

/// The print's edges in a board image: pixels whose |∇B| (central differences, /2) exceeds a
/// limit, compared squared; none on the image's outermost rows and columns. Tested where a
/// profile's window lies (a few thousand pixels an image), not mapped over the whole image.
struct PrintEdges<'a> {
    board: &'a [f32],
    w: usize,
    h: usize,
    /// The squared limit of the central differences' `gx² + gy²`.
    limit2: f64,
}

impl PrintEdges<'_> {
    /// Whether the pixel at `index` (row-major) is on an edge.
    fn at(&self, index: usize) -> bool {
        let (v, u) = (index / self.w, index % self.w);
        if v == 0 || v + 1 >= self.h || u == 0 || u + 1 >= self.w {
            return false;
        }
        let b = |i: usize| f64::from(self.board[i]);
        let gx = b(index + 1) - b(index - 1);
        let gy = b(index + self.w) - b(index - self.w);
        gx * gx + gy * gy > self.limit2
    }
}

/// Stripe centres of a scan frame; `shift_dir` is the image direction along which the stripe
/// moves with depth (from the laser plane; see [`scan_direction`]).
pub fn extract_scan(
    image: &Gray,
    along_rows: bool,
    params: &Params,
) -> std::result::Result<Centres, String> {
    let plane = Plane {
        w: image.width,
        h: image.height,
        data: &image.data,
    };
    measure(&plane, along_rows, params, None, Some(()))
}

/// Whether scan profiles run along rows: true when the laser plane's depth-shift direction
/// in the image, `(n_x·fu, n_y·fv)`, is closer to horizontal.
pub fn scan_direction(normal_cam: &Vector3<f64>, fu: f64, fv: f64) -> bool {
    (normal_cam.x * fu).abs() >= (normal_cam.y * fv).abs()
}

/// True (rows) when the bright stripe pixels spread more vertically than horizontally.
fn orientation<P: Level>(p: &Plane<'_, P>) -> Option<bool> {
    let top = percentile(
        p.data.iter().step_by(2).map(|&x| x.into()).collect(),
        0.9995,
    );
    if !(top > 0.0) {
        return None;
    }
    let (mut n, mut su, mut sv, mut suu, mut svv, mut suv) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let bright = 0.5 * top;
    // Few pixels are bright: a run of 32 whose maximum (a reduction that vectorises) is not
    // is passed over. The sums still run in raster order.
    const RUN: usize = 32;
    for (v, row) in p.data.chunks(p.w.max(1)).enumerate() {
        for (r, run) in row.chunks(RUN).enumerate() {
            let run_max = run
                .iter()
                .fold(P::LOWEST, |a, &x| if x > a { x } else { a });
            if !(run_max.into() > bright) {
                continue;
            }
            for (i, &level) in run.iter().enumerate() {
                if level.into() > bright {
                    let (x, y) = ((r * RUN + i) as f64, v as f64);
                    n += 1.0;
                    su += x;
                    sv += y;
                    suu += x * x;
                    svv += y * y;
                    suv += x * y;
                }
            }
        }
    }
    if n < 10.0 {
        return None;
    }
    let (mu, mv) = (su / n, sv / n);
    let (cuu, cvv, cuv) = (suu / n - mu * mu, svv / n - mv * mv, suv / n - mu * mv);
    // Principal direction of the bright pixels.
    let angle = 0.5 * (2.0 * cuv).atan2(cuu - cvv);
    Some(angle.sin().abs() > angle.cos().abs())
}

crate::cpu::avx2_dispatch! {
/// The best ridge of one line: index and response `I(k) − (I(k−w) + I(k+w))/2`, which answers
/// a narrow stripe fully, a step (a circle's or the sphere's edge) by half its height at most,
/// and broad shading hardly at all. The first maximum wins.
///
/// One pass over lanes keeps each lane's largest response (a lane-wise maximum, which
/// vectorises); then the lanes that reached the line's maximum are walked alone, up to their
/// first position that reaches it (an eighth of the line at most). Keeping each lane's position
/// beside its maximum in the pass took three instructions a lane for every select on baseline
/// x86-64 (no blend before SSE4.1). The levels are finite (decoded grey levels, or the board's
/// stripe less its ambient light), so the responses are ordered and the first position whose
/// response is not below the maximum is the first maximum; its own response is returned (the
/// sign of a zero included), as a scan that keeps the first of equals would.
///
/// Run compiled for AVX2 where the CPU has it ([`crate::cpu`]): the same result to the bit.
fn ridge<P: Level>(line: &[P], w: usize) -> (usize, f64) as ridge_body {
    const LANES: usize = 8;
    let none = (0usize, f64::MIN);
    let n = line.len();
    if n <= 2 * w {
        return none;
    }
    let (left, mid, right) = (&line[..n - 2 * w], &line[w..n - w], &line[2 * w..]);
    let response = |l: P, c: P, r: P| c - P::HALF * (l + r);
    let chunks = || {
        left.chunks_exact(LANES)
            .zip(mid.chunks_exact(LANES))
            .zip(right.chunks_exact(LANES))
    };
    let body = left.len() / LANES * LANES;
    let tail = || {
        left[body..]
            .iter()
            .zip(&mid[body..])
            .zip(&right[body..])
            .map(|((l, c), r)| response(*l, *c, *r))
    };
    let mut best = [P::LOWEST; LANES];
    for ((l, c), r) in chunks() {
        for i in 0..LANES {
            let v = response(l[i], c[i], r[i]);
            best[i] = if v > best[i] { v } else { best[i] };
        }
    }
    let top = best
        .into_iter()
        .chain(tail())
        .fold(P::LOWEST, |a, v| if v > a { v } else { a });
    let reaches = |v: P| !(v < top);
    // The first maximum is in a lane that reached it: walk those lanes (one, but for ties)
    // chunk by chunk; the tail only when no lane did.
    let mut first: Option<(usize, P)> = None;
    for (i, _) in best.iter().enumerate().filter(|(_, b)| reaches(**b)) {
        let hit = chunks()
            .enumerate()
            .map(|(chunk, ((l, c), r))| (chunk * LANES + i, response(l[i], c[i], r[i])))
            .find(|&(_, v)| reaches(v));
        if let Some((k, v)) = hit
            && first.is_none_or(|(f, _)| k < f)
        {
            first = Some((k, v));
        }
    }
    let first = first.or_else(|| {
        tail()
            .enumerate()
            .map(|(k, v)| (body + k, v))
            .find(|&(_, v)| reaches(v))
    });
    match first {
        Some((k, v)) if v.into() > f64::MIN => (k + w, v.into()),
        _ => none,
    }
}
}

/// The plane's lines, each contiguous: the data itself along rows, its transpose along
/// columns (the ridge search reads every pixel twice; strided reads would miss the cache).
fn lines_of<'a, P: Level>(p: &Plane<'a, P>, along_rows: bool) -> std::borrow::Cow<'a, [P]> {
    if along_rows {
        std::borrow::Cow::Borrowed(p.data)
    } else {
        let mut t = vec![P::default(); p.w * p.h];
        for (v, row) in p.data.chunks_exact(p.w).enumerate() {
            for (u, &x) in row.iter().enumerate() {
                t[u * p.h + v] = x;
            }
        }
        std::borrow::Cow::Owned(t)
    }
}

/// Line `l` of [`lines_of`]'s data, `len` long.
fn line_of<P>(lines: &[P], len: usize, l: usize) -> &[P] {
    &lines[l * len..(l + 1) * len]
}

/// Full width at half height above the local background, in pixels.
fn fwhm<P: Level>(p: &Plane<'_, P>, along_rows: bool, line: usize, k: usize, w: usize) -> f64 {
    let (_, len) = p.lines(along_rows);
    let at = p.line_reader(along_rows, line);
    let bg = at(k.saturating_sub(w)).min(at((k + w).min(len - 1)));
    let half = bg + 0.5 * (at(k) - bg);
    let (mut a, mut b) = (k, k);
    while a > 0 && k - a < 3 * w && at(a - 1) > half {
        a -= 1;
    }
    while b + 1 < len && b - k < 3 * w && at(b + 1) > half {
        b += 1;
    }
    (b - a + 1) as f64
}

/// The image's noise, as a Gaussian sigma: the median absolute difference of every 7th pair
/// of neighbouring pixels (in raster order), / 0.6745 / √2.
fn noise<P: Level>(p: &Plane<'_, P>) -> f64 {
    noise_of_median(percentile(neighbour_differences(p).collect(), 0.5))
}

/// The differences [`noise`] takes its median of.
fn neighbour_differences<'a, P: Level>(p: &Plane<'a, P>) -> impl Iterator<Item = f64> + 'a {
    let data = p.data;
    data.windows(2)
        .step_by(7)
        .map(|d| (d[1].into() - d[0].into()).abs())
}

fn noise_of_median(median: f64) -> f64 {
    (median / 0.6745 / 2f64.sqrt()).max(1e-9)
}

/// The noise gate, `min_snr · noise`: a profile whose ridge is below it is not measured, nor
/// an image whose typical ridge is not above it. `None` when it cannot reject anything the
/// peak gate, `min_peak · typical`, keeps, nor the image: then the noise is not needed.
///
/// That is certain without the median: the gate of a level `x` (the peak gate's inverse,
/// stepped down until its gate is at most the peak gate and below `typical`) bounds it when
/// more differences than the median's rank are at most `x`, because the gate rises with the
/// median as computed (each rounding is monotone). Counting those is one pass without a
/// buffer, where the median takes a buffer of the differences (63 000 in a 768 × 576 image)
/// and a selection. Otherwise, the gate from the median: either way each profile and the image
/// meet the same fate as with the median always taken.
fn noise_gate<P: Level>(p: &Plane<'_, P>, params: &Params, typical: f64) -> Option<f64> {
    let exact = || Some(params.min_snr * noise(p));
    let peak_gate = params.min_peak * typical;
    let pairs = p.data.len().saturating_sub(1).div_ceil(7);
    let usable = params.min_snr > 0.0
        && params.min_snr.is_finite()
        && peak_gate > 0.0
        && peak_gate.is_finite()
        && typical.is_finite();
    if !usable || pairs == 0 {
        return exact();
    }
    let gate_of = |x: f64| params.min_snr * noise_of_median(x);
    let holds = |x: f64| x >= 0.0 && gate_of(x) <= peak_gate && gate_of(x) < typical;
    // The inverse of `gate_of`, then down a few steps until the forward rounding agrees.
    let mut x = peak_gate.min(typical) / params.min_snr * 0.6745 * 2f64.sqrt();
    for _ in 0..8 {
        if holds(x) {
            break;
        }
        x = x.next_down();
    }
    if !holds(x) {
        return exact();
    }
    // The median is the difference of this rank.
    let k = rank(pairs, 0.5);
    let at_most = neighbour_differences(p).filter(|&d| d <= x).count();
    if at_most > k { None } else { exact() }
}

/// Measures every line's profile: the best ridge, its width checked against the stripe's, the
/// centroid (re-centred once) over ±`window_sigmas` widths; on the board, windows touching a
/// print edge are dropped; on the scan, oblique profiles are corrected.
fn measure<P: Level>(
    p: &Plane<'_, P>,
    along_rows: bool,
    params: &Params,
    edge: Option<&PrintEdges<'_>>,
    local_background: Option<()>,
) -> std::result::Result<Centres, String> {
    let (n_lines, len) = p.lines(along_rows);
    // First pass with a generous ridge half-width, to find the stripe and its width.
    let w0 = 6;
    let lines = lines_of(p, along_rows);
    let first: Vec<(usize, f64)> = (0..n_lines)
        .map(|l| ridge(line_of(&lines, len, l), w0))
        .collect();
    let typical = percentile(first.iter().map(|b| b.1).collect(), 0.75);
    let noise_gate = noise_gate(p, params, typical);
    if noise_gate.is_some_and(|gate| !(typical > gate)) {
        return Err("no laser stripe in the image (laser off?)".into());
    }
    let widths: Vec<f64> = first
        .iter()
        .enumerate()
        .filter(|(_, b)| b.1 > 0.8 * typical)
        .map(|(l, b)| fwhm(p, along_rows, l, b.0, w0) / 2.3548)
        .collect();
    let sigma = percentile(widths, 0.5).max(0.5);
    let w = ((2.5 * sigma).ceil() as usize).max(2);
    let half = (params.window_sigmas * sigma).ceil() as usize + 1;
    let mut out = Vec::new();
    for line in 0..n_lines {
        let (k, r) = ridge(line_of(&lines, len, line), w);
        if r < params.min_peak * typical || noise_gate.is_some_and(|gate| r < gate) {
            continue;
        }
        // The profile must be as wide as the stripe: not a circle, not an edge.
        let width = fwhm(p, along_rows, line, k, w) / 2.3548;
        if !(width > 0.5 * sigma && width < 2.0 * sigma) {
            continue;
        }
        let local = local_background.is_some();
        let Some((c, _, _)) = centroid(p, along_rows, line, k as f64, half, local) else {
            continue;
        };
        let Some((c, mass, var)) = centroid(p, along_rows, line, c, half, local) else {
            continue;
        };
        if (c - k as f64).abs() > 1.5 {
            continue;
        }
        let (lo, hi) = (
            (c - half as f64).floor() as usize,
            (c + half as f64).ceil() as usize,
        );
        if let Some(e) = edge {
            let touches = (lo.saturating_sub(1)..=(hi + 1).min(len - 1)).any(|q| {
                let idx = if along_rows {
                    line * p.w + q
                } else {
                    q * p.w + line
                };
                e.at(idx)
            });
            if touches {
                continue;
            }
        }
        out.push(Profile {
            line,
            centre: c,
            mass,
            var,
        });
    }
    // On the flat board the stripe is straight and its brightness steps at every circle, which
    // the smooth model of the correction does not describe: only scan profiles are corrected.
    let out = if params.oblique_correction && local_background.is_some() {
        correct_obliquity(&out, params.max_obliquity_deg)
    } else {
        out
    };
    let out: Vec<Vector2<f64>> = out
        .into_iter()
        .map(|q| {
            if along_rows {
                Vector2::new(q.centre, q.line as f64)
            } else {
                Vector2::new(q.line as f64, q.centre)
            }
        })
        .collect();
    if out.len() < 10 {
        return Err(format!(
            "only {} stripe profiles could be measured (laser off, or the stripe off the board?)",
            out.len()
        ));
    }
    Ok(Centres {
        pixels: out,
        along_rows,
        width_px: sigma,
    })
}

/// Centroid of the profile over `centre ± half`, with partial weights at the window's ends so
/// that it is a continuous function of `centre`. With `local` a linear background through the
/// window's ends is removed first.
fn centroid<P: Level>(
    p: &Plane<'_, P>,
    along_rows: bool,
    line: usize,
    centre: f64,
    half: usize,
    local: bool,
) -> Option<(f64, f64, f64)> {
    let (_, len) = p.lines(along_rows);
    let lo = centre - half as f64;
    let hi = centre + half as f64;
    if lo < 1.0 || hi > (len - 2) as f64 {
        return None;
    }
    let (a, b) = (lo.floor() as usize, hi.ceil() as usize);
    let at = p.line_reader(along_rows, line);
    let (bg0, bg1) = if local {
        (at(a - 1), at(b + 1))
    } else {
        (0.0, 0.0)
    };
    let (mut sw, mut sx, mut sxx) = (0.0, 0.0, 0.0);
    for q in a..=b {
        let x = q as f64;
        // Coverage of pixel q (extent x ± 0.5) by the window [lo, hi]: whole inside it (the
        // clamped overlap is then (x + 0.5) − (x − 0.5), exactly 1), else the overlap.
        let (upper, lower) = (x + 0.5, x - 0.5);
        let cover = if upper <= hi && lower >= lo {
            1.0
        } else {
            (upper.min(hi) - lower.max(lo)).clamp(0.0, 1.0)
        };
        if cover == 0.0 {
            continue;
        }
        let level = at(q);
        // Without a local background, bg is 0 + 0·t = +0 and `level − bg` is `level`.
        let val = if local {
            let t = (x - (a as f64 - 1.0)) / ((b - a + 2) as f64);
            level - (bg0 + (bg1 - bg0) * t)
        } else {
            level
        };
        let xc = x - centre;
        sw += cover * val;
        sx += cover * val * xc;
        sxx += cover * val * xc * xc;
    }
    if !(sw > 0.0) {
        return None;
    }
    let mean = sx / sw;
    Some((centre + mean, sw, (sxx / sw - mean * mean).max(0.0)))
}

/// One measured profile: its line, centre along the line, mass and variance (px²).
#[derive(Debug, Clone, Copy)]
struct Profile {
    line: usize,
    centre: f64,
    mass: f64,
    var: f64,
}

/// Removes the bias of centres measured along lines that cross the stripe obliquely.
///
/// Along a line at angle φ to the stripe's normal (tan φ = c′, the stripe's slope dc/dline),
/// the profile's centroid is off the centre line by `1.5·c″·sin²φ·σ_n²` where the stripe
/// curves (c″ = d²c/dline²; a Gaussian of normal width σ_n, to first order in c″), and by
/// `tan φ·σ_n²·d ln A/dline` where its brightness A changes along it (A from each line's
/// mass, less the change of 1/cos φ): both vanish on straight,
/// uniform or perpendicular stripes, and both are large where the stripe bends round a sphere's
/// limb. c′, c″ and d ln A/dline come from quadratic and linear fits over the neighbouring
/// profiles (±6 lines) of the same run; σ_n² = var·cos²φ from their median profile variance.
/// Profiles steeper than `max_obliquity_deg` are dropped: there the first-order model no
/// longer holds.
fn correct_obliquity(profiles: &[Profile], max_obliquity_deg: f64) -> Vec<Profile> {
    let reach = 6usize;
    let max_slope = max_obliquity_deg.to_radians().tan();
    // Pass 1: the local fits. `None`: too few neighbours (kept as measured).
    struct Local {
        slope: f64,
        curv: f64,
        dlna: f64,
        var: f64,
        fit_rms: f64,
    }
    // Each profile's log mass, once: a profile is in up to 13 fits.
    let ln_mass: Vec<f64> = profiles.iter().map(|q| q.mass.max(1e-9).ln()).collect();
    let mut near: Vec<usize> = Vec::with_capacity(2 * reach + 1);
    let mut vars: Vec<f64> = Vec::with_capacity(2 * reach + 1);
    let fits: Vec<Option<Local>> = profiles
        .iter()
        .enumerate()
        .map(|(i, p)| {
            near.clear();
            // Walk both ways while the run continues (consecutive lines, small steps).
            for dir in [-1i64, 1] {
                let mut prev = *p;
                let mut j = i as i64 + dir;
                while j >= 0 && (j as usize) < profiles.len() {
                    let q = profiles[j as usize];
                    if q.line.abs_diff(p.line) > reach
                        || q.line.abs_diff(prev.line) > 2
                        || (q.centre - prev.centre).abs() > 3.0
                    {
                        break;
                    }
                    near.push(j as usize);
                    prev = q;
                    j += dir;
                }
            }
            if near.len() < 4 {
                return None;
            }
            near.push(i);
            let mut ata = nalgebra::Matrix3::<f64>::zeros();
            let mut atb = nalgebra::Vector3::<f64>::zeros();
            let (mut sdd, mut sd, mut sl, mut sdl, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
            vars.clear();
            for &k in &near {
                let q = &profiles[k];
                let d = q.line as f64 - p.line as f64;
                let row = nalgebra::Vector3::new(1.0, d, d * d);
                ata += row * row.transpose();
                atb += row * q.centre;
                let l = ln_mass[k];
                sd += d;
                sdd += d * d;
                sl += l;
                sdl += d * l;
                n += 1.0;
                vars.push(q.var);
            }
            let coef = ata.try_inverse()? * atb;
            let fit_rms = (near
                .iter()
                .map(|&k| {
                    let q = &profiles[k];
                    let d = q.line as f64 - p.line as f64;
                    (q.centre - coef[0] - coef[1] * d - coef[2] * d * d).powi(2)
                })
                .sum::<f64>()
                / n)
                .sqrt();
            let (slope, curv) = (coef[1], 2.0 * coef[2]);
            // A line's mass is A·σ_n·√(2π)/cos φ: take out the change of cos φ along it.
            let dlna =
                (n * sdl - sd * sl) / (n * sdd - sd * sd) - slope * curv / (1.0 + slope * slope);
            Some(Local {
                slope,
                curv,
                dlna,
                var: percentile_in(&mut vars, 0.5),
                fit_rms,
            })
        })
        .collect();
    // A fit much rougher than the typical one straddles a kink (where the stripe leaves the
    // sphere for the table): there the model does not hold and the centre is dropped.
    let typical = percentile(fits.iter().flatten().map(|f| f.fit_rms).collect(), 0.5);
    let mut out = Vec::with_capacity(profiles.len());
    for (p, f) in profiles.iter().zip(&fits) {
        let Some(f) = f else {
            out.push(*p);
            continue;
        };
        if f.slope.abs() > max_slope || f.fit_rms > 3.0 * typical.max(1e-3) {
            continue;
        }
        let cos2 = 1.0 / (1.0 + f.slope * f.slope);
        let sigma_n2 = f.var * cos2;
        let shift = 1.5 * f.curv * (1.0 - cos2) * sigma_n2 + f.slope * sigma_n2 * f.dlna;
        out.push(Profile {
            centre: p.centre - shift,
            ..*p
        });
    }
    out
}

/// Stage `stripe`.
pub struct Stripe;

/// Input of `stripe`: a laser image and, for a calibration pose, the board image at the same
/// pose; for a scan frame, the direction of the profiles instead.
pub struct Input<'a> {
    pub stripe: &'a Gray,
    pub board: Option<&'a Gray>,
    /// Scan frames: profiles along rows (see [`scan_direction`]).
    pub along_rows: bool,
}

impl crate::stage::Stage for Stripe {
    const KIND: &'static str = "stripe";
    type Params = Params;
    type Input<'a> = Input<'a>;
    /// The centres, or why none could be measured.
    type Output = std::result::Result<Centres, String>;
    fn run(params: &Params, input: Input<'_>) -> crate::Result<Self::Output> {
        Ok(match input.board {
            Some(board) => extract_on_board(input.stripe, board, params),
            None => extract_scan(input.stripe, input.along_rows, params),
        })
    }
}

pub const INFO: crate::stage::KindInfo = crate::stage::KindInfo {
    kind: "stripe",
    summary: "sub-pixel laser stripe centres across the stripe, per image: on the board (with its board image for the background) or on the scan (direction and obliquity from the calibration)",
    inputs: &[
        crate::stage::port("stripe", "Images"),
        crate::stage::optional("board", "Images"),
        crate::stage::optional("calibration", "Calibration"),
    ],
    outputs: &[crate::stage::port("centres", "StripeCentres")],
    check: crate::stage::check::<Params>,
    schema: crate::stage::schema::<Params>,
    run: node,
};

fn node(
    _ctx: &crate::flow::Ctx<'_>,
    params: &serde_json::Value,
    inputs: &crate::flow::Inputs<'_>,
) -> crate::Result<Vec<crate::flow::Value>> {
    use crate::flow::Value;
    let params: Params = crate::stage::params(params)?;
    let stripe = inputs.get("stripe", Value::as_images)?;
    let board = inputs.opt("board", Value::as_images);
    let calibration = inputs.opt("calibration", Value::as_calibration);
    Ok(vec![Value::StripeCentres(std::sync::Arc::new(
        measure_images(stripe, board, calibration, &params)?,
    ))])
}

/// The stripe centres of every image of `stripe`, in parallel, each image decoded and dropped.
/// With `board`, each stripe image is measured against the board image of its pose; without,
/// as a scan frame, profiles along rows or columns as the calibration's laser plane dictates
/// (along rows without one).
pub fn measure_images(
    stripe: &crate::flow::Images,
    board: Option<&crate::flow::Images>,
    calibration: Option<&crate::calibrate::Calibration>,
    params: &Params,
) -> crate::Result<crate::flow::StripeCentres> {
    use rayon::prelude::*;
    let along_rows = calibration
        .and_then(|c| {
            let k = &c.refined.camera.intrinsics;
            c.refined.plane.map(|(n, _)| scan_direction(&n, k.fu, k.fv))
        })
        .unwrap_or(true);
    type PerImage = (
        usize,
        std::result::Result<Vec<Vector2<f64>>, String>,
        Vec<String>,
    );
    let per_image: Vec<PerImage> = stripe
        .paths
        .items
        .par_iter()
        .map(|(index, path)| -> crate::Result<PerImage> {
            let img = stripe.read(*index, path)?;
            let mut warnings = img.warnings;
            let centres = match board.map(|b| b.decode(*index)) {
                Some(Some(b)) => {
                    let b = b?;
                    warnings.extend(b.warnings);
                    extract_on_board(&img.image, &b.image, params)
                }
                Some(None) => Err(format!("pose {index} has no board image")),
                None => extract_scan(&img.image, along_rows, params),
            };
            Ok((*index, centres.map(|c| c.pixels), warnings))
        })
        .collect::<crate::Result<_>>()?;
    let mut out = crate::flow::StripeCentres::default();
    for (index, centres, warnings) in per_image {
        crate::flow::add_warnings(&mut out.warnings, warnings);
        out.by_index.insert(index, centres);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_gate_is_left_out_only_where_it_cannot_reject() {
        // Images of integer levels with noise of 0 to 30 grey levels about a background, and
        // typical ridges from 2 to 400: where the gate is left out, the gate from the median
        // rejects nothing the peak gate keeps, and not the image; both branches are taken.
        let mut next = crate::solve::xorshift(11);
        let (mut left_out, mut kept) = (0, 0);
        for spread in [0u64, 1, 2, 5, 12, 30] {
            let data: Vec<f32> = (0..200 * 150)
                .map(|_| (40 + next() % (2 * spread + 1)) as f32)
                .collect();
            let plane = Plane {
                w: 200,
                h: 150,
                data: &data,
            };
            for typical in [2.0, 10.0, 40.0, 100.0, 400.0] {
                for (min_peak, min_snr) in [(0.25, 8.0), (0.5, 3.0), (2.0, 1.0)] {
                    let params = Params {
                        min_peak,
                        min_snr,
                        ..Params::default()
                    };
                    let exact = min_snr * noise(&plane);
                    match noise_gate(&plane, &params, typical) {
                        None => {
                            left_out += 1;
                            assert!(exact <= min_peak * typical, "{spread} {typical}");
                            assert!(typical > exact, "{spread} {typical}");
                        }
                        Some(gate) => {
                            kept += 1;
                            assert_eq!(gate.to_bits(), exact.to_bits());
                        }
                    }
                }
            }
        }
        assert!(
            left_out > 10 && kept > 10,
            "{left_out} left out, {kept} kept"
        );
    }

    /// A curved stripe u = u0 + ½·k·(v − v0)², Gaussian across its normal (σ_n px), brightness
    /// `1 + g·(v − v0)`, each pixel integrated over 8 × 8 samples. Returns the image and the
    /// true centre line.
    fn curved(k: f64, g: f64, sigma_n: f64) -> (Vec<f64>, usize, usize, impl Fn(f64) -> f64) {
        let (w, h) = (200usize, 120usize);
        let (u0, v0) = (60.0, 10.0);
        let c = move |v: f64| u0 + 0.5 * k * (v - v0) * (v - v0);
        let mut data = vec![0.0; w * h];
        for v in 0..h {
            for u in 0..w {
                let mut acc = 0.0;
                for sy in 0..8 {
                    for sx in 0..8 {
                        let (x, y) = (
                            u as f64 - 0.5 + (sx as f64 + 0.5) / 8.0,
                            v as f64 - 0.5 + (sy as f64 + 0.5) / 8.0,
                        );
                        // Nearest point of the curve: Newton on the foot parameter.
                        let mut t = y;
                        for _ in 0..20 {
                            let (cu, du, ddu) = (c(t), k * (t - v0), k);
                            let f = (cu - x) * du + (t - y);
                            let df = du * du + (cu - x) * ddu + 1.0;
                            t -= f / df;
                        }
                        let d2 = (c(t) - x).powi(2) + (t - y).powi(2);
                        acc += (1.0 + g * (t - v0)) * (-0.5 * d2 / (sigma_n * sigma_n)).exp();
                    }
                }
                data[v * w + u] = 200.0 * acc / 64.0;
            }
        }
        (data, w, h, c)
    }

    #[test]
    fn ridge_is_the_first_maximum() {
        // Integer grey levels make ties common: the first of equal responses must win, as in
        // a plain scan, for every length around the lane width.
        let naive = |line: &[f64], w: usize| {
            let mut best = (0usize, f64::MIN);
            for k in w..line.len().saturating_sub(w) {
                let v = line[k] - 0.5 * (line[k - w] + line[k + w]);
                if v > best.1 {
                    best = (k, v);
                }
            }
            best
        };
        let mut state = 12345u64;
        for n in [0, 3, 7, 8, 9, 15, 16, 17, 31, 100, 768] {
            for w in [1, 2, 6] {
                let line: Vec<f64> = (0..n)
                    .map(|_| {
                        state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                        ((state >> 33) % 5) as f64
                    })
                    .collect();
                assert_eq!(ridge(&line, w), naive(&line, w), "n {n}, w {w}");
                // Scan frames' f32 levels: the same answer, the response exact in f32.
                let line32: Vec<f32> = line.iter().map(|&x| x as f32).collect();
                assert_eq!(ridge(&line32, w), naive(&line, w), "f32, n {n}, w {w}");
                // The baseline build of the same code, which `ridge` runs where the CPU has
                // no AVX2 (on a CPU with AVX2 `ridge` above ran the other build).
                assert_eq!(ridge_body(&line, w), naive(&line, w), "body, n {n}, w {w}");
                assert_eq!(
                    ridge_body(&line32, w),
                    naive(&line, w),
                    "body f32, n {n}, w {w}"
                );
                // Levels with fractions (the board's stripe less its ambient light): the two
                // builds agree to the bit, on the position, the response and its sign.
                let fractional: Vec<f64> = line
                    .iter()
                    .enumerate()
                    .map(|(k, &x)| x / 3.0 - 0.7 + (k as f64 * 0.37).sin() * 1e-3)
                    .collect();
                let (a, b) = (ridge(&fractional, w), ridge_body(&fractional, w));
                assert_eq!((a.0, a.1.to_bits()), (b.0, b.1.to_bits()), "n {n}, w {w}");
            }
        }
    }

    #[test]
    fn ambient_ratio_is_the_selected_median() {
        // 8-bit images (counted), an image with a fractional level (the selection itself):
        // to the bit the median the selection gives; too few lit pixels: none. The images of
        // few levels have ties (equal ratios of different pairs, 20/40 = 40/80).
        let selected = |s: &Gray, b: &Gray| {
            let ratios: Vec<f64> = s
                .data
                .iter()
                .zip(&b.data)
                .step_by(3)
                .filter(|(_, b)| **b > 0.1 * 255.0)
                .map(|(s, b)| f64::from(*s) / f64::from(*b))
                .collect();
            (ratios.len() >= 100).then(|| percentile(ratios, 0.5))
        };
        let mut next = crate::solve::xorshift(9);
        let (w, h) = (61, 37);
        // (board levels, their step, the stripe's spread of levels, a fraction added to one)
        for (levels, step, spread, fraction) in [
            (256u64, 1.0f32, 256u64, 0.0f32),
            (256, 1.0, 3, 0.0),
            (13, 20.0, 3, 0.0),
            (256, 1.0, 3, 0.5),
        ] {
            let noise: Vec<u64> = (0..2 * w * h).map(|_| next()).collect();
            let board = Gray::from_fn(w, h, 255.0, |u, v| {
                (noise[u + v * w] % levels) as f32 * step
            });
            let mut stripe = Gray::from_fn(w, h, 255.0, |u, v| {
                let r = (noise[w * h + u + v * w] % spread) as f32;
                if spread > 3 {
                    r
                } else {
                    (board.at(u, v) * 0.5).floor() + r
                }
            });
            stripe.data[42] += fraction;
            let want = selected(&stripe, &board);
            assert!(want.is_some());
            let got = ambient_ratio(&stripe, &board);
            assert_eq!(
                got.map(f64::to_bits),
                want.map(f64::to_bits),
                "{levels} {fraction}"
            );
        }
        // Whole levels to 255 are bytes; anything else is not, wherever it is.
        let levels: Vec<f32> = (0..=255).map(|x| x as f32).collect();
        assert!(bytes(&levels));
        assert_eq!(byte_of(levels[200]), 200);
        for bad in [0.5, -0.0, f32::NAN, f32::INFINITY, -1.0, 256.0, 1e9] {
            for at in [0, 77, 255] {
                let mut l = levels.clone();
                l[at] = bad;
                assert!(!bytes(&l), "{bad} at {at}");
            }
        }
        // A board lit at fewer than 100 sampled pixels.
        let dark = Gray::from_fn(
            w,
            h,
            255.0,
            |u, v| if u + v * w < 200 { 200.0 } else { 5.0 },
        );
        assert_eq!(ambient_ratio(&dark, &dark), None);
        assert_eq!(selected(&dark, &dark), None);
    }

    #[test]
    fn print_edges_are_the_gradient_map() {
        // The edge test at a pixel is the whole-image map's value there: |∇B|² above the
        // limit inside, never on the outermost rows and columns; tried on every pixel.
        let (w, h) = (23, 17);
        let mut next = crate::solve::xorshift(3);
        let board: Vec<f32> = (0..w * h).map(|_| (next() % 256) as f32).collect();
        let limit2 = 90.0f64 * 90.0;
        let edges = PrintEdges {
            board: &board,
            w,
            h,
            limit2,
        };
        let mut found = 0;
        for v in 0..h {
            for u in 0..w {
                let inside = v > 0 && v + 1 < h && u > 0 && u + 1 < w;
                let want = inside && {
                    let b = |u: usize, v: usize| f64::from(board[v * w + u]);
                    let (gx, gy) = (b(u + 1, v) - b(u - 1, v), b(u, v + 1) - b(u, v - 1));
                    gx * gx + gy * gy > limit2
                };
                assert_eq!(edges.at(v * w + u), want, "({u}, {v})");
                found += usize::from(want);
            }
        }
        // Both answers occur: the test tells the two apart.
        assert!(
            found > 20 && found < (w - 2) * (h - 2) - 20,
            "{found} edges"
        );
    }

    #[test]
    fn oblique_curved_stripe_centres_are_unbiased() {
        // Slopes up to tan 50° at v ≈ 94, curvature radius ≈ 70 px at the top.
        let (k, sigma_n) = (0.0142, 1.2);
        for g in [0.0, 0.01] {
            let (data, w, h, c) = curved(k, g, sigma_n);
            let p = Plane { w, h, data: &data };
            let res = measure(&p, true, &Params::default(), None, Some(())).expect("stripe");
            let raw = measure(
                &p,
                true,
                &Params {
                    oblique_correction: false,
                    ..Params::default()
                },
                None,
                Some(()),
            )
            .expect("stripe");
            // Along-row errors converted to the distance across the stripe.
            let worst = |c_of: &[Vector2<f64>]| {
                c_of.iter()
                    .map(|q| {
                        let slope = k * (q.y - 10.0);
                        ((q.x - c(q.y)) / (1.0 + slope * slope).sqrt()).abs()
                    })
                    .fold(0.0f64, f64::max)
            };
            let (corrected, measured) = (worst(&res.pixels), worst(&raw.pixels));
            // Uncorrected, the bias reaches 0.012 px (curvature) and 0.018 px (with the
            // brightness gradient) at 45°; corrected, what is left of a noise-free profile is
            // the model's higher orders and pixel sampling, under 0.001 px.
            assert!(
                measured > 0.01,
                "g {g}: the test stripe must show the bias ({measured:.4} px)"
            );
            assert!(
                corrected < 0.002,
                "g {g}: worst error across the stripe {corrected:.4} px"
            );
        }
    }
}
