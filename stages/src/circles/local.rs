//! A circle's centre against its neighbours': the grid's image is smooth (perspective and lens
//! distortion bend it over many pitches, not from one circle to the next), so each centre is
//! predicted by a quadratic in the grid coordinates fitted to the centres around it. A circle
//! that something stands in front of (an occluder, a fixture's edge, a glint across it) has
//! lost part of its ink, or gained some, and its centroid moves off the prediction by a
//! fraction of its radius — tens of times the centres' noise. It labels the grid but is not
//! measured.
//!
//! The residuals are judged against the view's own: each is divided by `1 + h`, `h` its
//! prediction's leverage — the noise grows as `√(1 + h)` where the prediction extrapolates (at
//! the grid's edge and corners, past a hole), but the quadratic's own error grows faster, about
//! as `1 + h` (measured: 0.03, 0.09 and 0.17 px at interior, edge and corner circles of a clean
//! 1280 × 1024 view) — and a circle is inconsistent beyond `sigmas` times their robust sigma
//! (a Rayleigh median), and beyond `floor_px`, a shift too small to matter.

use std::collections::HashMap;

use nalgebra::{Matrix6, Vector2, Vector6};

/// Neighbours a quadratic needs, with some to spare.
const MIN_NEIGHBOURS: usize = 10;

/// For each circle `(row, col, pixel)`, whether its centre disagrees with its neighbours'.
pub(super) fn inconsistent(
    circles: &[(u32, u32, Vector2<f64>)],
    sigmas: f64,
    floor_px: f64,
) -> Vec<bool> {
    let at: HashMap<(i64, i64), usize> = circles
        .iter()
        .enumerate()
        .map(|(k, &(r, c, _))| ((i64::from(r), i64::from(c)), k))
        .collect();
    let mut out = vec![false; circles.len()];
    // Until the verdicts settle: each round predicts every circle from the neighbours the last
    // found consistent, so that an occluded neighbour neither hides a circle's own shift nor
    // makes a clean circle look shifted.
    for _ in 0..4 {
        let z: Vec<Option<f64>> = (0..circles.len())
            .map(|k| residual(circles, &at, k, &out))
            .collect();
        let mut zs: Vec<f64> = z
            .iter()
            .zip(&out)
            .filter(|(_, o)| !**o)
            .filter_map(|(z, _)| *z)
            .collect();
        if zs.len() < MIN_NEIGHBOURS {
            return vec![false; circles.len()];
        }
        robocal_core::solve::sort_total(&mut zs);
        // The median of a 2-D Gaussian's length is √(2 ln 2)·σ.
        let sigma = zs[zs.len() / 2] / (2.0 * std::f64::consts::LN_2).sqrt();
        let limit = (sigmas * sigma).max(floor_px);
        let next: Vec<bool> = z.iter().map(|z| z.is_some_and(|z| z > limit)).collect();
        if next == out {
            break;
        }
        out = next;
    }
    out
}

