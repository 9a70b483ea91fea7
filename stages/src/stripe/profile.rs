//! Across the stripe: the profiles' direction, the ridge search, the stripe's width and the image's noise, the noise gate, and each profile's centroid.

use nalgebra::Vector2;

use super::Mask;
use super::obliquity::{Profile, correct_obliquity};
use super::{Centres, Level, Params, Plane, PrintEdges, percentile, rank};

/// True (rows) when the bright stripe pixels spread more vertically than horizontally; only
/// the pixels inside `mask` count, where one is given.
pub(super) fn orientation<P: Level>(p: &Plane<'_, P>, mask: Option<&Mask>) -> Option<bool> {
    let held =
        |i: usize| mask.is_none_or(|m| m.holds(Vector2::new((i % p.w) as f64, (i / p.w) as f64)));
    let top = percentile(
        match mask {
            None => p.data.iter().step_by(2).map(|&x| x.into()).collect(),
            Some(_) => p
                .data
                .iter()
                .enumerate()
                .step_by(2)
                .filter(|(i, _)| held(*i))
                .map(|(_, &x)| x.into())
                .collect(),
        },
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
                if level.into() > bright && held(v * p.w + r * RUN + i) {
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

robocal_core::avx2_dispatch! {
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
pub(super) fn ridge<P: Level>(line: &[P], w: usize) -> (usize, f64) as ridge_body {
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
pub(super) fn lines_of<'a, P: Level>(
    p: &Plane<'a, P>,
    along_rows: bool,
) -> std::borrow::Cow<'a, [P]> {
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
pub(super) fn line_of<P>(lines: &[P], len: usize, l: usize) -> &[P] {
    &lines[l * len..(l + 1) * len]
}

/// Full width at half height above the local background, in pixels.
pub(super) fn fwhm<P: Level>(
    p: &Plane<'_, P>,
    along_rows: bool,
    line: usize,
    k: usize,
    w: usize,
) -> f64 {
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
pub(super) fn noise<P: Level>(p: &Plane<'_, P>) -> f64 {
    noise_of_median(percentile(neighbour_differences(p).collect(), 0.5))
}

/// The differences [`noise`] takes its median of.
pub(super) fn neighbour_differences<'a, P: Level>(
    p: &Plane<'a, P>,
) -> impl Iterator<Item = f64> + 'a {
    let data = p.data;
    data.windows(2)
        .step_by(7)
        .map(|d| (d[1].into() - d[0].into()).abs())
}

pub(super) fn noise_of_median(median: f64) -> f64 {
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
pub(super) fn noise_gate<P: Level>(p: &Plane<'_, P>, params: &Params, typical: f64) -> Option<f64> {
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
/// The fewest lines that must see the stripe above the noise for an image to hold one.
const MIN_STRIPE_LINES: usize = 10;

/// The stripe's centres across `p`, one per line where a profile passes the gates: the noise
/// gate (`min_snr` times the image's noise), the peak gate (`min_peak` of the typical ridge),
/// a width like the stripe's, no print edge in its window (`edge`) and inside `mask`.
///
/// With `reflectance` (the board image at the same pose), the peak gate compares the laser's
/// irradiance, not the light the surface returns: each ridge is taken relative to the board's
/// level under it (floored at a twentieth of the board's bright level), so that a stripe dim on
/// a dark plate and bright (or saturated) on light circles is one stripe.
pub(super) fn measure<P: Level>(
    p: &Plane<'_, P>,
    along_rows: bool,
    params: &Params,
    edge: Option<&PrintEdges<'_>>,
    local_background: Option<()>,
    mask: Option<&Mask>,
    reflectance: Option<&[f32]>,
) -> std::result::Result<Centres, String> {
    let (n_lines, len) = p.lines(along_rows);
    // The pixel at position `k` of line `line`, and whether the mask holds it.
    let pixel = |line: usize, k: f64| {
        if along_rows {
            Vector2::new(k, line as f64)
        } else {
            Vector2::new(line as f64, k)
        }
    };
    let held = |line: usize, k: f64| mask.is_none_or(|m| m.holds(pixel(line, k)));
    let floor = reflectance
        .map(|b| 0.05 * percentile(b.iter().step_by(7).map(|&x| f64::from(x)).collect(), 0.99));
    // A ridge's response relative to the board's level under it (itself without a board).
    let relative = |line: usize, k: usize, r: f64| match (reflectance, floor) {
        (Some(b), Some(floor)) => {
            let i = if along_rows {
                line * p.w + k
            } else {
                k * p.w + line
            };
            r / b.get(i).map_or(floor, |&x| f64::from(x).max(floor))
        }
        _ => r,
    };
    // First pass with a generous ridge half-width, to find the stripe and its width.
    let w0 = 6;
    let lines = lines_of(p, along_rows);
    let first: Vec<(usize, f64)> = (0..n_lines)
        .map(|l| ridge(line_of(&lines, len, l), w0))
        .collect();
    // Lines whose ridge lies outside the mask say nothing of the stripe on the board.
    let inside: Vec<bool> = first
        .iter()
        .enumerate()
        .map(|(l, b)| held(l, b.0 as f64))
        .collect();
    let typical = percentile(
        first
            .iter()
            .zip(&inside)
            .filter(|(_, i)| **i)
            .map(|(b, _)| b.1)
            .collect(),
        0.75,
    );
    let typical_rel = match reflectance {
        Some(_) => percentile(
            first
                .iter()
                .enumerate()
                .zip(&inside)
                .filter(|(_, i)| **i)
                .map(|((l, b), _)| relative(l, b.0, b.1))
                .collect(),
            0.75,
        ),
        None => typical,
    };
    // Relative ridges take the noise gate always: its shortcut compares it with the peak gate
    // in the image's own levels.
    let noise_gate = match reflectance {
        Some(_) => Some(params.min_snr * noise(p)),
        None => noise_gate(p, params, typical),
    };
    // The image holds a stripe when a part of its lines sees one above the noise (a quarter of
    // them wherever the typical ridge clears the gate; a stripe dim over a dark plate and
    // bright over light circles clears it on fewer).
    if let Some(gate) = noise_gate.filter(|gate| !(typical > *gate)) {
        let lines = inside.iter().filter(|i| **i).count();
        let above = first
            .iter()
            .zip(&inside)
            .filter(|(b, i)| **i && b.1 > gate)
            .count();
        if above < MIN_STRIPE_LINES.max(lines / 20) {
            return Err("no laser stripe in the image (laser off?)".into());
        }
    }
    let widths: Vec<f64> = first
        .iter()
        .enumerate()
        .filter(|(l, b)| relative(*l, b.0, b.1) > 0.8 * typical_rel && inside[*l])
        .map(|(l, b)| fwhm(p, along_rows, l, b.0, w0) / 2.3548)
        .collect();
    let sigma = percentile(widths, 0.5).max(0.5);
    let w = ((2.5 * sigma).ceil() as usize).max(2);
    let half = (params.window_sigmas * sigma).ceil() as usize + 1;
    let mut out = Vec::new();
    for line in 0..n_lines {
        let (k, r) = ridge(line_of(&lines, len, line), w);
        if relative(line, k, r) < params.min_peak * typical_rel
            || noise_gate.is_some_and(|gate| r < gate)
            || !held(line, k as f64)
        {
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
        if (c - k as f64).abs() > 1.5 || !held(line, c) {
            continue;
        }
        if edge.is_some_and(|e| touches_edge(e, p.w, along_rows, line, c, half, len)) {
            continue;
        }
        out.push(Profile {
            line,
            centre: c,
            mass,
            var,
            normal_var: var,
        });
    }
    // Scan profiles only: the board's brightness steps at each circle, unlike the model's.
    let out = if params.oblique_correction && local_background.is_some() {
        correct_obliquity(&out, params.max_obliquity_deg)
    } else {
        out
    };
    if out.len() < 10 {
        return Err(format!(
            "only {} stripe profiles could be measured (laser off, or the stripe off the board?)",
            out.len()
        ));
    }
    Ok(Centres {
        pixels: out.iter().map(|q| pixel(q.line, q.centre)).collect(),
        spread_px2: out.iter().map(|q| q.normal_var).collect(),
        along_rows,
        width_px: sigma,
    })
}

/// Whether the window `c ± half` of line `line` (of `len` pixels, in an image `w` wide), with
/// a pixel to spare each side, touches a print edge.
fn touches_edge(
    e: &PrintEdges<'_>,
    w: usize,
    along_rows: bool,
    line: usize,
    c: f64,
    half: usize,
    len: usize,
) -> bool {
    let (lo, hi) = (
        (c - half as f64).floor() as usize,
        (c + half as f64).ceil() as usize,
    );
    (lo.saturating_sub(1)..=(hi + 1).min(len - 1)).any(|q| {
        let idx = if along_rows {
            line * w + q
        } else {
            q * w + line
        };
        e.at(idx)
    })
}

/// Centroid of the profile over `centre ± half`, with partial weights at the window's ends so
/// that it is a continuous function of `centre`. With `local` a linear background through the
/// window's ends is removed first.
pub(super) fn centroid<P: Level>(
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
