//! The calibration stages in their natural order, for one session: what `robocal calibrate` and
//! `robocal evaluate` run. It calls the same node functions that `configs/nightly.yaml` wires
//! as a DAG (`robocal run`), so the two give the same calibration:
//!
//! `decode` → `circles` (and `stripe`) per pose → `intrinsics` → `extrinsics` → `laser_plane`
//! (with stripe images) → `handeye` (robot sessions) → `joint_refine` → `cloud` → `sphere_fit`
//! (with a scan).
//!
//! A view whose grid cannot be identified is left out with its reason; the session goes on
//! without it. Images are decoded, used and dropped pose by pose; each once (the board
//! images' samples are kept from the circles to the stripe's ambient light).

use nalgebra::Vector2;

use crate::camera::Camera;
use crate::extrinsics::ViewObs;
use crate::flow::{ImagePaths, Images, Poses, Source};
use crate::geometry::Iso3;
use crate::joint_refine::Refined;
use crate::session::Session;
use crate::{Result, circles, cloud, decode, extrinsics, handeye, intrinsics, joint_refine};
use crate::{laser_plane, sphere_fit, stripe};

/// Parameters of every stage.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Params {
    pub decode: decode::Params,
    pub circles: circles::Params,
    pub intrinsics: intrinsics::Params,
    pub extrinsics: extrinsics::Params,
    pub handeye: handeye::Params,
    pub stripe: stripe::Params,
    pub cloud: cloud::Params,
    pub laser_plane: laser_plane::Params,
    pub joint_refine: joint_refine::Params,
    pub sphere_fit: sphere_fit::Params,
}

/// What became of one pose.
#[derive(Debug, Clone)]
pub struct PoseResult {
    pub pose: usize,
    /// Why the view was left out; `None` when used.
    pub rejected: Option<String>,
    /// A_i = T_C←W: from the final calibration (through the chain with a robot).
    pub pose_cam_world: Option<Iso3>,
    /// The view's own A_i (camera calibration alone).
    pub own_pose_cam_world: Option<Iso3>,
    pub reprojection_rms_px: Option<f64>,
    pub circles: usize,
    /// Stripe centres measured, and why none were (when the pose has a stripe image).
    pub stripe_points: usize,
    pub stripe_problem: Option<String>,
}

/// The scan of the reference sphere.
#[derive(Debug, Clone)]
pub struct Scan {
    pub frames: usize,
    /// Frames whose stripe could not be measured, with the reason.
    pub frames_without_stripe: Vec<(usize, String)>,
    pub points: Vec<cloud::FramePoints>,
    pub sphere: sphere_fit::Fit,
}

impl Scan {
    /// The points the sphere fit kept, as observed: stripe pixel and the frame's T_B←H
    /// (recovered from the frame's T_B←C with the X it was measured with).
    pub fn kept_observations(&self, hand_eye: &Iso3) -> Vec<cloud::Observed> {
        let mut obs = Vec::new();
        for f in &self.points {
            let t = f.pose_base_cam * hand_eye.inverse();
            obs.extend(f.pixels.iter().map(|&pixel| cloud::Observed {
                pixel,
                pose_base_flange: t,
            }));
        }
        self.sphere
            .kept
            .iter()
            .filter_map(|&k| obs.get(k).copied())
            .collect()
    }
}

/// The calibration of a session.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub session_id: String,
    /// The camera from `intrinsics` alone (before the joint refinement).
    pub camera_alone: intrinsics::Estimate,
    /// Linear AX = ZB solution, (X, Z).
    pub linear: Option<(Iso3, Iso3)>,
    /// X and Z refined with the camera held at `camera_alone` (stage `handeye`).
    pub hand_eye_stage: Option<Refined>,
    /// True when the robot's poses disagree with the images far beyond the image noise, so
    /// that X and Z come from the pose-space refinement and the camera from the images alone.
    pub robot_inaccurate: bool,
    /// The laser plane from `laser_plane` (before the joint refinement).
    pub plane_alone: Option<laser_plane::Fit>,
    /// The final, jointly refined calibration.
    pub refined: Refined,
    /// The scan, or why it could not be evaluated (the calibration itself stands).
    pub scan: Option<std::result::Result<Scan, String>>,
    pub poses: Vec<PoseResult>,
    pub warnings: Vec<String>,
    /// What the solvers saw, per used view: raw circle centroids, kept stripe centres, and
    /// the robot's T_B←H.
    pub views: Vec<ViewObs>,
    pub stripes: Vec<Vec<Vector2<f64>>>,
    pub robot: Option<Vec<Iso3>>,
}

impl Calibration {
    pub fn camera(&self) -> &Camera {
        &self.refined.camera
    }
}

/// Runs the calibration stages on a session, in their natural order (what the pipeline's
/// `configs/nightly.yaml` wires as a DAG, through the same functions).
pub fn calibrate(session: &Session, params: &Params) -> Result<Calibration> {
    let meta = &session.meta;
    let source = Source::of(session);
    let images = |paths: ImagePaths, readers: usize| {
        Images::new(
            paths,
            meta.width,
            meta.height,
            params.decode.clone(),
            readers,
        )
    };
    // The circles read the board images, and the stripe's ambient light reads them again.
    let board = images(
        source.board_images,
        1 + usize::from(source.stripe_images.is_some()),
    );
    let views = circles::detect_views(&board, &meta.target, &params.circles)?;
    let stripes = match source.stripe_images {
        Some(p) => Some(stripe::measure_images(
            &images(p, 1),
            Some(&board),
            None,
            &params.stripe,
        )?),
        None => None,
    };
    let camera = intrinsics::estimate(&views.views, &params.intrinsics)?;
    let own = Poses(extrinsics::own_poses(
        &camera,
        &views.views,
        &params.extrinsics,
    )?);
    let plane = match &stripes {
        Some(s) => Some(laser_plane::fit(
            &camera.camera,
            &own.0,
            &s.for_views(&views.views),
            &params.laser_plane,
        )?),
        None => None,
    };
    let hand_eye = match &source.robot {
        Some(r) => Some(handeye::solve(
            &meta.target,
            &camera,
            &views.views,
            &r.for_views(&views.views, "handeye")?,
            &own.0,
            &params.handeye,
        )?),
        None => None,
    };
    let mut calibration = joint_refine::calibration(
        &meta.session_id,
        &joint_refine::Separate {
            views: &views,
            camera: &camera,
            poses: &own,
            stripes: stripes.as_ref(),
            plane: plane.as_ref(),
            robot: source.robot.as_ref(),
            hand_eye: hand_eye.as_ref(),
        },
        &params.joint_refine,
    )?;
    // stripe → cloud → sphere_fit (with a scan); the calibration stands without it.
    if let (Some(paths), Some(robot)) = (source.scan_images, &source.scan_robot) {
        let r = &calibration.refined;
        if r.plane.is_some() && r.hand_eye.is_some() {
            let scan =
                stripe::measure_images(&images(paths, 1), None, Some(&calibration), &params.stripe)
                    .and_then(|c| cloud::points(&c, &calibration, robot, &params.cloud))
                    .and_then(|p| {
                        sphere_fit::scan(
                            &p,
                            Some(&calibration),
                            meta.reference.as_ref().map(|r| r.diameter_mm),
                            &params.sphere_fit,
                        )
                    })
                    .map_err(|e| e.to_string());
            calibration.scan = Some(scan);
        }
    }
    Ok(calibration)
}
