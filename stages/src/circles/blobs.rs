//! Blobs: the image as ink, an adaptive threshold from an integral image, and the connected components whose moments describe a filled ellipse.

use nalgebra::{Matrix2, Vector2};

use robocal_core::decode::Gray;
use robocal_core::session::Polarity;

use super::{Blob, Params};

/// The image turned so that circles are bright ("ink" ≥ 0 on them), as f64.
pub(super) fn ink(image: &Gray, polarity: Polarity) -> Vec<f64> {
    match polarity {
        Polarity::DarkOnLight => image
            .data
            .iter()
            .map(|&g| f64::from(image.max_level - g))
            .collect(),
        Polarity::LightOnDark => image.data.iter().map(|&g| f64::from(g)).collect(),
    }
}

pub(super) fn blobs(ink: &[f64], w: usize, h: usize, params: &Params) -> Vec<Blob> {
    let integral = integral_image(ink, w, h);
    let mut sample: Vec<f64> = ink.iter().step_by(7).copied().collect();
    let mut pct = |p: f64| {
        let k = ((sample.len().max(1) - 1) as f64 * p) as usize;
        robocal_core::solve::order_statistic(&mut sample, k).unwrap_or(0.0)
    };
    let tau = params.threshold * (pct(0.99) - pct(0.01)).max(1e-9);
    let half = (w.min(h) / 16).max(8);
    let fg = foreground(ink, &integral, w, h, half, tau);
    let max_area = w * h / 20;
    let mut out = Vec::new();
    for comp in components(&fg, w, h) {
        let Component {
            n,
            su,
            sv,
            suu,
            suv,
            svv,
            border,
        } = comp;
        let (su, sv, suu, suv, svv) = (su as f64, sv as f64, suu as f64, suv as f64, svv as f64);
        if n < params.min_area_px || n > max_area {
            continue;
        }
        let nf = n as f64;
        let c = Vector2::new(su / nf, sv / nf);
        let cov = Matrix2::new(
            suu / nf - c.x * c.x + 1.0 / 12.0,
            suv / nf - c.x * c.y,
            suv / nf - c.x * c.y,
            svv / nf - c.y * c.y + 1.0 / 12.0,
        );
        let det = cov.determinant();
        if !(det > 0.0) {
            continue;
        }
        // A filled ellipse has area 4π·√det(cov); its axes may differ by up to 4× (75° tilt).
        let fill = nf / (4.0 * std::f64::consts::PI * det.sqrt());
        let e = cov.symmetric_eigenvalues();
        let axis_ratio = (e.min() / e.max()).sqrt();
        let ellipse = (0.8..1.25).contains(&fill) && axis_ratio > 0.25;
        // A circle cut by the border is less than an ellipse, but still convex and compact.
        let cut = border && (0.45..1.25).contains(&fill) && axis_ratio > 0.15;
        if (ellipse && !border) || cut {
            out.push(Blob {
                centroid: c,
                area: nf,
                cov,
                clipped: border,
            });
        }
    }
    out
}

/// A connected set of foreground pixels (8-neighbour) and its moments: the count `n` and the
/// sums of u, v, u², uv and v² over its pixels (integers, exact), and whether it touches the
/// image border.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Component {
    pub(super) n: usize,
    pub(super) su: u64,
    pub(super) sv: u64,
    pub(super) suu: u64,
    pub(super) suv: u64,
    pub(super) svv: u64,
    pub(super) border: bool,
}

/// The first index from `from` on where `row` holds `value`, or `row.len()`. Runs of 16
/// that hold none are passed over by a reduction without early exit (which vectorises); most
/// of a row is background, most of a circle's run foreground.
pub(super) fn first_equal(row: &[bool], from: usize, value: bool) -> usize {
    const RUN: usize = 16;
    let mut start = from;
    for run in row[from.min(row.len())..].chunks(RUN) {
        let any = run.iter().fold(false, |a, &f| a | (f == value));
        if any {
            return start + run.iter().position(|&f| f == value).unwrap_or(run.len());
        }
        start += run.len();
    }
    row.len()
}

