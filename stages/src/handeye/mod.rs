//! Stage `handeye`: X = T_H←C and Z = T_B←W from `Z = T_i·X·A_i`.
//!
//! Linear solution as in the paper (eq. 19–23): the rotations satisfy
//! `R_Ti·R_X·R_Ai = R_Z`, i.e. `(R_Aiᵀ ⊗ R_Ti)·vec(R_X) − vec(R_Z) = 0` (column-major vec);
//! the 18-vector `[vec R_X; vec R_Z]` is the null vector of the stacked system (SVD), each
//! half scaled to det = +1 and replaced by its nearest rotation. The translations then solve
//! `R_Ti·t_X − t_Z = −R_Ti·R_X·t_Ai − t_Ti` by least squares.
//!
//! Then X and Z are refined by minimising the reprojection of the board points through
//! `A_i = X⁻¹·T_i⁻¹·Z` with the camera fixed (the joint problem,
//! [`robocal_core::solve::joint`], with the camera held).
//!
//! Degenerate motion is refused with the reason: fewer than 3 poses, too little rotation
//! between them, or all relative rotation axes parallel (the translation of X along that axis
//! is then undetermined).
//!
//! A pose whose robot pose disagrees with its view — a board image of another pose, a robot
//! pose written wrong — is left out with its reason ([`agreeing`]): the linear X and Z of the
//! agreeing poses put its board further from where its image sees it than `max_view_ratio`
//! (10) times theirs. When no strict majority agrees, the robot and the images disagree as a
//! whole and the stage fails naming each.

use nalgebra::{DMatrix, DVector, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use robocal_core::camera::Camera;
use robocal_core::geometry::{Iso3, nearest_rotation};
use robocal_core::observation::ViewObs;
use robocal_core::session::{MIN_POSES, Target};
use robocal_core::solve::homography::null_vector;
use robocal_core::solve::joint::{self, Observations, Start};

use crate::stage::{Ctx, Stage};
use crate::vocab::views::reasons;

pub mod symmetry;
use crate::vocab::{
    CameraEstimate, Dropped, HandEye as Output, Poses, RobotPoses, Views, relabel_view,
};
use crate::{Error, Result};

/// Parameters of `handeye`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "HandEyeParams")]
pub struct Params {
    /// Smallest largest relative rotation between poses, degrees.
    pub min_rotation_deg: f64,
    /// Smallest angle between relative rotation axes, degrees.
    pub min_axis_spread_deg: f64,
    /// Largest accepted ratio of the reprojection RMS through the robot (X, Z refined on the
    /// images) to the camera-alone RMS. Above it the robot's poses are far less accurate than
    /// the images: X and Z are then fitted in pose space, and the one-stage joint model,
    /// which trusts the robot, is not used.
    pub max_rms_ratio: f64,
    /// A pose whose robot pose disagrees with its view, given X and Z from the agreeing poses,
    /// by more than this many times their median (the board's displacement at its corner, mm)
    /// is left out.
    pub max_view_ratio: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            min_rotation_deg: 5.0,
            min_axis_spread_deg: 5.0,
            max_rms_ratio: 3.0,
            max_view_ratio: 10.0,
        }
    }
}

fn degenerate(reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage: HandEye::KIND,
        reason: reason.into(),
    }
}

/// Refuses motion that cannot determine X and Z.
pub fn check_motion(robot: &[Iso3], params: &Params) -> Result<()> {
    if robot.len() < MIN_POSES {
        return Err(degenerate(format!(
            "{} usable poses; AX = ZB needs at least {MIN_POSES}",
            robot.len()
        )));
    }
    let mut axes = Vec::new();
    let mut max_angle: f64 = 0.0;
    for i in 0..robot.len() {
        for j in i + 1..robot.len() {
            let rel = robot[i].rotation.inverse() * robot[j].rotation;
            let angle = rel.angle();
            max_angle = max_angle.max(angle);
            if angle > params.min_rotation_deg.to_radians() * 0.5
                && let Some(axis) = rel.axis()
            {
                axes.push(robot[i].rotation * axis.into_inner());
            }
        }
    }
    if max_angle < params.min_rotation_deg.to_radians() {
        return Err(degenerate(format!(
            "too little rotation: the largest rotation between two poses is {:.2}° (at least {}° needed)",
            max_angle.to_degrees(),
            params.min_rotation_deg
        )));
    }
    let Some(&a0) = axes.first() else {
        return Err(degenerate(
            "too little rotation: no two poses differ by a measurable rotation",
        ));
    };
    let spread = axes
        .iter()
        .map(|a| a.cross(&a0).norm().min(1.0).asin())
        .fold(0.0f64, f64::max);
    if spread < params.min_axis_spread_deg.to_radians() {
        return Err(degenerate(format!(
            "all rotation axes are parallel (within {:.2}°): the robot must rotate about at least two different axes",
            spread.to_degrees()
        )));
    }
    Ok(())
}