/// Circle `k`'s distance from the quadratic of its neighbours (those not `excluded`), over
/// `1 + h`; `None` with too few neighbours. The quadratic is fitted robustly: neighbours
/// beyond five times the median of the neighbours' own residuals are dropped and it is
/// refitted, twice.
fn residual(
    circles: &[(u32, u32, Vector2<f64>)],
    at: &HashMap<(i64, i64), usize>,
    k: usize,
    excluded: &[bool],
) -> Option<f64> {
    let (r0, c0) = (i64::from(circles[k].0), i64::from(circles[k].1));
    let design = |dr: i64, dc: i64| {
        let (x, y) = (dr as f64, dc as f64);
        Vector6::new(1.0, x, y, x * x, x * y, y * y)
    };
    for reach in [2i64, 3] {
        let mut near: Vec<(Vector6<f64>, Vector2<f64>)> = Vec::new();
        for dr in -reach..=reach {
            for dc in -reach..=reach {
                match at.get(&(r0 + dr, c0 + dc)) {
                    Some(&j) if j != k && !excluded[j] => {
                        near.push((design(dr, dc), circles[j].2));
                    }
                    _ => {}
                }
            }
        }
        let mut keep = vec![true; near.len()];
        let mut fit = None;
        for round in 0..3 {
            if keep.iter().filter(|k| **k).count() < MIN_NEIGHBOURS {
                fit = None;
                break;
            }
            let mut ata = Matrix6::zeros();
            let mut atu = Vector6::zeros();
            let mut atv = Vector6::zeros();
            for ((row, p), _) in near.iter().zip(&keep).filter(|(_, k)| **k) {
                ata += row * row.transpose();
                atu += row * p.x;
                atv += row * p.y;
            }
            let Some(inv) = ata.try_inverse() else {
                fit = None;
                break;
            };
            let (cu, cv) = (inv * atu, inv * atv);
            fit = Some((inv, cu, cv));
            if round == 2 {
                break;
            }
            let res: Vec<f64> = near
                .iter()
                .map(|(row, p)| (p - Vector2::new(row.dot(&cu), row.dot(&cv))).norm())
                .collect();
            let mut kept: Vec<f64> = res
                .iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(r, _)| *r)
                .collect();
            robocal_core::solve::sort_total(&mut kept);
            let limit = 5.0 * kept[kept.len() / 2];
            keep = res.iter().map(|r| *r <= limit.max(1e-9)).collect();
        }
        let Some((inv, cu, cv)) = fit else {
            continue;
        };
        let predicted = Vector2::new(cu[0], cv[0]);
        return Some((circles[k].2 - predicted).norm() / (1.0 + inv[(0, 0)]));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Vector3};
    use robocal_core::camera::{Camera, Distortion, Intrinsics};
    use robocal_core::geometry::iso_from_rotvec;

    /// A 9 × 7 grid of 5 mm pitch, 110 mm from a camera of fu ≈ 1300 px with k1 = −0.12,
    /// tilted 30°, plus `noise(row, col)`.
    fn grid(noise: impl Fn(u32, u32) -> Vector2<f64>) -> Vec<(u32, u32, Vector2<f64>)> {
        let camera = Camera {
            intrinsics: Intrinsics {
                fu: 1271.65,
                fv: 1322.52,
                u0: 346.14,
                v0: 262.60,
            },
            distortion: Distortion {
                k1: -0.12,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
            },
        };
        let rot = iso_from_rotvec(Vector3::new(0.45, 0.25, 0.1), Vector3::zeros()).rotation;
        let centre = Vector3::new(20.0, 15.0, 0.0);
        let pose = nalgebra::Isometry3::from_parts(
            (Vector3::new(0.0, 0.0, 110.0) - rot * centre).into(),
            rot,
        );
        let mut v = Vec::new();
        for r in 0..7 {
            for c in 0..9 {
                let w = Point3::new(f64::from(c) * 5.0, f64::from(r) * 5.0, 0.0);
                let p = camera.project(&(pose * w)).expect("in front");
                v.push((r, c, p + noise(r, c)));
            }
        }
        v
    }

    /// Pseudo-noise of 0.03 px in each axis.
    fn noise(r: u32, c: u32) -> Vector2<f64> {
        let s = f64::from(r * 31 + c * 17);
        Vector2::new((s * 1.3).sin(), (s * 2.1).cos()) * 0.03
    }

    #[test]
    fn clean_centres_are_all_consistent() {
        let exact = inconsistent(&grid(|_, _| Vector2::zeros()), 6.0, 0.05);
        assert!(exact.iter().all(|f| !f), "{exact:?}");
        let noisy = inconsistent(&grid(noise), 6.0, 0.05);
        assert!(noisy.iter().all(|f| !f), "{noisy:?}");
    }

    #[test]
    fn a_centre_moved_by_part_of_its_radius_is_found_next_to_another() {
        // Two neighbours cut by an occluder: 0.6 px and 1.5 px off (a circle of radius 15 px
        // that lost a sliver of its ink), among centres with 0.03 px of noise.
        let mut g = grid(noise);
        let idx = |r: u32, c: u32| (r * 9 + c) as usize;
        g[idx(3, 4)].2.x += 0.6;
        g[idx(3, 5)].2 += Vector2::new(1.0, -1.1);
        // And one on the grid's edge.
        g[idx(0, 6)].2.y += 0.8;
        let f = inconsistent(&g, 6.0, 0.05);
        let flagged: Vec<usize> = (0..f.len()).filter(|&k| f[k]).collect();
        assert_eq!(flagged, vec![idx(0, 6), idx(3, 4), idx(3, 5)]);
    }
}