/// The connected components of `fg` (`w × h`, 8-neighbour), in the raster order of their first
/// pixel. Labelled by runs: each row's runs of foreground are joined (union–find) to the runs
/// of the row above that touch them, diagonals included, and a run's moments are closed-form
/// sums. A pixel is read once, where a flood fill reads each of its 8 neighbours.
pub(super) fn components(fg: &[bool], w: usize, h: usize) -> Vec<Component> {
    if w == 0 {
        return Vec::new();
    }
    // Runs [u0, u1) of row v, in raster order.
    let mut runs: Vec<(usize, usize, usize)> = Vec::new();
    let mut parent: Vec<usize> = Vec::new();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut above = 0..0;
    for (v, row) in fg.chunks_exact(w).enumerate().take(h) {
        let first = runs.len();
        let mut u = 0;
        while u < w {
            let u0 = first_equal(row, u, true);
            if u0 == w {
                break;
            }
            let u1 = first_equal(row, u0, false);
            let me = runs.len();
            runs.push((v, u0, u1));
            parent.push(me);
            // Runs above that touch [u0 − 1, u1 + 1): they start before u1 + 1 and end after
            // u0 − 1. The row above's runs are sorted, so skip those that end too early.
            while above.start < above.end && runs[above.start].2 < u0 {
                above.start += 1;
            }
            let mut k = above.start;
            while k < above.end && runs[k].1 <= u1 {
                let (a, b) = (root(&mut parent, k), root(&mut parent, me));
                // The smaller index (the earlier run) stays the root.
                let (lo, hi) = (a.min(b), a.max(b));
                parent[hi] = lo;
                k += 1;
            }
            // The last run above that touched may touch the next run of this row too.
            above.start = k.saturating_sub(1).max(above.start);
            u = u1;
        }
        above = first..runs.len();
    }
    // Moments per root; a root is its component's first run, so raster order is root order.
    let mut index = vec![usize::MAX; runs.len()];
    let mut out: Vec<Component> = Vec::new();
    for i in 0..runs.len() {
        let r = root(&mut parent, i);
        if index[r] == usize::MAX {
            index[r] = out.len();
            out.push(Component::default());
        }
        let (v, u0, u1) = runs[i];
        let c = &mut out[index[r]];
        let (len, v64) = ((u1 - u0) as u64, v as u64);
        // Σu and Σu² over u0..u1 by the formulas for 0..n.
        let s1 = |n: u64| n * n.saturating_sub(1) / 2;
        let s2 = |n: u64| n * n.saturating_sub(1) * (2 * n).saturating_sub(1) / 6;
        let su = s1(u1 as u64) - s1(u0 as u64);
        c.n += u1 - u0;
        c.su += su;
        c.sv += len * v64;
        c.suu += s2(u1 as u64) - s2(u0 as u64);
        c.suv += su * v64;
        c.svv += len * v64 * v64;
        c.border |= u0 == 0 || u1 == w || v == 0 || v + 1 == h;
    }
    out
}

