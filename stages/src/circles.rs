//! Stage `circles`: the circle grid in a board image, labelled and measured.
//!
//! 1. **Blobs.** An adaptive threshold (the local mean over a window of 1/8 of the image,
//!    from an integral image) splits circles from the board; connected components (8-neighbour)
//!    whose second moments describe a filled ellipse are kept. Clutter — text, texture, the
//!    scene around the board — mostly fails that test, and what passes is sorted out by the grid.
//! 2. **Grid.** From a seed blob, its nearest neighbours (kiddo k-d tree) give two lattice
//!    steps; the lattice grows cell by cell, each step predicted from the neighbour's own step,
//!    so it follows perspective. A seed whose lattice is exactly `rows × cols` wins.
//! 3. **Labels.** The lattice is oriented as the image (images are never mirrored), which leaves
//!    four rotations; the markers (larger circles, found by their area relative to the local
//!    scale of the lattice homography) pick the one that matches session.yaml. None or several
//!    matching rotations reject the view, with the reason.
//! 4. **Centroids.** The gravity method of the paper: the centroid of the blob's contrast
//!    `1 − I/b(u, v)` over the blob's ellipse dilated by the blur margin, with the background
//!    `b` a plane fitted to a ring around it, so an illumination gradient does not pull it.
//!    The perspective bias of centroids is removed later, by the solvers
//!    ([`crate::centroid_bias`]), which know the pose.

use std::collections::{HashMap, VecDeque};
use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

use crate::decode::Gray;
use crate::session::{Polarity, Target};
use crate::solve::homography::{apply, homography};

/// Parameters of `circles`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "CirclesParams")]
pub struct Params {
    /// Minimum blob area, pixels.
    pub min_area_px: usize,
    /// Contrast a pixel needs to belong to a circle, as a fraction of the image's grey range.
    pub threshold: f64,
    /// How far beyond a blob's edge the centroid window reaches (the blur), pixels.
    pub window_margin_px: f64,
    /// Seeds tried before the view is given up.
    pub max_seeds: usize,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            min_area_px: 12,
            threshold: 0.2,
            window_margin_px: 3.0,
            max_seeds: 200,
        }
    }
}

/// One labelled circle.
#[derive(Debug, Clone, PartialEq)]
pub struct Circle {
    pub row: u32,
    pub col: u32,
    /// Gravity centroid, pixels (not yet corrected for perspective bias).
    pub pixel: Vector2<f64>,
    pub area_px: f64,
}

/// A blob: a candidate circle.
#[derive(Debug, Clone)]
struct Blob {
    centroid: Vector2<f64>,
    area: f64,
    /// Second central moments (pixels²).
    cov: Matrix2<f64>,
    /// Touches the image border: usable to label the grid, never measured.
    clipped: bool,
}

/// Detects and labels the grid. `Err` carries the reason the view is rejected.
pub fn detect(
    image: &Gray,
    target: &Target,
    params: &Params,
) -> std::result::Result<Vec<Circle>, String> {
    if image.width < 8 || image.height < 8 || image.data.len() != image.width * image.height {
        return Err(format!(
            "a {} × {} image cannot hold a grid",
            image.width, image.height
        ));
    }
    let ink = ink(image, target.polarity);
    let blobs = blobs(&ink, image.width, image.height, params);
    if blobs.len() < (target.rows * target.cols) as usize {
        return Err(format!(
            "found {} circle-like blobs, fewer than the {} × {} grid",
            blobs.len(),
            target.rows,
            target.cols
        ));
    }
    let lattice = find_lattice(&blobs, target, params)?;
    let labelled = label(&blobs, &lattice, target)?;
    let mut out = Vec::with_capacity(labelled.len());
    let level = Level {
        polarity: target.polarity,
        max: f64::from(image.max_level),
    };
    for (row, col, b) in labelled {
        // A circle cut by the image border, or too close to it for its window, labels the
        // grid but is not measured.
        if blobs[b].clipped {
            continue;
        }
        let Some(pixel) =
            gravity_centroid(&ink, image.width, image.height, &blobs[b], level, params)
        else {
            continue;
        };
        out.push(Circle {
            row,
            col,
            pixel,
            area_px: blobs[b].area,
        });
    }
    out.sort_by_key(|c| (c.row, c.col));
    if out.len() < 4 {
        return Err(format!(
            "only {} circles of the grid can be measured away from the image border",
            out.len()
        ));
    }
    Ok(out)
}

/// The image turned so that circles are bright ("ink" ≥ 0 on them), as f64.
fn ink(image: &Gray, polarity: Polarity) -> Vec<f64> {
    match polarity {
        Polarity::DarkOnLight => image
            .data
            .iter()
            .map(|&g| f64::from(image.max_level - g))
            .collect(),
        Polarity::LightOnDark => image.data.iter().map(|&g| f64::from(g)).collect(),
    }
}

