//! Stage `joint_refine`: the session's calibration, from the joint problem
//! ([`robocal_core::solve::joint`], which states the model) started at the separate stages'
//! results.
//!
//! Three paths, by what the robot can be trusted with:
//! - the one-stage problem over the camera, X, Z and the laser plane, the robot's poses taken
//!   as given (the default);
//! - with `kinematics: theta0` on a joint-column session, the θ0 corrections too, after a
//!   pose-space fit that estimates the encoders' noise ([`kinematic`]);
//! - when `handeye` found the robot's poses far less accurate than the images, the camera and
//!   plane from the images alone (a free pose per view) and X, Z from its pose-space fit.
//!
//! Then the quality gate: image noise far above what a camera gives means the model is wrong,
//! and the calibration is refused rather than reported.

use nalgebra::Vector2;
use robocal_core::geometry::Iso3;
use robocal_core::solve::joint::{
    self, HandEyeEstimate, KinematicFit, KinematicsModel, Observations, Refined, Start,
};
use robocal_core::solve::kinematics_fit;
use robocal_core::solve::params::{CAMERA_LEN, POSE_LEN};

use crate::stage::{Ctx, Stage};
use crate::vocab::views::reasons;
use crate::vocab::{
    Calibration, CameraEstimate, Dropped, HandEye, LaserPlane, PoseResult, Poses, RobotPoses,
    StripeCentres, Views, add_warnings,
};
use crate::{Error, Result};

pub use robocal_core::solve::joint::Params;

fn degenerate(reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage: JointRefine::KIND,
        reason: reason.into(),
    }
}

crate::inputs! {
    /// Input of `joint_refine`: the observations and the separate stages' results it starts
    /// from. X and Z need both `robot` and `hand_eye`.
    pub struct Inputs<'a> {
        pub views: &'a Views,
        pub camera: &'a CameraEstimate,
        /// Each view's own A_i.
        pub poses: &'a Poses,
        pub stripes: Option<&'a StripeCentres>,
        pub plane: Option<&'a LaserPlane>,
        pub robot: Option<&'a RobotPoses>,
        pub hand_eye: Option<&'a HandEye>,
    }
}

crate::outputs! {
    /// Output of `joint_refine`: the session's calibration.
    pub struct Outputs {
        pub calibration: Calibration,
    }
}

/// Stage `joint_refine`.
pub struct JointRefine;

impl Stage for JointRefine {
    const KIND: &'static str = "joint_refine";
    const SUMMARY: &'static str = "one least-squares problem over camera, X, Z and laser plane, with covariance; the session's calibration";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(ctx: &Ctx<'_>, params: &Params, i: Inputs<'_>) -> Result<Outputs> {
        Ok(Outputs {
            calibration: calibration(&ctx.session.meta.session_id, &i, params)?,
        })
    }
}

