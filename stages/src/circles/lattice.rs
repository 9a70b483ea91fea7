//! The grid: a lattice grown from a seed blob by its neighbours' steps, and its labels from the markers.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Vector2};

use robocal_core::session::Target;
use robocal_core::solve::homography::{apply, homography};

use super::{Blob, Params};

/// Lattice coordinates (i, j) → blob index.
pub(super) type Lattice = BTreeMap<(i32, i32), usize>;

pub(super) fn find_lattice(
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
    let mut best: Option<Lattice> = None;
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
        let (imin, imax, jmin, jmax) = extent(&lattice);
        let (ni, nj) = ((imax - imin + 1) as u32, (jmax - jmin + 1) as u32);
        let fits = (ni, nj) == (target.cols, target.rows) || (ni, nj) == (target.rows, target.cols);
        if fits && lattice.len() == n_grid {
            return Ok(lattice);
        }
        // A lattice with the grid's extent but holes (circles hidden by something in front of
        // the board, or lost to glare): the largest such is kept in case no seed finds all.
        if fits && lattice.len() <= n_grid && best.as_ref().is_none_or(|b| lattice.len() > b.len())
        {
            best = Some(lattice.clone());
        }
        best_partial = best_partial.max(lattice.len().min(n_grid));
    }
    if let Some(lattice) = best.filter(|l| 2 * l.len() >= n_grid) {
        return Ok(lattice);
    }
    Err(format!(
        "no {} × {} grid found: the largest lattice had {} of {} circles (occluded, out of view or cluttered)",
        target.rows, target.cols, best_partial, n_grid
    ))
}

pub(super) fn extent(l: &Lattice) -> (i32, i32, i32, i32) {
    let imin = l.keys().map(|k| k.0).min().unwrap_or(0);
    let imax = l.keys().map(|k| k.0).max().unwrap_or(0);
    let jmin = l.keys().map(|k| k.1).min().unwrap_or(0);
    let jmax = l.keys().map(|k| k.1).max().unwrap_or(0);
    (imin, imax, jmin, jmax)
}

pub(super) fn grow(
    blobs: &[Blob],
    seed: usize,
    a: Vector2<f64>,
    b: Vector2<f64>,
    nearest: &dyn Fn(Vector2<f64>, usize) -> Vec<(f64, usize)>,
    n_grid: usize,
) -> Lattice {
    let mut lattice: Lattice = BTreeMap::new();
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
pub(super) type Rotation = fn(i32, i32, i32, i32) -> (i32, i32);

/// Assigns (row, col) to every lattice cell from the markers.
pub(super) fn label(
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
    let Some(markers) = &target.markers else {
        return without_markers(blobs, &cells, (ni, nj), &rotations, target);
    };
    let ratio = markers.diameter_mm / target.diameter_mm;
    let is_marker: Vec<bool> = score.iter().map(|s| s / median > ratio).collect();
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

/// Labels without markers: known up to the grid's rotational symmetry, from the lattice's
/// extent, so every outer row and column of the grid must show (circles hidden inside it are
/// only not measured); of the rotations that fit its shape, the one that puts circle (0, 0)
/// nearest the image's top-left corner (smallest u + v) is taken. A robot session resolves the
/// rest per view from the robot (`handeye`); a bench session needs nothing more.
fn without_markers(
    blobs: &[Blob],
    cells: &[((i32, i32), usize)],
    (ni, nj): (i32, i32),
    rotations: &[(&str, Rotation, bool); 4],
    target: &Target,
) -> std::result::Result<Vec<(u32, u32, usize)>, String> {
    let (cols, rows) = (target.cols as i32, target.rows as i32);
    let mut best: Option<(f64, Rotation)> = None;
    for (_, f, swaps) in rotations {
        let dims = if *swaps { (nj, ni) } else { (ni, nj) };
        if dims != (cols, rows) {
            continue;
        }
        let origin = cells
            .iter()
            .find(|((i, j), _)| f(*i, *j, ni, nj) == (0, 0))
            .map(|(_, b)| blobs[*b].centroid.x + blobs[*b].centroid.y);
        if let Some(o) = origin
            && best.is_none_or(|(b, _)| o < b)
        {
            best = Some((o, *f));
        }
    }
    let Some((_, f)) = best else {
        return Err(format!(
            "without markers the grid's extent labels it, and the grid found is {ni} × {nj} cells, not the {} × {} of session.yaml",
            target.cols, target.rows
        ));
    };
    Ok(cells
        .iter()
        .map(|((i, j), b)| {
            let (c, r) = f(*i, *j, ni, nj);
            (r as u32, c as u32, *b)
        })
        .collect())
}

/// |det ∂H/∂p| at p: image area of a unit lattice cell there.
pub(super) fn local_area(h: &Matrix3<f64>, p: Vector2<f64>) -> f64 {
    let e = 1e-3;
    let o = apply(h, p);
    let du = (apply(h, p + Vector2::new(e, 0.0)) - o) / e;
    let dv = (apply(h, p + Vector2::new(0.0, e)) - o) / e;
    (du.x * dv.y - du.y * dv.x).abs()
}