/// The linear (Kronecker) solution of `Z = T_i·X·A_i`. Returns (X, Z).
pub fn linear(robot: &[Iso3], cam: &[Iso3], params: &Params) -> Result<(Iso3, Iso3)> {
    check_motion(robot, params)?;
    let n = robot.len();
    let mut a = DMatrix::zeros(9 * n, 18);
    for i in 0..n {
        let rt = robot[i].rotation.to_rotation_matrix().into_inner();
        let ra = cam[i].rotation.to_rotation_matrix().into_inner();
        let k = ra.transpose().kronecker(&rt);
        for r in 0..9 {
            for c in 0..9 {
                a[(9 * i + r, c)] = k[(r, c)];
            }
            a[(9 * i + r, 9 + r)] = -1.0;
        }
    }
    let (v, ratio) = null_vector(&a);
    if !(ratio < 0.5) {
        return Err(degenerate(
            "the rotations do not determine X and Z (the null space is not one-dimensional): the robot's motions are degenerate, or its rotations and the camera's disagree, as when images and poses are mismatched",
        ));
    }
    let rx = Matrix3::from_column_slice(&v.as_slice()[..9]);
    let rz = Matrix3::from_column_slice(&v.as_slice()[9..]);
    let scale = |m: &Matrix3<f64>| {
        let d = m.determinant();
        d.signum() / d.abs().cbrt()
    };
    let s = scale(&rx);
    let rx = nearest_rotation(&(rx * s));
    let rz = nearest_rotation(&(rz * s));
    let qx = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rx));
    let qz = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rz));
    // Translations: R_Ti t_X − t_Z = −R_Ti R_X t_Ai − t_Ti.
    let mut m = DMatrix::zeros(3 * n, 6);
    let mut b = DVector::zeros(3 * n);
    for i in 0..n {
        let rt = robot[i].rotation.to_rotation_matrix().into_inner();
        let rhs = -(rt * (rx * cam[i].translation.vector)) - robot[i].translation.vector;
        for r in 0..3 {
            for c in 0..3 {
                m[(3 * i + r, c)] = rt[(r, c)];
            }
            m[(3 * i + r, 3 + r)] = -1.0;
            b[3 * i + r] = rhs[r];
        }
    }
    let t = m
        .svd(true, true)
        .solve(&b, 1e-12)
        .map_err(|e| degenerate(format!("translation system: {e}")))?;
    let x = Iso3::from_parts(Vector3::new(t[0], t[1], t[2]).into(), qx);
    let z = Iso3::from_parts(Vector3::new(t[3], t[4], t[5]).into(), qz);
    Ok((x, z))
}

/// How far the chain `X⁻¹·T⁻¹·Z` puts the board from where its view `cam` (A) sees it: the
/// displacement of the board's centre `centre_w` (mm) and the rotation angle (rad).
fn disagreement(xz: &(Iso3, Iso3), robot: &Iso3, cam: &Iso3, centre_w: &Point3<f64>) -> (f64, f64) {
    let chain = xz.0.inverse() * robot.inverse() * xz.1;
    (
        (chain * centre_w - cam * centre_w).norm(),
        (chain.rotation * cam.rotation.inverse()).angle(),
    )
}

/// A floor of the typical disagreement, far below any robot's accuracy: it keeps exact data
/// (disagreements of 1e-12 mm) from being judged by its rounding.
const FLOOR_MM: f64 = 1e-3;

/// Triples tried at most (all of them up to 20 poses).
const MAX_TRIPLES: usize = 1200;

/// X = T_H←C and Z = T_B←W.
type HandEyeXz = (Iso3, Iso3);

/// A pose's disagreement with an X, Z: (at the board's corner mm, centre mm, rotation rad).
type Misfit = (f64, f64, f64);

