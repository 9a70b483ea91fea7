//! The grid's symmetry on a board without markers: which labelling of each view agrees with
//! the robot.
//!
//! Without markers the circles are labelled up to the rotations S_k of the board that map the
//! grid onto itself: about its centre, in its plane, by 180° (and by 90° steps where
//! rows = cols). Relabelling a view by S (world → world) moves each circle's world point p to
//! S·p, and the view's own pose T_C←W to T_C←W·S⁻¹. One labelling for all views is as good as
//! another (Z absorbs it); each view's labelling relative to the others is what the robot
//! tells: with A_i = T_B←H and B_i = T_C←W, Z = A_i·X·B_i for every view, so the motions
//! A_j⁻¹·A_i and B_j·B_i⁻¹ are conjugate and have the same rotation angle and the same
//! translation along their axis (pitch), whatever X is.
//!
//! 1. **Invariants.** For each view taken as the reference, every other view's labelling is
//!    the one whose motion from the reference has the robot's angle and pitch; the reference
//!    whose choices fit best (the smallest median misfit) is used.
//! 2. **Chain.** X and Z from those labels (`solve`), then each view's labelling again: the
//!    one that puts its board nearest where the robot says (centre displacement plus the
//!    rotation at the lever, mm). A view whose two best labellings fit within a factor
//!    [`AMBIGUOUS_RATIO`] is ambiguous: named, and left out by the caller.
//! 3. **One frame every night.** Of the grid's turns of the whole session, the one whose
//!    world x axis points nearest the robot base's +x is taken, so that a board that stays in
//!    the cell gets the same Z night after night (and drift sees no 180° steps), whichever
//!    view the invariants started from.

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use robocal_core::geometry::Iso3;
use robocal_core::session::Target;

/// Two labellings fit alike when the second's misfit is within this factor of the best's.
pub const AMBIGUOUS_RATIO: f64 = 3.0;

/// The rotations of the board that map its grid onto itself (the identity first), as
/// world → world transforms about the grid's centre.
pub fn symmetries(target: &Target) -> Vec<Iso3> {
    let centre = Vector3::new(
        f64::from(target.cols - 1) * target.pitch_mm / 2.0,
        f64::from(target.rows - 1) * target.pitch_mm / 2.0,
        0.0,
    );
    let turns: &[u32] = if target.rows == target.cols {
        &[0, 1, 2, 3]
    } else {
        &[0, 2]
    };
    turns
        .iter()
        .map(|&k| {
            let r = UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                f64::from(k) * std::f64::consts::FRAC_PI_2,
            );
            Translation3::from(centre)
                * Iso3::from_parts(Translation3::identity(), r)
                * Translation3::from(-centre)
        })
        .collect()
}

/// Rotation angle (rad) and pitch (mm along the axis; the translation's length where there
/// is almost no rotation) of a motion.
fn screw(m: &Iso3) -> (f64, f64) {
    let angle = m.rotation.angle();
    let t = m.translation.vector;
    match m.rotation.axis() {
        Some(a) if angle > 1e-2 => (angle, a.dot(&t).abs()),
        _ => (angle, t.norm()),
    }
}

/// How far the motions' invariants disagree, mm (the angle at `lever_mm`).
fn invariant_misfit(robot_motion: &Iso3, cam_motion: &Iso3, lever_mm: f64) -> f64 {
    let (a1, p1) = screw(robot_motion);
    let (a2, p2) = screw(cam_motion);
    (a1 - a2).abs() * lever_mm + (p1 - p2).abs()
}