fn blobs(ink: &[f64], w: usize, h: usize, params: &Params) -> Vec<Blob> {
    let integral = integral_image(ink, w, h);
    let mut sample: Vec<f64> = ink.iter().step_by(7).copied().collect();
    let mut pct = |p: f64| {
        let k = ((sample.len().max(1) - 1) as f64 * p) as usize;
        crate::solve::order_statistic(&mut sample, k).unwrap_or(0.0)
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
struct Component {
    n: usize,
    su: u64,
    sv: u64,
    suu: u64,
    suv: u64,
    svv: u64,
    border: bool,
}

/// The first index from `from` on where `row` holds `value`, or `row.len()`. Runs of 16
/// that hold none are passed over by a reduction without early exit (which vectorises); most
/// of a row is background, most of a circle's run foreground.
fn first_equal(row: &[bool], from: usize, value: bool) -> usize {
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
fn components(fg: &[bool], w: usize, h: usize) -> Vec<Component> {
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
fn integral_image(ink: &[f64], w: usize, h: usize) -> Vec<f64> {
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

crate::cpu::avx2_dispatch! {
/// Pixels whose ink exceeds the local mean over a `(2·half + 1)²` window (clipped by the
/// image's sides), from the integral image `(w + 1) × (h + 1)`, by more than `tau`.
///
/// Run compiled for AVX2 where the CPU has it ([`crate::cpu`]): the same map.
fn foreground(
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

/// Lattice coordinates (i, j) → blob index.
type Lattice = HashMap<(i32, i32), usize>;

fn find_lattice(
    blobs: &[Blob],
    target: &Target,
    params: &Params,
) -> std::result::Result<Lattice, String> {
    let points: Vec<[f64; 2]> = blobs.iter().map(|b| [b.centroid.x, b.centroid.y]).collect();
    let tree: ImmutableKdTree<f64, 2> =
        ImmutableKdTree::new_from_slice(&points).map_err(|e| format!("k-d tree: {e:?}"))?;
    let n_grid = (target.rows * target.cols) as usize;
    let nearest = |p: Vector2<f64>, k: usize| -> Vec<(f64, usize)> {
        tree.query(&[p.x, p.y])
            .nearest_n::<SquaredEuclidean<f64>>(NonZero::new(k).unwrap_or(NonZero::<usize>::MIN))
            .execute()
            .into_iter()
            .map(|r| (r.distance.sqrt(), r.item as usize))
            .collect()
    };
    // Seeds: blobs of the most common size first.
    let mut areas: Vec<f64> = blobs.iter().map(|b| b.area).collect();
    areas.sort_by(f64::total_cmp);
    let mut order: Vec<usize> = (0..blobs.len()).collect();
    order.sort_by(|&a, &b| {
        let score = |i: usize| {
            let a = blobs[i].area;
            let m = areas[areas.len() / 2];
            (a / m).ln().abs()
        };
        score(a).total_cmp(&score(b))
    });
    let mut best_partial = 0usize;
    for &seed in order.iter().take(params.max_seeds) {
        let nn = nearest(blobs[seed].centroid, 9);
        let similar = |i: usize| {
            let r = blobs[i].area / blobs[seed].area;
            (0.5..2.0).contains(&r)
        };
        let cands: Vec<(f64, usize)> = nn
            .into_iter()
            .filter(|&(_, i)| i != seed && similar(i))
            .collect();
        let Some(&(_, ia)) = cands.first() else {
            continue;
        };
        let a = blobs[ia].centroid - blobs[seed].centroid;
        let Some(&(_, ib)) = cands.iter().skip(1).find(|&&(_, i)| {
            let b = blobs[i].centroid - blobs[seed].centroid;
            (a.dot(&b) / (a.norm() * b.norm())).abs() < 0.5
        }) else {
            continue;
        };
        let mut b = blobs[ib].centroid - blobs[seed].centroid;
        if b.norm() > 2.0 * a.norm() || a.norm() > 2.0 * b.norm() {
            continue;
        }
        // Orient the lattice as the image: i along a, j along b with a × b > 0.
        let mut a = a;
        if a.x * b.y - a.y * b.x < 0.0 {
            std::mem::swap(&mut a, &mut b);
        }
        let lattice = grow(blobs, seed, a, b, &nearest, n_grid);
        if lattice.len() == n_grid {
            let (imin, imax, jmin, jmax) = extent(&lattice);
            let (ni, nj) = ((imax - imin + 1) as u32, (jmax - jmin + 1) as u32);
            if (ni, nj) == (target.cols, target.rows) || (ni, nj) == (target.rows, target.cols) {
                return Ok(lattice);
            }
        }
        best_partial = best_partial.max(lattice.len().min(n_grid));
    }
    Err(format!(
        "no {} × {} grid found: the largest lattice had {} of {} circles (occluded, out of view or cluttered)",
        target.rows, target.cols, best_partial, n_grid
    ))
}

fn extent(l: &Lattice) -> (i32, i32, i32, i32) {
    let imin = l.keys().map(|k| k.0).min().unwrap_or(0);
    let imax = l.keys().map(|k| k.0).max().unwrap_or(0);
    let jmin = l.keys().map(|k| k.1).min().unwrap_or(0);
    let jmax = l.keys().map(|k| k.1).max().unwrap_or(0);
    (imin, imax, jmin, jmax)
}

fn grow(
    blobs: &[Blob],
    seed: usize,
    a: Vector2<f64>,
    b: Vector2<f64>,
    nearest: &dyn Fn(Vector2<f64>, usize) -> Vec<(f64, usize)>,
    n_grid: usize,
) -> Lattice {
    let mut lattice: Lattice = HashMap::new();
    let mut taken: HashMap<usize, (i32, i32)> = HashMap::new();
    // Per cell: its local steps along i and j.
    let mut steps: HashMap<(i32, i32), (Vector2<f64>, Vector2<f64>)> = HashMap::new();
    lattice.insert((0, 0), seed);
    taken.insert(seed, (0, 0));
    steps.insert((0, 0), (a, b));
    let mut queue = VecDeque::from([(0i32, 0i32)]);
    while let Some(cell) = queue.pop_front() {
        if lattice.len() > n_grid + 2 {
            break;
        }
        let p = blobs[lattice[&cell]].centroid;
        let (sa, sb) = steps[&cell];
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let next = (cell.0 + di, cell.1 + dj);
            if lattice.contains_key(&next) {
                continue;
            }
            let step = sa * f64::from(di) + sb * f64::from(dj);
            let predicted = p + step;
            let Some(&(d, k)) = nearest(predicted, 1).first() else {
                continue;
            };
            if d > 0.3 * step.norm() || taken.contains_key(&k) {
                continue;
            }
            let ratio = blobs[k].area / blobs[lattice[&cell]].area;
            if !(0.15..6.5).contains(&ratio) {
                continue;
            }
            let actual = blobs[k].centroid - p;
            let (na, nb) = if di != 0 {
                (actual * f64::from(di), sb)
            } else {
                (sa, actual * f64::from(dj))
            };
            lattice.insert(next, k);
            taken.insert(k, next);
            steps.insert(next, (na, nb));
            queue.push_back(next);
        }
    }
    lattice
}

/// A rotation of the lattice: (i, j, ni, nj) → (col, row).
type Rotation = fn(i32, i32, i32, i32) -> (i32, i32);

/// Assigns (row, col) to every lattice cell from the markers.
fn label(
    blobs: &[Blob],
    lattice: &Lattice,
    target: &Target,
) -> std::result::Result<Vec<(u32, u32, usize)>, String> {
    let (imin, _, jmin, _) = extent(lattice);
    let cells: Vec<((i32, i32), usize)> = lattice
        .iter()
        .map(|(&(i, j), &b)| ((i - imin, j - jmin), b))
        .collect();
    // Lattice homography: local area scale, to compare blob areas across perspective.
    let src: Vec<Vector2<f64>> = cells
        .iter()
        .map(|((i, j), _)| Vector2::new(f64::from(*i), f64::from(*j)))
        .collect();
    let dst: Vec<Vector2<f64>> = cells.iter().map(|(_, b)| blobs[*b].centroid).collect();
    let h = homography(&src, &dst).ok_or("the grid's centres are degenerate")?;
    let scale = |p: Vector2<f64>| local_area(&h, p);
    let score: Vec<f64> = cells
        .iter()
        .zip(&src)
        .map(|((_, b), p)| blobs[*b].area / scale(*p))
        .collect();
    let mut sorted = score.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let Some(markers) = &target.markers else {
        return Err("session.yaml names no markers, so the grid's orientation is ambiguous".into());
    };
    let ratio = markers.diameter_mm / target.diameter_mm;
    let is_marker: Vec<bool> = score.iter().map(|s| s / median > ratio).collect();
    let (ni, nj) = (
        cells.iter().map(|c| c.0.0).max().unwrap_or(0) + 1,
        cells.iter().map(|c| c.0.1).max().unwrap_or(0) + 1,
    );
    let (cols, rows) = (target.cols as i32, target.rows as i32);
    // The four rotations that keep the image's orientation: (i, j) → (col, row).
    let rotations: [(&str, Rotation, bool); 4] = [
        ("0°", |i, j, _, _| (i, j), false),
        ("90°", |i, j, ni, _| (j, ni - 1 - i), true),
        ("180°", |i, j, ni, nj| (ni - 1 - i, nj - 1 - j), false),
        ("270°", |i, j, _, nj| (nj - 1 - j, i), true),
    ];
    let mut matches = Vec::new();
    for (name, f, swaps) in rotations {
        let dims = if swaps { (nj, ni) } else { (ni, nj) };
        if dims != (cols, rows) {
            continue;
        }
        let ok = cells.iter().zip(&is_marker).all(|(((i, j), _), &m)| {
            let (c, r) = f(*i, *j, ni, nj);
            m == markers.cells.contains(&[r as u32, c as u32])
        });
        if ok {
            matches.push((name, f));
        }
    }
    match matches.as_slice() {
        [(_, f)] => Ok(cells
            .iter()
            .map(|((i, j), b)| {
                let (c, r) = f(*i, *j, ni, nj);
                (r as u32, c as u32, *b)
            })
            .collect()),
        [] => {
            let found = is_marker.iter().filter(|&&m| m).count();
            Err(format!(
                "the grid's orientation cannot be fixed: {found} circles look like markers, and no rotation of the grid puts them on the {} marker cells of session.yaml",
                markers.cells.len()
            ))
        }
        several => Err(format!(
            "the grid's orientation is ambiguous: {} rotations match the markers",
            several.len()
        )),
    }
}

/// |det ∂H/∂p| at p: image area of a unit lattice cell there.
fn local_area(h: &Matrix3<f64>, p: Vector2<f64>) -> f64 {
    let e = 1e-3;
    let o = apply(h, p);
    let du = (apply(h, p + Vector2::new(e, 0.0)) - o) / e;
    let dv = (apply(h, p + Vector2::new(0.0, e)) - o) / e;
    (du.x * dv.y - du.y * dv.x).abs()
}

/// How to turn a background level in ink back into the illumination it stands for.
#[derive(Clone, Copy)]
struct Level {
    polarity: Polarity,
    max: f64,
}

impl Level {
    /// The board's grey level where the ink background is `bg` (the illumination, up to the
    /// board's reflectance) is `sign·bg + offset`: `max − bg` dark on light, `bg` light on
    /// dark. As an affine map the loops that use it have no branch.
    fn affine(self) -> (f64, f64) {
        match self.polarity {
            Polarity::DarkOnLight => (-1.0, self.max),
            Polarity::LightOnDark => (1.0, 0.0),
        }
    }
}

/// A window pixel in the ring ([`Ellipse::window_flags`]): inside the outer ellipse, outside
/// the inner one.
const RING: u8 = 1;
/// A window pixel inside the inner ellipse (the dilated blob).
const WITHIN: u8 = 3;

/// A blob's ellipse: centre `c`, unit axes `e1` and `e2`, semi-axes `a` and `b` (px).
struct Ellipse {
    c: Vector2<f64>,
    e1: [f64; 2],
    e2: [f64; 2],
    a: f64,
    b: f64,
}

impl Ellipse {
    /// Each pixel of the window `cols × rows`, row by row: [`WITHIN`] the ellipse grown by
    /// `inner` px on each semi-axis, in the [`RING`] out to `outer` (≥ `inner`), or 0 outside.
    /// Pixel `p` is inside the ellipse grown by `g` when `x² + y² ≤ 1` for
    /// `x = (p − c)·e1 / (a + g)` and `y = (p − c)·e2 / (b + g)`. A row's pixels are tested in
    /// one loop without branches, whose four divisions a pixel run in vector lanes (where the
    /// tests one pixel at a time skipped the inner one outside the outer ellipse, and branched).
    /// The tests round as those did: `u as f64 − c.x` is the same once a column, and a
    /// two-component dot product is nalgebra's two products and one sum.
    fn window_flags(
        &self,
        cols: std::ops::RangeInclusive<usize>,
        rows: std::ops::RangeInclusive<usize>,
        inner: f64,
        outer: f64,
    ) -> Vec<u8> {
        let dxs: Vec<f64> = cols.map(|u| u as f64 - self.c.x).collect();
        let (a_in, b_in, a_out, b_out) = (
            self.a + inner,
            self.b + inner,
            self.a + outer,
            self.b + outer,
        );
        let ([e1x, e1y], [e2x, e2y]) = (self.e1, self.e2);
        let mut flags = Vec::with_capacity(dxs.len() * rows.clone().count());
        for v in rows {
            let dy = v as f64 - self.c.y;
            flags.extend(dxs.iter().map(|&dx| {
                let (d1, d2) = (dx * e1x + dy * e1y, dx * e2x + dy * e2y);
                let (xo, yo, xi, yi) = (d1 / a_out, d2 / b_out, d1 / a_in, d2 / b_in);
                let out = xo * xo + yo * yo <= 1.0;
                let within = out & (xi * xi + yi * yi <= 1.0);
                u8::from(out) | u8::from(within) << 1
            }));
        }
        flags
    }
}

/// The gravity centroid of a blob.
fn gravity_centroid(
    ink: &[f64],
    w: usize,
    h: usize,
    blob: &Blob,
    level: Level,
    params: &Params,
) -> Option<Vector2<f64>> {
    let eig = blob.cov.symmetric_eigen();
    let (e1, e2) = (
        eig.eigenvectors.column(0).into_owned(),
        eig.eigenvectors.column(1).into_owned(),
    );
    // Semi-axes of the filled ellipse: 2·√λ.
    let a = 2.0 * eig.eigenvalues[0].max(0.0).sqrt();
    let b = 2.0 * eig.eigenvalues[1].max(0.0).sqrt();
    let m = params.window_margin_px;
    let ring = 3.0;
    let c = blob.centroid;
    let reach = a.max(b) + m + ring + 1.0;
    let (u0, u1) = ((c.x - reach).floor(), (c.x + reach).ceil());
    let (v0, v1) = ((c.y - reach).floor(), (c.y + reach).ceil());
    if u0 < 0.0 || v0 < 0.0 || u1 >= w as f64 || v1 >= h as f64 {
        return None;
    }
    // Background plane from the ring, fitted to the ink (circles bright): dark intrusions of
    // neighbouring circles are bright in ink and are dropped above the ring's median.
    // Which pixels of the window lie in the dilated ellipse, kept for the weights below.
    let ellipse = Ellipse {
        c,
        e1: [e1.x, e1.y],
        e2: [e2.x, e2.y],
        a,
        b,
    };
    let (cols, rows) = (u0 as usize..=u1 as usize, v0 as usize..=v1 as usize);
    let flags = ellipse.window_flags(cols.clone(), rows.clone(), m, m + ring);
    let mut ring_px = Vec::with_capacity(flags.iter().filter(|&&f| f == RING).count());
    let mut window = flags.iter();
    for v in rows.clone() {
        for u in cols.clone() {
            if window.next() == Some(&RING) {
                ring_px.push((Vector2::new(u as f64, v as f64), ink[v * w + u]));
            }
        }
    }
    if ring_px.len() < 8 {
        return None;
    }
    let mut vals: Vec<f64> = ring_px.iter().map(|r| r.1).collect();
    crate::solve::sort_total(&mut vals);
    let med = vals[vals.len() / 2];
    let spread = (vals[vals.len() * 3 / 4] - vals[vals.len() / 4]).max(1.0);
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for (p, val) in &ring_px {
        if *val > med + 3.0 * spread {
            continue;
        }
        let row = Vector3::new(1.0, p.x - c.x, p.y - c.y);
        ata += row * row.transpose();
        atb += row * *val;
    }
    let plane = ata.try_inverse()? * atb;
    let (sw, su, sv) = contrast_moments(ink, w, &flags, (cols, rows), c, &plane, level);
    if !(sw > 0.0) {
        return None;
    }
    Some(c + Vector2::new(su / sw, sv / sw))
}

/// The contrast weights' sum and first moments about `c` over the window's pixels
/// [`WITHIN`] the dilated ellipse: each pixel's ink above the background plane `plane` (at
/// `(1, u − c.x, v − c.y)`), relative to the local illumination, so that a gradient of light
/// across the circle does not weight one side more.
///
/// A row's weights are computed for the whole window, without branches (their divisions in
/// vector lanes), then summed over its pixels within in the same order as one pixel at a
/// time: 6.2 → 3.7 µs a window of 45 × 45 pixels in a micro-benchmark, the same sums to the
/// bit (unit-tested against the pixel-by-pixel loop).
fn contrast_moments(
    ink: &[f64],
    w: usize,
    flags: &[u8],
    (cols, rows): (
        std::ops::RangeInclusive<usize>,
        std::ops::RangeInclusive<usize>,
    ),
    c: Vector2<f64>,
    plane: &Vector3<f64>,
    level: Level,
) -> (f64, f64, f64) {
    let (sign, offset) = level.affine();
    let floor = 1e-3 * level.max;
    let dxs: Vec<f64> = cols.clone().map(|u| u as f64 - c.x).collect();
    let mut wts = vec![0.0; dxs.len()];
    let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
    for (v, row_flags) in rows.zip(flags.chunks_exact(dxs.len().max(1))) {
        let dy = v as f64 - c.y;
        let row_ink = &ink[v * w + *cols.start()..=v * w + *cols.end()];
        for ((wt, &dx), &level_ink) in wts.iter_mut().zip(&dxs).zip(row_ink) {
            let bg = plane.x + plane.y * dx + plane.z * dy;
            *wt = (level_ink - bg) / (sign * bg + offset).max(floor);
        }
        for ((&f, &wt), &dx) in row_flags.iter().zip(&wts).zip(&dxs) {
            if f == WITHIN {
                sw += wt;
                su += wt * dx;
                sv += wt * dy;
            }
        }
    }
    (sw, su, sv)
}

/// Stage `circles`.
pub struct Circles;

/// Input of `circles`: a board image and the board's description.
pub struct Input<'a> {
    pub image: &'a Gray,
    pub target: &'a Target,
}

impl crate::stage::Stage for Circles {
    const KIND: &'static str = "circles";
    type Params = Params;
    type Input<'a> = Input<'a>;
    /// The labelled circles, or why the view is rejected (the session goes on without it).
    type Output = std::result::Result<Vec<Circle>, String>;
    fn run(params: &Params, input: Input<'_>) -> crate::Result<Self::Output> {
        Ok(detect(input.image, input.target, params))
    }
}

pub const INFO: crate::stage::KindInfo = crate::stage::KindInfo {
    kind: "circles",
    summary: "circle grid detection, marker labelling and gravity centroids, over a session's board images",
    inputs: &[crate::stage::port("image", "Images")],
    outputs: &[crate::stage::port("views", "Views")],
    check: crate::stage::check::<Params>,
    schema: crate::stage::schema::<Params>,
    run: node,
};

fn node(
    ctx: &crate::flow::Ctx<'_>,
    params: &serde_json::Value,
    inputs: &crate::flow::Inputs<'_>,
) -> crate::Result<Vec<crate::flow::Value>> {
    let params: Params = crate::stage::params(params)?;
    let images = inputs.get("image", crate::flow::Value::as_images)?;
    Ok(vec![crate::flow::Value::Views(std::sync::Arc::new(
        detect_views(images, &ctx.session.meta.target, &params)?,
    ))])
}

/// Detects the board in every image of the set, in parallel, each image decoded and dropped.
/// A view whose grid cannot be identified is kept with its reason; fewer than
/// [`crate::session::MIN_POSES`] identified views is an error naming every reason.
pub fn detect_views(
    images: &crate::flow::Images,
    target: &Target,
    params: &Params,
) -> crate::Result<crate::flow::Views> {
    use rayon::prelude::*;
    type PerImage = (usize, std::result::Result<Vec<Circle>, String>, Vec<String>);
    let detected: Vec<PerImage> = images
        .paths
        .items
        .par_iter()
        .map(|(index, path)| {
            let img = images.read(*index, path)?;
            Ok((*index, detect(&img.image, target, params), img.warnings))
        })
        .collect::<crate::Result<_>>()?;
    let mut out = crate::flow::Views {
        views: Vec::new(),
        poses: Vec::new(),
        warnings: Vec::new(),
    };
    for (pose, circles, warnings) in detected {
        crate::flow::add_warnings(&mut out.warnings, warnings);
        let mut r = crate::calibrate::PoseResult {
            pose,
            rejected: None,
            pose_cam_world: None,
            own_pose_cam_world: None,
            reprojection_rms_px: None,
            circles: 0,
            stripe_points: 0,
            stripe_problem: None,
        };
        match circles {
            Ok(c) => {
                r.circles = c.len();
                out.views.push(view_obs(pose, &c, target));
            }
            Err(reason) => r.rejected = Some(reason),
        }
        out.poses.push(r);
    }
    if out.views.len() < crate::session::MIN_POSES {
        let reasons: Vec<String> = out
            .poses
            .iter()
            .filter_map(|p| p.rejected.as_ref().map(|r| format!("pose {}: {r}", p.pose)))
            .collect();
        return Err(crate::Error::Degenerate {
            stage: "circles",
            reason: format!(
                "the board was identified in {} of {} views; a calibration needs at least {} ({})",
                out.views.len(),
                out.poses.len(),
                crate::session::MIN_POSES,
                reasons.join("; ")
            ),
        });
    }
    Ok(out)
}

/// A view's observations: each circle's board position (mm), centroid and radius.
fn view_obs(pose: usize, circles: &[Circle], target: &Target) -> crate::extrinsics::ViewObs {
    crate::extrinsics::ViewObs {
        pose,
        world_mm: circles
            .iter()
            .map(|c| {
                Vector2::new(
                    f64::from(c.col) * target.pitch_mm,
                    f64::from(c.row) * target.pitch_mm,
                )
            })
            .collect(),
        pixel: circles.iter().map(|c| c.pixel).collect(),
        radius_mm: circles
            .iter()
            .map(|c| target.circle_diameter_mm(c.row, c.col) / 2.0)
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The components of `fg` by flood fill from each unseen pixel in raster order: the
    /// oracle of [`components`].
    fn components_by_flood_fill(fg: &[bool], w: usize, h: usize) -> Vec<Component> {
        let mut seen = vec![false; w * h];
        let mut out = Vec::new();
        for start in 0..w * h {
            if !fg[start] || seen[start] {
                continue;
            }
            seen[start] = true;
            let mut stack = vec![start];
            let mut c = Component::default();
            while let Some(p) = stack.pop() {
                let (u, v) = (p % w, p / w);
                let (u64_, v64) = (u as u64, v as u64);
                c.n += 1;
                c.su += u64_;
                c.sv += v64;
                c.suu += u64_ * u64_;
                c.suv += u64_ * v64;
                c.svv += v64 * v64;
                c.border |= u == 0 || v == 0 || u + 1 == w || v + 1 == h;
                for nv in v.saturating_sub(1)..(v + 2).min(h) {
                    for nu in u.saturating_sub(1)..(u + 2).min(w) {
                        let q = nv * w + nu;
                        if fg[q] && !seen[q] {
                            seen[q] = true;
                            stack.push(q);
                        }
                    }
                }
            }
            out.push(c);
        }
        out
    }

    #[test]
    fn run_labelling_finds_the_flood_fills_components() {
        // Random masks of several densities (isolated pixels, diagonal chains, U shapes whose
        // arms join rows later, everything touching) and sizes down to one row or column:
        // the same components, moments and order as a flood fill.
        let mut next = crate::solve::xorshift(11);
        // Rows of 200 at 1% and 99% hold runs of both kinds longer than the 16 the run
        // search passes over at once.
        for (w, h) in [
            (1, 1),
            (1, 9),
            (9, 1),
            (13, 7),
            (40, 31),
            (64, 64),
            (200, 5),
        ] {
            for density in [1u64, 5, 30, 50, 70, 95, 99] {
                let fg: Vec<bool> = (0..w * h).map(|_| next() % 100 < density).collect();
                let got = components(&fg, w, h);
                assert_eq!(
                    got,
                    components_by_flood_fill(&fg, w, h),
                    "{w} × {h}, {density}%"
                );
                assert_eq!(
                    got.iter().map(|c| c.n).sum::<usize>(),
                    fg.iter().filter(|f| **f).count()
                );
            }
        }
        // A spiral's arms meet only at its end: one component.
        let (w, h) = (9, 9);
        let mut fg = vec![false; w * h];
        for (u, v) in [
            (1, 1),
            (2, 1),
            (3, 1),
            (4, 1),
            (5, 1),
            (6, 1),
            (7, 1),
            (7, 2),
            (7, 3),
            (7, 4),
            (7, 5),
            (7, 6),
            (7, 7),
            (6, 7),
            (5, 7),
            (4, 7),
            (3, 7),
            (2, 7),
            (1, 7),
            (1, 6),
            (1, 5),
            (1, 4),
            (1, 3),
            (3, 3),
            (4, 3),
            (5, 3),
            (5, 4),
            (5, 5),
            (4, 5),
            (3, 5),
            (2, 4),
        ] {
            fg[v * w + u] = true;
        }
        let spiral = components(&fg, w, h);
        assert_eq!(spiral.len(), 1);
        assert_eq!(spiral, components_by_flood_fill(&fg, w, h));
    }

    #[test]
    fn contrast_moments_are_the_pixel_by_pixel_sums() {
        // The row-wise weights against the loop one pixel at a time as the detector made it,
        // to the bit: both polarities, a tilted background plane, ink below the floor of the
        // illumination, on windows of random ellipses in a noisy image.
        let mut next = crate::solve::xorshift(17);
        let mut unit = move || (next() >> 11) as f64 / (1u64 << 53) as f64;
        let (w, h) = (90, 80);
        let ink: Vec<f64> = (0..w * h).map(|_| (unit() * 300.0).round()).collect();
        for polarity in [Polarity::DarkOnLight, Polarity::LightOnDark] {
            for _ in 0..20 {
                let level = Level {
                    polarity,
                    max: 255.0,
                };
                let angle = std::f64::consts::PI * unit();
                let ellipse = Ellipse {
                    c: Vector2::new(40.0 + 5.0 * unit(), 38.0 + 5.0 * unit()),
                    e1: [angle.cos(), angle.sin()],
                    e2: [-angle.sin(), angle.cos()],
                    a: 4.0 + 10.0 * unit(),
                    b: 4.0 + 10.0 * unit(),
                };
                let plane = Vector3::new(100.0 + 200.0 * unit(), unit() - 0.5, 3.0 * unit() - 1.5);
                let (cols, rows) = (12..=70, 10..=66);
                let flags = ellipse.window_flags(cols.clone(), rows.clone(), 3.0, 6.0);
                let c = ellipse.c;
                let got = contrast_moments(
                    &ink,
                    w,
                    &flags,
                    (cols.clone(), rows.clone()),
                    c,
                    &plane,
                    level,
                );
                let illumination = |bg: f64| match polarity {
                    Polarity::DarkOnLight => level.max - bg,
                    Polarity::LightOnDark => bg,
                };
                let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
                let mut window = flags.iter();
                for v in rows.clone() {
                    for u in cols.clone() {
                        let p = Vector2::new(u as f64, v as f64);
                        if window.next() != Some(&WITHIN) {
                            continue;
                        }
                        let bg = plane.x + plane.y * (p.x - c.x) + plane.z * (p.y - c.y);
                        let wt = (ink[v * w + u] - bg) / illumination(bg).max(1e-3 * level.max);
                        sw += wt;
                        su += wt * (p.x - c.x);
                        sv += wt * (p.y - c.y);
                    }
                }
                let bits = |(a, b, c): (f64, f64, f64)| (a.to_bits(), b.to_bits(), c.to_bits());
                assert_eq!(bits(got), bits((sw, su, sv)));
            }
        }
    }

    #[test]
    fn window_flags_are_the_pixel_by_pixel_tests() {
        // The vectorised flags against each pixel's two tests as the detector made them, on
        // nalgebra's types: tilted, elongated and round ellipses, centres off the pixel grid.
        let mut next = crate::solve::xorshift(5);
        let mut unit = move || (next() >> 11) as f64 / (1u64 << 53) as f64;
        for _ in 0..40 {
            let angle = std::f64::consts::PI * unit();
            let (e1, e2) = (
                Vector2::new(angle.cos(), angle.sin()),
                Vector2::new(-angle.sin(), angle.cos()),
            );
            let (a, b) = (2.0 + 10.0 * unit(), 2.0 + 10.0 * unit());
            let c = Vector2::new(30.0 + unit(), 30.0 + unit());
            let (inner, outer) = (1.5 * unit(), 1.5 + 3.0 * unit());
            let inside = |p: Vector2<f64>, grow: f64| {
                let d = p - c;
                let x = d.dot(&e1) / (a + grow);
                let y = d.dot(&e2) / (b + grow);
                x * x + y * y <= 1.0
            };
            let ellipse = Ellipse {
                c,
                e1: [e1.x, e1.y],
                e2: [e2.x, e2.y],
                a,
                b,
            };
            let (cols, rows) = (10..=50, 12..=49);
            let flags = ellipse.window_flags(cols.clone(), rows.clone(), inner, outer);
            let mut got = flags.iter();
            let (mut ring, mut within) = (0, 0);
            for v in rows.clone() {
                for u in cols.clone() {
                    let p = Vector2::new(u as f64, v as f64);
                    let out = inside(p, outer);
                    let want = match (out, out && inside(p, inner)) {
                        (true, true) => WITHIN,
                        (true, false) => RING,
                        _ => 0,
                    };
                    ring += usize::from(want == RING);
                    within += usize::from(want == WITHIN);
                    assert_eq!(got.next(), Some(&want), "({u}, {v})");
                }
            }
            assert!(ring > 0 && within > 0, "the window holds both");
            assert_eq!(got.next(), None);
        }
    }

    #[test]
    fn integral_image_is_the_row_by_row_sums_to_the_bit() {
        // Four rows side by side against one row at a time, on fractional values (whose sums
        // round, so an addition in another order would show) and on heights that leave 0 to 3
        // rows over.
        fn by_rows(ink: &[f64], w: usize, h: usize) -> Vec<f64> {
            let stride = w + 1;
            let mut integral = vec![0.0f64; stride * (h + 1)];
            for v in 0..h {
                let mut row = 0.0;
                for u in 0..w {
                    row += ink[v * w + u];
                    integral[(v + 1) * stride + u + 1] = integral[v * stride + u + 1] + row;
                }
            }
            integral
        }
        let mut state = 11u64;
        for (w, h) in [
            (1, 1),
            (3, 4),
            (5, 5),
            (7, 6),
            (13, 7),
            (40, 33),
            (0, 9),
            (9, 0),
        ] {
            let ink: Vec<f64> = (0..w * h)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                    (state >> 11) as f64 / (1u64 << 53) as f64 * 255.0
                })
                .collect();
            let got = integral_image(&ink, w, h);
            let want = by_rows(&ink, w, h);
            assert_eq!(got.len(), want.len(), "{w} × {h}");
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert_eq!(a.to_bits(), b.to_bits(), "{w} × {h}, entry {i}");
            }
        }
    }

    #[test]
    fn foreground_matches_the_window_mean_at_every_pixel() {
        // The interior's zipped pass and the clipped sides against the window mean computed
        // pixel by pixel, on images narrower and wider than the window, to the bit.
        let mut state = 7u64;
        for (w, h, half) in [
            (9, 12, 8),
            (17, 17, 8),
            (18, 9, 8),
            (40, 33, 8),
            (61, 20, 3),
        ] {
            let ink: Vec<f64> = (0..w * h)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                    ((state >> 33) % 256) as f64
                })
                .collect();
            let integral = integral_image(&ink, w, h);
            let tau = 20.0;
            let fg = foreground(&ink, &integral, w, h, half, tau);
            // The baseline build, which runs where the CPU has no AVX2 (on one with it,
            // `foreground` ran the other): the same map.
            assert_eq!(
                foreground_body(&ink, &integral, w, h, half, tau),
                fg,
                "{w} × {h}"
            );
            for v in 0..h {
                for u in 0..w {
                    let (v0, v1) = (v.saturating_sub(half), (v + half + 1).min(h));
                    let (u0, u1) = (u.saturating_sub(half), (u + half + 1).min(w));
                    let s = integral[v1 * (w + 1) + u1]
                        - integral[v0 * (w + 1) + u1]
                        - integral[v1 * (w + 1) + u0]
                        + integral[v0 * (w + 1) + u0];
                    let mean = s / ((v1 - v0) * (u1 - u0)) as f64;
                    let mut direct = 0.0;
                    for vv in v0..v1 {
                        for uu in u0..u1 {
                            direct += ink[vv * w + uu];
                        }
                    }
                    assert_eq!(s, direct, "the integral image at ({u}, {v})");
                    assert_eq!(
                        fg[v * w + u],
                        ink[v * w + u] - mean > tau,
                        "{w} × {h}, half {half}, at ({u}, {v})"
                    );
                }
            }
        }
    }
    use crate::session::Markers;

    fn target() -> Target {
        Target {
            rows: 5,
            cols: 7,
            pitch_mm: 10.0,
            diameter_mm: 5.0,
            markers: Some(Markers {
                cells: vec![[0, 0], [0, 1], [1, 0]],
                diameter_mm: 7.0,
            }),
            polarity: Polarity::DarkOnLight,
        }
    }

    /// A board seen fronto-parallel at 4 px/mm, rotated by `turn` quarter turns about the image
    /// centre, with clutter; each pixel's coverage by 4 × 4 samples. `drop_markers` prints
    /// the markers at the ordinary size. Returns the image and the true centre of each cell.
    fn render(
        t: &Target,
        turn: u32,
        drop_markers: bool,
    ) -> (Gray, HashMap<(u32, u32), Vector2<f64>>) {
        let (w, h) = (400usize, 400usize);
        let scale = 4.0;
        let centre = Vector2::new(200.0, 200.0);
        let rot = |p: Vector2<f64>| {
            let mut q = p;
            for _ in 0..turn {
                q = Vector2::new(-q.y, q.x);
            }
            q
        };
        let mut cells = HashMap::new();
        let mut discs = Vec::new();
        for r in 0..t.rows {
            for c in 0..t.cols {
                let board = Vector2::new(
                    (f64::from(c) - f64::from(t.cols - 1) / 2.0) * t.pitch_mm,
                    (f64::from(r) - f64::from(t.rows - 1) / 2.0) * t.pitch_mm,
                );
                let p = centre + rot(board * scale);
                let d = if drop_markers {
                    t.diameter_mm
                } else {
                    t.circle_diameter_mm(r, c)
                };
                cells.insert((r, c), p);
                discs.push((p, d * scale / 2.0));
            }
        }
        // Clutter: a dark bar and a few specks outside the grid.
        let img = Gray::from_fn(w, h, 255.0, |u, v| {
            let mut cover = 0.0;
            for sy in 0..4 {
                for sx in 0..4 {
                    let q = Vector2::new(
                        u as f64 - 0.375 + sx as f64 * 0.25,
                        v as f64 - 0.375 + sy as f64 * 0.25,
                    );
                    if discs.iter().any(|(p, rad)| (q - p).norm() <= *rad) {
                        cover += 1.0 / 16.0;
                    }
                }
            }
            let clutter = (u < 20 && v > 50 && v < 350) || ((u / 9 + v / 13) % 17 == 0 && v < 20);
            if clutter {
                30.0
            } else {
                (230.0 - 190.0 * cover) as f32
            }
        });
        (img, cells)
    }

    #[test]
    fn labels_follow_the_markers_under_every_rotation() {
        let t = target();
        for turn in 0..4 {
            let (img, truth) = render(&t, turn, false);
            let found = detect(&img, &t, &Params::default()).expect("detected");
            assert_eq!(found.len(), 35, "turn {turn}");
            for c in &found {
                let p = truth[&(c.row, c.col)];
                // Fronto-parallel, no blur: the gravity centroid of a 4×4-sampled disc is
                // within a few hundredths of a pixel of its centre.
                assert!(
                    (c.pixel - p).norm() < 0.05,
                    "turn {turn} cell ({}, {}) at {:?} vs {p:?}",
                    c.row,
                    c.col,
                    c.pixel
                );
            }
        }
    }

    #[test]
    fn a_view_without_visible_markers_is_rejected_with_the_reason() {
        let t = target();
        let (img, _) = render(&t, 1, true);
        let e = detect(&img, &t, &Params::default()).expect_err("no markers");
        assert!(e.contains("orientation cannot be fixed"), "{e}");
        let blank = Gray::from_fn(200, 200, 255.0, |_, _| 200.0);
        let e = detect(&blank, &t, &Params::default()).expect_err("nothing");
        assert!(e.contains("circle-like blobs"), "{e}");
    }
}