/// The linear X, Z of the poses that agree with each other, and per pose, why it was left out
/// (`None` for the agreeing). `ids` names the poses in the reasons; `centre_w` is the board's
/// centre, where the disagreement is measured.
///
/// A pose's disagreement is how far X and Z put its board from where its image sees it: the
/// centre's displacement plus the rotation's at the board's corner (the angle times the
/// centre's distance from the origin circle), mm. Least median of squares over the linear
/// solutions of three poses (every triple up to 20 poses, a spread of them beyond) finds the X,
/// Z that a strict majority of poses lie nearest; a pose agrees when its disagreement with the
/// solution of the agreeing poses is within `max_view_ratio` times their median (and
/// `floor_mm`, the caller's half pixel on the board; 1 µm at least).
/// A solution between the agreeing poses and the others, middling near all, is found out by
/// the triple that holds four poses or more ten times nearer. Without a strict majority,
/// which poses are right cannot be told: the stage fails naming each pose left out.
pub fn agreeing(
    robot: &[Iso3],
    cam: &[Iso3],
    ids: &[usize],
    centre_w: Point3<f64>,
    floor_mm: f64,
    params: &Params,
) -> Result<(HandEyeXz, Vec<Option<Dropped>>)> {
    let floor = floor_mm.max(FLOOR_MM);
    let n = robot.len();
    let all = linear(robot, cam, params);
    if n <= MIN_POSES {
        return all.map(|xz| (xz, vec![None; n]));
    }
    let lever = centre_w.coords.norm();
    let errors = |xz: &HandEyeXz| -> Vec<Misfit> {
        (0..n)
            .map(|i| {
                let (mm, rad) = disagreement(xz, &robot[i], &cam[i], &centre_w);
                (mm + rad * lever, mm, rad)
            })
            .collect()
    };
    let solve_kept = |keep: &[bool]| {
        let (r, c): (Vec<Iso3>, Vec<Iso3>) = (0..n)
            .filter(|&i| keep[i])
            .map(|i| (robot[i], cam[i]))
            .unzip();
        linear(&r, &c, params)
    };
    let majority = n / 2 + 1;
    let kth = |e: &[Misfit]| {
        let mut v: Vec<f64> = e.iter().map(|x| x.0).collect();
        v.sort_by(f64::total_cmp);
        v[majority - 1]
    };
    let total = n * (n - 1) * (n - 2) / 6;
    let stride = total.div_ceil(MAX_TRIPLES).max(1);
    let mut best: Option<(f64, Vec<Misfit>)> = all.as_ref().ok().map(|xz| {
        let e = errors(xz);
        (kth(&e), e)
    });
    let mut t = 0usize;
    let mut triples: Vec<(Iso3, Iso3)> = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            for k in j + 1..n {
                t += 1;
                if !t.is_multiple_of(stride) {
                    continue;
                }
                let three = |v: &[Iso3]| [v[i], v[j], v[k]];
                let Ok(xz) = linear(&three(robot), &three(cam), params) else {
                    continue;
                };
                let e = errors(&xz);
                let score = kth(&e);
                if best.as_ref().is_none_or(|b| score < b.0) {
                    best = Some((score, e));
                }
                triples.push(xz);
            }
        }
    }
    let Some((score, e)) = best else {
        return all.map(|xz| (xz, vec![None; n]));
    };
    let median_of = |e: &[Misfit], keep: &[bool]| {
        let mut v: Vec<f64> = (0..n).filter(|&i| keep[i]).map(|i| e[i].0).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let mut keep: Vec<bool> = e.iter().map(|x| x.0 <= score).collect();
    let mut xz = solve_kept(&keep)?;
    let mut e = errors(&xz);
    let mut typical = median_of(&e, &keep);
    for _ in 0..3 {
        let tol = (params.max_view_ratio * typical).max(floor);
        let next: Vec<bool> = e.iter().map(|x| x.0 <= tol).collect();
        if next == keep || next.iter().filter(|k| **k).count() < MIN_POSES {
            break;
        }
        keep = next;
        xz = solve_kept(&keep)?;
        e = errors(&xz);
        typical = median_of(&e, &keep);
    }
    // Between a majority of poses that agree and a minority that do not lies a solution all of
    // them are middling near, which least squares of a majority may prefer. A triple whose
    // solution holds four poses or more ten times nearer than that median is the agreement.
    let tight = (typical / params.max_view_ratio).max(floor);
    let kept = keep.iter().filter(|k| **k).count();
    let nearer = triples
        .iter()
        .map(|xz| {
            errors(xz)
                .iter()
                .map(|x| x.0 <= tight)
                .collect::<Vec<bool>>()
        })
        .filter(|w| {
            let c = w.iter().filter(|x| **x).count();
            c >= 4 && c < kept
        })
        .max_by_key(|w| w.iter().filter(|x| **x).count());
    if let Some(within) = nearer
        && let Ok(xz_w) = solve_kept(&within)
    {
        let e_w = errors(&xz_w);
        let tol = (params.max_view_ratio * median_of(&e_w, &within)).max(floor);
        keep = e_w.iter().map(|x| x.0 <= tol).collect();
        xz = solve_kept(&keep)?;
        e = errors(&xz);
        typical = median_of(&e, &keep);
    }
    let dropped: Vec<Option<Dropped>> = (0..n)
        .map(|i| (!keep[i]).then(|| disagrees(&e[i], typical, floor)))
        .collect();
    let left = keep.iter().filter(|k| **k).count();
    if 2 * left <= n {
        return Err(degenerate(format!(
            "only {left} of {n} poses agree with the robot, too few to tell which are right ({})",
            reasons(
                (0..n)
                    .filter_map(|i| Some((ids.get(i).copied().unwrap_or(i), dropped[i].as_ref()?)))
            )
        )));
    }
    Ok((xz, dropped))
}