/// The session's calibration: the joint refinement from the separate results — unless the
/// robot is too inaccurate for the one-stage model, when the camera and the plane come from
/// the images alone and X, Z from the pose-space fit of `handeye`.
pub fn calibration(session_id: &str, s: &Inputs<'_>, params: &Params) -> Result<Calibration> {
    let mut warnings = s.views.warnings.clone();
    if let Some(st) = s.stripes {
        add_warnings(&mut warnings, st.warnings.iter().cloned());
    }
    // The views whose robot pose `handeye` kept; the others are left out of the model.
    let all = &s.views.views;
    let left_out = |v: usize| {
        s.hand_eye
            .filter(|_| s.robot.is_some())
            .and_then(|h| h.dropped.get(v).cloned().flatten())
    };
    let used: Vec<usize> = (0..all.len()).filter(|&v| left_out(v).is_none()).collect();
    // A board without markers: each view's labels as `handeye` resolved them from the robot.
    let relabel = |v: usize| {
        s.hand_eye
            .filter(|_| s.robot.is_some())
            .and_then(|h| h.relabel.get(v).copied())
            .unwrap_or_else(Iso3::identity)
    };
    let views: &Vec<_> = &used
        .iter()
        .map(|&v| crate::vocab::relabel_view(&all[v], &relabel(v)))
        .collect();
    let own_poses = Poses(
        used.iter()
            .filter_map(|&v| Some(s.poses.0.get(v)? * relabel(v).inverse()))
            .collect(),
    );
    // The plane's kept stripe centres are what the joint model sees.
    let stripes: Vec<Vec<Vector2<f64>>> = match s.plane {
        Some(f) => used
            .iter()
            .map(|&v| f.kept.get(v).cloned().unwrap_or_default())
            .collect(),
        None => vec![Vec::new(); views.len()],
    };
    let (robot, hand_eye) = match (s.robot, s.hand_eye) {
        (Some(r), Some(h)) => (Some(r.for_views(views, JointRefine::KIND)?), Some(h)),
        _ => (None, None),
    };
    let mut poses = mark_poses(s, &left_out)?;
    let kinematics = params.kinematics != KinematicsModel::Off;
    let joints = s
        .robot
        .filter(|_| kinematics && hand_eye.is_some())
        .and_then(|r| Some((r.joints.as_ref()?.chain, r.joints_for_views(views)?)));
    if kinematics && joints.is_none() {
        warnings.push(
            "joint_refine: kinematics is on, but the session has no encoder readings for every view (flange poses, or no robot): θ0 is not estimated".into(),
        );
    }
    let start_x = hand_eye.and_then(|h| h.refined.hand_eye.as_ref());
    let start = Start {
        camera: s.camera.camera,
        hand_eye: start_x.map(|e| e.x),
        robot_world: start_x.map(|e| e.z),
        poses: own_poses.0.clone(),
        plane: s.plane.map(|f| f.plane),
    };
    let mut robot_inaccurate = hand_eye.is_some_and(|h| h.robot_inaccurate);
    let refined = match hand_eye {
        // With the encoder offsets estimated, the one-stage model is the point: a robot that
        // disagreed with the images through the written table may agree once corrected.
        Some(h) if let Some((chain, q)) = &joints => {
            robot_inaccurate = false;
            kinematic(
                &Observations {
                    views,
                    stripes: &stripes,
                    robot: robot.as_deref(),
                    joints: Some((chain, q.as_slice())),
                },
                &start,
                h,
                params,
                &mut warnings,
            )?
        }
        Some(h) if h.robot_inaccurate => {
            warnings.push(format!(
                "handeye: the robot's poses disagree with the images ({:.3} px RMS through the robot against {:.3} px for the camera alone); the camera and laser plane come from the images alone, X and Z are fitted in pose space, and the one-stage joint refinement is not used",
                h.chain_rms_px, s.camera.rms_px
            ));
            // The joint model without the robot (a free pose per view), then X and Z from
            // the pose-space fit, which the joint covariance does not describe.
            let mut r = joint::refine(
                Observations {
                    views,
                    stripes: &stripes,
                    robot: None,
                    joints: None,
                },
                &start,
                params,
                false,
                JointRefine::KIND,
            )?;
            r.hand_eye = h
                .refined
                .hand_eye
                .clone()
                .map(|e| HandEyeEstimate { index: None, ..e });
            r
        }
        _ => joint::refine(
            Observations {
                views,
                stripes: &stripes,
                robot: robot.as_deref(),
                joints: None,
            },
            &start,
            params,
            false,
            JointRefine::KIND,
        )?,
    };
    check_noise(&refined, params)?;
    for (k, p) in poses
        .iter_mut()
        .filter(|p| p.rejected.is_none())
        .enumerate()
    {
        p.own_pose_cam_world = own_poses.0.get(k).copied();
        p.pose_cam_world = refined.poses.get(k).copied();
        p.reprojection_rms_px = refined.view_rms_px.get(k).copied();
    }
    Ok(Calibration {
        session_id: session_id.to_string(),
        camera_alone: s.camera.clone(),
        linear: hand_eye.map(|h| h.linear),
        hand_eye_stage: hand_eye.map(|h| h.refined.clone()),
        robot_inaccurate,
        plane_alone: s.plane.cloned(),
        refined,
        poses,
        warnings,
        views: views.clone(),
        stripes,
        robot,
    })
}

