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

use nalgebra::{DMatrix, DVector, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use robocal_core::camera::Camera;
use robocal_core::geometry::{Iso3, nearest_rotation};
use robocal_core::observation::ViewObs;
use robocal_core::session::{MIN_POSES, Target};
use robocal_core::solve::homography::null_vector;
use robocal_core::solve::joint::{self, Observations, Start};

use crate::stage::{Ctx, Stage};
use crate::vocab::{CameraEstimate, HandEye as Output, Poses, RobotPoses, Views};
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
}

impl Default for Params {
    fn default() -> Self {
        Self {
            min_rotation_deg: 5.0,
            min_axis_spread_deg: 5.0,
            max_rms_ratio: 3.0,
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
        let views = &i.views.views;
        Ok(Outputs {
            hand_eye: solve(
                &i.camera.camera,
                i.camera.rms_px,
                views,
                &i.robot.for_views(views, Self::KIND)?,
                &i.poses.0,
                board_centre(&ctx.session.meta.target),
                params,
            )?,
        })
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
/// `camera` (held fixed) whose own reprojection RMS is `camera_rms_px`.
pub fn solve(
    camera: &Camera,
    camera_rms_px: f64,
    views: &[ViewObs],
    robot: &[Iso3],
    poses: &[Iso3],
    board_centre_mm: Point3<f64>,
    params: &Params,
) -> Result<Output> {
    let linear = linear(robot, poses, params)?;
    let no_stripes = vec![Vec::new(); views.len()];
    let obs = Observations {
        views,
        stripes: &no_stripes,
        robot: Some(robot),
        joints: None,
    };
    let start = Start {
        camera: *camera,
        hand_eye: Some(linear.0),
        robot_world: Some(linear.1),
        poses: poses.to_vec(),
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
        });
    }
    let (x, z, cov) = refine_pose_space(robot, poses, linear, board_centre_mm)?;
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
    r.poses = poses.to_vec();
    Ok(Output {
        linear,
        refined: r,
        robot_inaccurate: true,
        chain_rms_px,
        max_rms_ratio: params.max_rms_ratio,
    })
}