/// Why a pose whose misfit is `e` was left out, against the agreeing poses' `typical`.
fn disagrees(e: &Misfit, typical: f64, floor: f64) -> Dropped {
    Dropped::new(
        HandEye::KIND,
        format!(
            "its robot pose disagrees with its board image: X and Z from the other poses put the board {:.2} mm and {:.3}° from where the image sees it, {:.0}× their typical {:.3} mm (at the board's corner): is the board image another pose's, or the robot pose wrong?",
            e.1,
            e.2.to_degrees(),
            e.0 / typical.max(floor),
            typical
        ),
    )
}

/// Pose-space refinement of X and Z, for robots whose pose errors dwarf the image noise: the
/// views' own poses `A_i` are taken as measured, and X, Z minimise the disagreement of the
/// chain `X⁻¹·T_i⁻¹·Z` with them — the rotation angle (rad) and the displacement of the board's
/// centre `centre_w` (mm), each whitened by its own RMS (three rounds of re-weighting).
/// Returns X, Z and the covariance of `[X rot, X t, Z rot, Z t]` (rotations about the axes of
/// H resp. B).
pub fn refine_pose_space(
    robot: &[Iso3],
    cam: &[Iso3],
    start: (Iso3, Iso3),
    centre_w: nalgebra::Point3<f64>,
) -> Result<(Iso3, Iso3, nalgebra::DMatrix<f64>)> {
    use robocal_core::solve::lm::{self, Residuals};
    use robocal_core::solve::params::PoseParam;
    struct P<'a> {
        robot: &'a [Iso3],
        cam: &'a [Iso3],
        xp: PoseParam,
        zp: PoseParam,
        centre: nalgebra::Point3<f64>,
        sigma_rad: f64,
        sigma_mm: f64,
        idx: [usize; 12],
    }
    impl Residuals for P<'_> {
        fn n_params(&self) -> usize {
            12
        }
        fn n_blocks(&self) -> usize {
            self.robot.len()
        }
        fn block_params(&self, _b: usize) -> &[usize] {
            &self.idx
        }
        fn block_len(&self, _b: usize) -> usize {
            6
        }
        fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
            let xx = self.xp.pose(&x[..6]);
            let zz = self.zp.pose(&x[6..]);
            let chain = xx.inverse() * self.robot[b].inverse() * zz;
            let dr = (chain.rotation * self.cam[b].rotation.inverse()).scaled_axis();
            let dt = chain * self.centre - self.cam[b] * self.centre;
            for k in 0..3 {
                out[k] = dr[k] / self.sigma_rad;
                out[3 + k] = dt[k] / self.sigma_mm;
            }
        }
    }
    let (xp, xx) = PoseParam::new(&start.0);
    let (zp, zx) = PoseParam::new(&start.1);
    let mut x0 = xx.to_vec();
    x0.extend_from_slice(&zx);
    let mut p = P {
        robot,
        cam,
        xp,
        zp,
        centre: centre_w,
        sigma_rad: 1e-3,
        sigma_mm: 1.0,
        idx: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11],
    };
    let mut x = x0;
    for _ in 0..3 {
        let s = lm::solve(&p, &x, &[false; 12], &lm::Options::default())
            .map_err(|e| degenerate(format!("pose-space refinement: {e:?}")))?;
        x = s.x;
        let (mut sr, mut st) = (0.0, 0.0);
        let mut buf = [0.0; 6];
        for b in 0..robot.len() {
            p.eval(b, &x, &mut buf);
            sr += (buf[0] * buf[0] + buf[1] * buf[1] + buf[2] * buf[2]) * p.sigma_rad.powi(2);
            st += (buf[3] * buf[3] + buf[4] * buf[4] + buf[5] * buf[5]) * p.sigma_mm.powi(2);
        }
        let dof = (6 * robot.len()).saturating_sub(12).max(1) as f64 / 2.0;
        p.sigma_rad = (sr / dof).sqrt().max(1e-9);
        p.sigma_mm = (st / dof).sqrt().max(1e-6);
    }
    // Covariance at the final weights.
    let cov = lm::covariance_at(&p, &x, &[false; 12])
        .map_err(|e| degenerate(format!("pose-space refinement: {e:?} information")))?;
    Ok((p.xp.pose(&x[..6]), p.zp.pose(&x[6..]), cov))
}