/// The calibration with θ0 estimated. The camera, the plane and each view's pose come from
/// the images alone first; X, Z and the identifiable corrections are fitted to those poses in
/// pose space with the encoders' noise estimated ([`kinematics_fit`]). If the corrected robot
/// then agrees with the images within their noise (χ² per degree of freedom of the exact
/// readings within `max_rms_ratio²` of 1), the one-stage model with θ0 gives the final
/// calibration; otherwise the encoder noise dominates and the pose-space result stands, with
/// the camera and plane from the images alone.
fn kinematic(
    obs: &Observations<'_>,
    start: &Start,
    h: &HandEye,
    params: &Params,
    warnings: &mut Vec<String>,
) -> Result<Refined> {
    let Some((chain, q)) = obs.joints else {
        return Err(degenerate("θ0 needs encoder readings"));
    };
    let bench_obs = Observations {
        robot: None,
        joints: None,
        ..*obs
    };
    let mut bench = joint::refine(bench_obs, start, params, false, JointRefine::KIND)?;
    let xz = h
        .refined
        .hand_eye
        .as_ref()
        .map_or((Iso3::identity(), Iso3::identity()), |e| (e.x, e.z));
    let id_start = Start {
        camera: bench.camera,
        hand_eye: Some(xz.0),
        robot_world: Some(xz.1),
        poses: bench.poses.clone(),
        plane: bench.plane.as_ref().map(|p| p.plane),
    };
    let (id, held) = joint::identifiability(*obs, &id_start, params)?;
    let view_cov: Vec<nalgebra::Matrix6<f64>> = (0..bench.poses.len())
        .map(|v| {
            let o = CAMERA_LEN + POSE_LEN * v;
            nalgebra::Matrix6::from_fn(|a, b| bench.full_cov[(o + a, o + b)])
        })
        .collect();
    let ps = kinematics_fit::fit(chain, q, &bench.poses, &view_cov, xz, held)?;
    let limit = h.max_rms_ratio * h.max_rms_ratio;
    if ps.exact_chi2_per_dof <= limit {
        let start = Start {
            hand_eye: Some(ps.hand_eye),
            robot_world: Some(ps.robot_world),
            camera: bench.camera,
            plane: bench.plane.as_ref().map(|p| p.plane),
            poses: bench.poses.clone(),
        };
        let mut r = joint::refine(*obs, &start, params, false, JointRefine::KIND)?;
        if let Some(k) = &mut r.kinematics {
            k.encoder_sigma_deg = Some(ps.encoder_sigma_deg);
        }
        return Ok(r);
    }
    warnings.push(format!(
        "joint_refine: the encoders' noise (estimated {:.4}°) moves the views {:.1}× beyond the images' own noise even with θ0 corrected, so the camera and laser plane come from the images alone and X, Z and θ0 from the views' poses with that noise modelled",
        ps.encoder_sigma_deg,
        ps.exact_chi2_per_dof.sqrt()
    ));
    let sd = |k: usize| ps.cov[(k, k)].max(0.0).sqrt();
    let six = |o: usize| -> [f64; 6] { std::array::from_fn(|k| sd(o + k)) };
    bench.hand_eye = Some(HandEyeEstimate {
        x: ps.hand_eye,
        z: ps.robot_world,
        x_sd: six(0),
        z_sd: six(6),
        cov: ps.cov.view((0, 0), (12, 12)).into_owned(),
        index: None,
    });
    bench.kinematics = Some(KinematicFit {
        written: *chain,
        theta0_correction_deg: std::array::from_fn(|j| {
            (!held[j]).then_some(ps.theta0_correction_deg[j])
        }),
        theta0_correction_sd_deg: std::array::from_fn(|j| (!held[j]).then(|| sd(12 + j))),
        cov_deg2: ps.cov.view((12, 12), (6, 6)).into_owned(),
        index: None,
        hand_eye_cross_deg: Some(ps.cov.view((0, 12), (6, 6)).into_owned()),
        identifiability: id,
        encoder_sigma_deg: Some(ps.encoder_sigma_deg),
    });
    Ok(bench)
}