/// Each view's labelling, from the motion invariants (step 1).
fn from_invariants(robot: &[Iso3], cam: &[Iso3], syms: &[Iso3], lever_mm: f64) -> Vec<usize> {
    let n = robot.len();
    let mut best: Option<(f64, Vec<usize>)> = None;
    for r in 0..n {
        let mut choice = vec![0; n];
        let mut misfits = Vec::with_capacity(n);
        for j in (0..n).filter(|&j| j != r) {
            let ma = robot[j].inverse() * robot[r];
            let (k, m) = syms
                .iter()
                .enumerate()
                .map(|(k, s)| {
                    let mb = cam[j] * s.inverse() * cam[r].inverse();
                    (k, invariant_misfit(&ma, &mb, lever_mm))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap_or((0, f64::INFINITY));
            choice[j] = k;
            misfits.push(m);
        }
        misfits.sort_by(f64::total_cmp);
        let median = misfits.get(misfits.len() / 2).copied().unwrap_or(0.0);
        if best.as_ref().is_none_or(|(b, _)| median < *b) {
            best = Some((median, choice));
        }
    }
    best.map(|(_, c)| c).unwrap_or_default()
}

/// The labelling of each view (an index into `syms`), and for each view whose two best
/// labellings fit the robot alike, their misfits (mm). `solve` gives X, Z from robot and
/// camera poses; `centre_w` is the board's centre, where the chain's misfit is measured.
pub fn resolve(
    robot: &[Iso3],
    cam: &[Iso3],
    syms: &[Iso3],
    centre_w: Point3<f64>,
    solve: impl Fn(&[Iso3], &[Iso3]) -> Option<(Iso3, Iso3)>,
) -> (Vec<usize>, Vec<Option<(f64, f64)>>) {
    let n = robot.len();
    let mut depths: Vec<f64> = cam.iter().map(|b| (b * centre_w).coords.norm()).collect();
    depths.sort_by(f64::total_cmp);
    let lever_mm = depths.get(n / 2).copied().unwrap_or(1.0).max(1.0);
    if syms.len() < 2 || n < 2 {
        return (vec![0; n], vec![None; n]);
    }
    let first = from_invariants(robot, cam, syms, lever_mm);
    let relabelled = |choice: &[usize]| -> Vec<Iso3> {
        cam.iter()
            .zip(choice)
            .map(|(b, &k)| b * syms[k].inverse())
            .collect()
    };
    let Some((x, z)) = solve(robot, &relabelled(&first)) else {
        return (first, vec![None; n]);
    };
    let mut choice = vec![0; n];
    let mut ambiguous = vec![None; n];
    // Step 3: the session's turn whose world x axis lies nearest the base's +x.
    let global = (0..syms.len())
        .max_by(|&a, &b| {
            let along_x = |k: usize| ((z * syms[k].inverse()).rotation * Vector3::x()).x;
            along_x(a).total_cmp(&along_x(b))
        })
        .unwrap_or(0);
    let compose = |k: usize| {
        let g = syms[global] * syms[k];
        (0..syms.len())
            .min_by(|&a, &b| {
                let d = |i: usize| {
                    let (r, t) = robocal_core::geometry::pose_difference(&syms[i], &g);
                    r + t
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap_or(k)
    };
    for j in 0..n {
        let chain = x.inverse() * robot[j].inverse() * z;
        let mut fits: Vec<(usize, f64)> = syms
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let b = cam[j] * s.inverse();
                let mm = (chain * centre_w - b * centre_w).norm();
                let rad = (chain.rotation * b.rotation.inverse()).angle();
                (k, mm + rad * lever_mm)
            })
            .collect();
        fits.sort_by(|a, b| a.1.total_cmp(&b.1));
        if let [(k, best), (_, second), ..] = fits.as_slice() {
            choice[j] = compose(*k);
            if *second < AMBIGUOUS_RATIO * best {
                ambiguous[j] = Some((*best, *second));
            }
        }
    }
    (choice, ambiguous)
}

#[cfg(test)]
mod tests {
    use super::*;
    use robocal_core::session::Polarity;

    fn target(rows: u32, cols: u32) -> Target {
        Target {
            rows,
            cols,
            pitch_mm: 10.0,
            diameter_mm: 5.0,
            markers: None,
            polarity: Polarity::DarkOnLight,
        }
    }

    /// The symmetries map every circle onto a circle of the grid.
    #[test]
    fn symmetries_map_the_grid_onto_itself() {
        for (rows, cols, n) in [(5, 7, 2), (6, 6, 4)] {
            let t = target(rows, cols);
            let syms = symmetries(&t);
            assert_eq!(syms.len(), n);
            for s in &syms {
                for r in 0..rows {
                    for c in 0..cols {
                        let p = s * Point3::new(f64::from(c) * 10.0, f64::from(r) * 10.0, 0.0);
                        let (cc, rr) = (p.x / 10.0, p.y / 10.0);
                        assert!(
                            (cc - cc.round()).abs() < 1e-12 && (rr - rr.round()).abs() < 1e-12,
                            "{p:?}"
                        );
                        assert!(cc.round() >= 0.0 && cc.round() < f64::from(cols));
                        assert!(rr.round() >= 0.0 && rr.round() < f64::from(rows));
                        assert!(p.z.abs() < 1e-12);
                    }
                }
            }
        }
    }

    fn pose(rv: [f64; 3], t: [f64; 3]) -> Iso3 {
        Iso3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(rv[0], rv[1], rv[2])),
        )
    }

    /// X, Z, `n` robot poses T_B←H turning about three axes, and each view's exact T_C←W.
    fn exact_cell(n: u32) -> (Iso3, Iso3, Vec<Iso3>, Vec<Iso3>) {
        let x = pose([0.1, -0.2, 1.5], [10.0, -20.0, 80.0]);
        let z = pose([3.0, 0.1, 0.0], [700.0, 50.0, 0.0]);
        let robot: Vec<Iso3> = (0..n)
            .map(|i| {
                let f = f64::from(i);
                pose(
                    [3.1 + 0.1 * f.sin(), 0.2 * f.cos(), 0.3 * (0.7 * f).sin()],
                    [600.0 + 20.0 * f, 40.0 * f.sin(), 300.0 + 10.0 * f.cos()],
                )
            })
            .collect();
        let cam = robot
            .iter()
            .map(|a| x.inverse() * a.inverse() * z)
            .collect();
        (x, z, robot, cam)
    }

    /// Exact poses of a square board, each view's labels turned by a random quarter: every
    /// turn is found, relative to the first view's (to which the global choice is tied).
    #[test]
    fn each_views_turn_is_found_from_the_robot() {
        let t = target(6, 6);
        let syms = symmetries(&t);
        let (_, z, robot, truth) = exact_cell(8);
        let turns = [0, 3, 1, 2, 2, 0, 1, 3];
        // The detector's labels: view i's world turned by turns[i], B_i' = B_i·S⁻¹.
        let seen: Vec<Iso3> = truth
            .iter()
            .zip(turns)
            .map(|(b, k)| b * syms[k].inverse())
            .collect();
        let solve = |r: &[Iso3], c: &[Iso3]| {
            super::super::linear(r, c, &super::super::Params::default()).ok()
        };
        let centre = Point3::new(25.0, 25.0, 0.0);
        let (choice, ambiguous) = resolve(&robot, &seen, &syms, centre, solve);
        assert!(ambiguous.iter().all(Option::is_none), "{ambiguous:?}");
        // Undoing the found relabelling leaves every view at one common turn of the truth.
        let common: Vec<usize> = (0..8)
            .map(|i| {
                let b = seen[i] * syms[choice[i]].inverse();
                (0..4)
                    .find(|&k| {
                        let d = robocal_core::geometry::pose_difference(
                            &b,
                            &(truth[i] * syms[k].inverse()),
                        );
                        d.0 < 1e-9 && d.1 < 1e-6
                    })
                    .expect("a turn of the truth")
            })
            .collect();
        assert!(common.iter().all(|&k| k == common[0]), "{common:?}");
        // The session's frame: of the four turns, the one whose world x axis is nearest the
        // base's +x (Z's rotation here, 3 rad about x, keeps world x along base x).
        let z_found = z * syms[common[0]].inverse();
        let best = (0..4)
            .map(|k| ((z * syms[k].inverse()).rotation * Vector3::x()).x)
            .fold(f64::MIN, f64::max);
        assert!(
            ((z_found.rotation * Vector3::x()).x - best).abs() < 1e-9,
            "turn {} chosen",
            common[0]
        );
    }

    /// A view whose robot pose puts its board a quarter turn from what it sees (halfway
    /// between the two labellings of a 6 × 8 grid) is named ambiguous; the others resolve.
    #[test]
    fn a_view_halfway_between_two_labellings_is_named() {
        let t = target(6, 8);
        let syms = symmetries(&t);
        let centre = Point3::new(35.0, 25.0, 0.0);
        let (x, z, mut robot, seen) = exact_cell(7);
        // The quarter turn about the board's centre; view 4's robot sees the board turned so.
        let c = centre.coords;
        let quarter = Translation3::from(c)
            * Iso3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
            )
            * Translation3::from(-c);
        robot[4] = z * quarter * seen[4].inverse() * x.inverse();
        let solve = |r: &[Iso3], c: &[Iso3]| {
            super::super::linear(r, c, &super::super::Params::default()).ok()
        };
        let (choice, ambiguous) = resolve(&robot, &seen, &syms, centre, solve);
        assert!(ambiguous[4].is_some(), "{ambiguous:?}");
        assert_eq!(
            ambiguous.iter().filter(|a| a.is_some()).count(),
            1,
            "{ambiguous:?}"
        );
        let k0 = choice[0];
        assert!(
            choice.iter().enumerate().all(|(i, &k)| i == 4 || k == k0),
            "{choice:?}"
        );
    }
}