crate::inputs! {
    /// Input of `handeye`: the camera (held fixed), the views with their own poses, and the
    /// robot's poses.
    pub struct Inputs<'a> {
        pub camera: &'a CameraEstimate,
        pub views: &'a Views,
        pub robot: &'a RobotPoses,
        pub poses: &'a Poses,
    }
}

crate::outputs! {
    /// Output of `handeye`.
    pub struct Outputs {
        pub hand_eye: Output,
    }
}

/// Stage `handeye`.
pub struct HandEye;

impl Stage for HandEye {
    const KIND: &'static str = "handeye";
    const SUMMARY: &'static str =
        "AX = ZB by Kronecker product and least squares, then refined on the images";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(ctx: &Ctx<'_>, params: &Params, i: Inputs<'_>) -> Result<Outputs> {
        let target = &ctx.session.meta.target;
        let views = &i.views.views;
        let robot = i.robot.for_views(views, Self::KIND)?;
        let centre = board_centre(target);
        let camera = &i.camera.camera;
        if target.markers.is_some() {
            // `solve` relabels nothing: markers fix the labels.
            let hand_eye = solve(
                camera,
                i.camera.rms_px,
                views,
                &robot,
                &i.poses.0,
                centre,
                params,
            )?;
            return Ok(Outputs { hand_eye });
        }
        // No markers: each view's labelling from the robot (symmetry.rs); the views whose
        // labellings fit alike are left out, named.
        let syms = symmetry::symmetries(target);
        let linear_xz = |r: &[Iso3], c: &[Iso3]| linear(r, c, params).ok();
        let (choice, ambiguous) = symmetry::resolve(&robot, &i.poses.0, &syms, centre, linear_xz);
        let relabel: Vec<Iso3> = choice.iter().map(|&k| syms[k]).collect();
        let kept: Vec<usize> = (0..views.len())
            .filter(|&v| ambiguous[v].is_none())
            .collect();
        let relabelled: Vec<ViewObs> = kept
            .iter()
            .map(|&v| relabel_view(&views[v], &relabel[v]))
            .collect();
        let poses: Vec<Iso3> = kept
            .iter()
            .map(|&v| i.poses.0[v] * relabel[v].inverse())
            .collect();
        let robot_kept: Vec<Iso3> = kept.iter().map(|&v| robot[v]).collect();
        let mut out = solve(
            camera,
            i.camera.rms_px,
            &relabelled,
            &robot_kept,
            &poses,
            centre,
            params,
        )?;
        let mut dropped: Vec<Option<Dropped>> = ambiguous
            .iter()
            .map(|a| {
                a.map(|(best, second)| {
                    Dropped::new(
                        Self::KIND,
                        format!(
                            "the board has no markers, and two labellings of its grid fit the robot alike (misfits {best:.3} and {second:.3} mm at the board's centre and lever): add markers to the board, or turn the board further in this pose"
                        ),
                    )
                })
            })
            .collect();
        for (k, &v) in kept.iter().enumerate() {
            dropped[v] = out.dropped.get(k).cloned().flatten();
        }
        out.dropped = dropped;
        out.relabel = relabel;
        Ok(Outputs { hand_eye: out })
    }
}