/// What became of each pose before the model sees it: left out by `handeye` (`left_out`, by
/// view), its stripe's count, or why its stripe was left out. Too many left out is a failure.
fn mark_poses(
    s: &Inputs<'_>,
    left_out: &dyn Fn(usize) -> Option<Dropped>,
) -> Result<Vec<PoseResult>> {
    let mut poses = s.views.poses.clone();
    let mut stripe_images = 0;
    for (v, p) in poses
        .iter_mut()
        .filter(|p| p.rejected.is_none())
        .enumerate()
    {
        if let Some(why) = left_out(v) {
            p.rejected = Some(why);
            continue;
        }
        match s.stripes.and_then(|st| st.by_index.get(&p.pose)) {
            Some(Ok(c)) => {
                stripe_images += 1;
                p.stripe_points = c.len();
                p.stripe_problem = s.plane.and_then(|f| f.dropped.get(v).cloned().flatten());
            }
            Some(Err(e)) => {
                stripe_images += 1;
                p.stripe_problem = Some(e.clone());
            }
            None => {}
        }
    }
    check_enough(&poses, s.plane.is_some().then_some(stripe_images))?;
    Ok(poses)
}

/// A session degrades per pose, but not past half: when as many poses are left out as kept
/// (or, with a laser plane, as many of the kept poses' stripes, of the `stripe_images` poses
/// that have one), the rest cannot be told apart from the broken, and the session fails naming
/// every pose's reason.
fn check_enough(poses: &[PoseResult], stripe_images: Option<usize>) -> Result<()> {
    let out: Vec<(usize, &Dropped)> = poses
        .iter()
        .filter_map(|p| Some((p.pose, p.rejected.as_ref()?)))
        .collect();
    if 2 * out.len() >= poses.len() {
        return Err(degenerate(format!(
            "{} of the {} poses were left out, as many as were kept or more: too few to trust ({})",
            out.len(),
            poses.len(),
            reasons(out)
        )));
    }
    let lost: Vec<(usize, &Dropped)> = poses
        .iter()
        .filter(|p| p.rejected.is_none())
        .filter_map(|p| Some((p.pose, p.stripe_problem.as_ref()?)))
        .collect();
    if let Some(n) = stripe_images
        && n > 0
        && 2 * lost.len() >= n
    {
        return Err(degenerate(format!(
            "the stripes of {} of the {n} poses with a stripe image were left out, as many as were kept or more: too few to trust ({})",
            lost.len(),
            reasons(lost)
        )));
    }
    Ok(())
}

/// The quality gate: image noise far above what a camera gives means the model is wrong.
fn check_noise(r: &Refined, params: &Params) -> Result<()> {
    let limit = params.max_noise_px;
    let worst = [
        ("circle", Some(r.circle_sigma_px)),
        ("stripe", r.stripe_sigma_px),
    ]
    .into_iter()
    .filter_map(|(what, s)| s.map(|s| (what, s)))
    .find(|(_, s)| !(s.is_finite() && *s <= limit));
    match worst {
        Some((what, sigma)) => Err(degenerate(format!(
            "the calibration converged to a model its images contradict: the {what} residuals' σ is {sigma:.2} px, beyond the limit of {limit} px (max_noise_px); are images swapped between poses, or is the board described wrongly?"
        ))),
        None => Ok(()),
    }
}