/// The integral image of `ink` (`w × h`), `(w + 1) × (h + 1)` with a zero first row and
/// column: entry `(v, u)` is the sum over rows `< v` and columns `< u`.
///
/// Entry `(v + 1, u + 1)` is entry `(v, u + 1)` plus the running sum of ink's row `v` to `u`.
/// That running sum is a chain of additions, each waiting for the one before: one row at a
/// time, the adder idles for most of its latency. Four rows are run side by side, each with
/// its own sum (four independent chains); every entry is the same two operands added, so the
/// image is the same to the bit as row by row.
pub(super) fn integral_image(ink: &[f64], w: usize, h: usize) -> Vec<f64> {
    const ROWS: usize = 4;
    let stride = w + 1;
    let mut integral = vec![0.0f64; stride * (h + 1)];
    if w == 0 {
        return integral;
    }
    let mut v = 0;
    for quad in ink.chunks_exact(ROWS * w).take(h / ROWS) {
        let (done, rest) = integral.split_at_mut((v + 1) * stride);
        let above = &done[v * stride + 1..(v + 1) * stride];
        let (o0, rest) = rest.split_at_mut(stride);
        let (o1, rest) = rest.split_at_mut(stride);
        let (o2, o3) = rest.split_at_mut(stride);
        let (o0, o1, o2, o3) = (&mut o0[1..], &mut o1[1..], &mut o2[1..], &mut o3[1..stride]);
        let (x0, rest) = quad.split_at(w);
        let (x1, rest) = rest.split_at(w);
        let (x2, x3) = rest.split_at(w);
        let mut run = [0.0f64; ROWS];
        for u in 0..w {
            run[0] += x0[u];
            o0[u] = above[u] + run[0];
            run[1] += x1[u];
            o1[u] = o0[u] + run[1];
            run[2] += x2[u];
            o2[u] = o1[u] + run[2];
            run[3] += x3[u];
            o3[u] = o2[u] + run[3];
        }
        v += ROWS;
    }
    // The last rows (fewer than four), one at a time, on zipped slices.
    for (v, ink_row) in ink.chunks_exact(w).enumerate().take(h).skip(v) {
        let (done, rest) = integral.split_at_mut((v + 1) * stride);
        let above = &done[v * stride + 1..];
        let mut row = 0.0;
        for ((out, &up), &x) in rest[1..stride].iter_mut().zip(above).zip(ink_row) {
            row += x;
            *out = up + row;
        }
    }
    integral
}

robocal_core::avx2_dispatch! {
/// Pixels whose ink exceeds the local mean over a `(2·half + 1)²` window (clipped by the
/// image's sides), from the integral image `(w + 1) × (h + 1)`, by more than `tau`.
///
/// Run compiled for AVX2 where the CPU has it ([`robocal_core::cpu`]): the same map.
pub(super) fn foreground(
    ink: &[f64],
    integral: &[f64],
    w: usize,
    h: usize,
    half: usize,
    tau: f64,
) -> Vec<bool> as foreground_body {
    let mut fg = vec![false; w * h];
    let stride = w + 1;
    for ((v, fg_row), ink_row) in fg.chunks_exact_mut(w).enumerate().zip(ink.chunks_exact(w)) {
        let (v0, v1) = (v.saturating_sub(half), (v + half + 1).min(h));
        let (top, bottom) = (
            &integral[v0 * stride..(v0 + 1) * stride],
            &integral[v1 * stride..(v1 + 1) * stride],
        );
        let rows = (v1 - v0) as f64;
        let local = |u0: usize, u1: usize, ink: f64| {
            let s = bottom[u1] - top[u1] - bottom[u0] + top[u0];
            let mean = s / (rows * (u1 - u0) as f64);
            ink - mean > tau
        };
        // Columns whose window the image's sides clip, then the interior, where the window
        // is [u − half, u + half + 1) throughout: one pass over zipped slices, no index checks.
        let start = half.min(w);
        let inner = start..w.saturating_sub(half).max(start);
        for u in (0..inner.start).chain(inner.end..w) {
            fg_row[u] = local(u.saturating_sub(half), (u + half + 1).min(w), ink_row[u]);
        }
        if inner.is_empty() {
            continue;
        }
        let area = rows * (2 * half + 1) as f64;
        let interior = fg_row[inner.clone()]
            .iter_mut()
            .zip(&ink_row[inner.clone()])
            .zip(&bottom[inner.start + half + 1..])
            .zip(&top[inner.start + half + 1..])
            .zip(&bottom[inner.start - half..])
            .zip(&top[inner.start - half..]);
        for (((((f, &i), &b1), &t1), &b0), &t0) in interior {
            *f = i - (b1 - t1 - b0 + t0) / area > tau;
        }
    }
    fg
}
}