/// The board's centre (world frame, mm): the reference point of the pose-space fit.
pub fn board_centre(target: &Target) -> Point3<f64> {
    Point3::new(
        f64::from(target.cols - 1) * target.pitch_mm / 2.0,
        f64::from(target.rows - 1) * target.pitch_mm / 2.0,
        0.0,
    )
}

/// X and Z from the views, `robot` (T_B←H) and `poses` (each view's own A_i) per view, seen by
/// `camera` (held fixed) whose own reprojection RMS is `camera_rms_px`. Poses that disagree
/// with the others are left out ([`agreeing`]) and named in the output.
pub fn solve(
    camera: &Camera,
    camera_rms_px: f64,
    views: &[ViewObs],
    robot: &[Iso3],
    poses: &[Iso3],
    board_centre_mm: Point3<f64>,
    params: &Params,
) -> Result<Output> {
    let ids: Vec<usize> = views.iter().map(|v| v.pose).collect();
    let n_views = views.len();
    // Below half a pixel's footprint on the board no pose is told off: a few poses fit
    // each other to far within their noise by chance (three of them exactly).
    let k = camera.intrinsics;
    let mut depths: Vec<f64> = poses
        .iter()
        .map(|p| (p * board_centre_mm).z.abs())
        .collect();
    depths.sort_by(f64::total_cmp);
    let floor_mm = depths
        .get(depths.len() / 2)
        .map_or(0.0, |d| 0.5 * d / k.fu.max(k.fv));
    let (linear, dropped) = agreeing(robot, poses, &ids, board_centre_mm, floor_mm, params)?;
    let kept = |i: &usize| dropped[*i].is_none();
    let views: Vec<ViewObs> = (0..views.len())
        .filter(kept)
        .map(|i| views[i].clone())
        .collect();
    let robot: Vec<Iso3> = (0..robot.len()).filter(kept).map(|i| robot[i]).collect();
    let poses: Vec<Iso3> = (0..poses.len()).filter(kept).map(|i| poses[i]).collect();
    let no_stripes = vec![Vec::new(); views.len()];
    let obs = Observations {
        views: &views,
        stripes: &no_stripes,
        robot: Some(&robot),
        joints: None,
    };
    let start = Start {
        camera: *camera,
        hand_eye: Some(linear.0),
        robot_world: Some(linear.1),
        poses: poses.clone(),
        plane: None,
    };
    let jp = joint::Params::default();
    let refined = joint::refine(obs, &start, &jp, true, HandEye::KIND)?;
    let chain_rms_px = refined.rms_px;
    if chain_rms_px / camera_rms_px.max(1e-12) <= params.max_rms_ratio {
        return Ok(Output {
            linear,
            refined,
            robot_inaccurate: false,
            chain_rms_px,
            max_rms_ratio: params.max_rms_ratio,
            dropped,
            relabel: vec![Iso3::identity(); n_views],
        });
    }
    let (x, z, cov) = refine_pose_space(&robot, &poses, linear, board_centre_mm)?;
    let start = Start {
        hand_eye: Some(x),
        robot_world: Some(z),
        ..start
    };
    let mut r = joint::refine(
        obs,
        &start,
        &joint::Params { rounds: 1, ..jp },
        true,
        HandEye::KIND,
    )?;
    let sd = |o: usize| std::array::from_fn(|k| cov[(o + k, o + k)].max(0.0).sqrt());
    // The joint covariance does not describe the pose-space X: nothing to propagate.
    r.hand_eye = Some(joint::HandEyeEstimate {
        x,
        z,
        x_sd: sd(0),
        z_sd: sd(6),
        cov,
        index: None,
    });
    r.poses = poses;
    Ok(Output {
        linear,
        refined: r,
        robot_inaccurate: true,
        chain_rms_px,
        max_rms_ratio: params.max_rms_ratio,
        dropped,
        relabel: vec![Iso3::identity(); n_views],
    })
}
