//! The calibration stages in their natural order, for one session — what `robocal calibrate`
//! runs until the YAML DAG of the pipeline takes over:
//!
//! `decode` → `circles` (and `stripe`) per pose → `intrinsics` → `extrinsics` → `handeye`
//! (robot sessions) → `laser_plane` (with stripe images) → `joint_refine` → `cloud` →
//! `sphere_fit` (with a scan).
//!
//! A view whose grid cannot be identified is left out with its reason; the session goes on
//! without it. Images are decoded, used and dropped pose by pose.

use nalgebra::Vector2;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::circles::{self, Circle};
use crate::decode;
use crate::extrinsics::ViewObs;
use crate::geometry::Iso3;
use crate::handeye;
use crate::intrinsics;
use crate::joint_refine::{self, Observations, Refined, Start};
use crate::session::Session;
use crate::{Error, Result};

/// Parameters of every stage.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Params {
    pub decode: decode::Params,
    pub circles: circles::Params,
    pub intrinsics: intrinsics::Params,
    pub handeye: handeye::Params,
    pub joint_refine: joint_refine::Params,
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
    /// The final, jointly refined calibration.
    pub refined: Refined,
    pub poses: Vec<PoseResult>,
    pub warnings: Vec<String>,
}

impl Calibration {
    pub fn camera(&self) -> &Camera {
        &self.refined.camera
    }
}

struct Detected {
    circles: std::result::Result<Vec<Circle>, String>,
    warnings: Vec<String>,
}

/// Runs the calibration stages on a session.
pub fn calibrate(session: &Session, params: &Params) -> Result<Calibration> {
    let meta = &session.meta;
    let detected: Vec<Detected> = session
        .poses
        .par_iter()
        .map(|p| -> Result<Detected> {
            let img = decode::decode(&p.board_image, meta.width, meta.height, &params.decode)?;
            let circles = circles::detect(&img.image, &meta.target, &params.circles);
            Ok(Detected {
                circles,
                warnings: img.warnings,
            })
        })
        .collect::<Result<_>>()?;
    let mut warnings: Vec<String> = Vec::new();
    let mut views = Vec::new();
    let mut used = Vec::new();
    let mut poses: Vec<PoseResult> = Vec::new();
    for (p, d) in session.poses.iter().zip(&detected) {
        for w in &d.warnings {
            if !warnings.contains(w) {
                warnings.push(w.clone());
            }
        }
        let mut r = PoseResult {
            pose: p.index,
            rejected: None,
            pose_cam_world: None,
            own_pose_cam_world: None,
            reprojection_rms_px: None,
            circles: 0,
        };
        match &d.circles {
            Ok(c) => {
                r.circles = c.len();
                views.push(view_obs(p.index, c, &meta.target));
                used.push(poses.len());
            }
            Err(reason) => r.rejected = Some(reason.clone()),
        }
        poses.push(r);
    }
    let camera_alone = intrinsics::estimate(&views, &params.intrinsics)?;
    for (k, &slot) in used.iter().enumerate() {
        poses[slot].own_pose_cam_world = Some(camera_alone.poses[k]);
    }
    // Robot poses of the used views.
    let robot: Option<Vec<Iso3>> = if meta.robot.is_some() {
        let t: Option<Vec<Iso3>> = used
            .iter()
            .map(|&slot| {
                let p = &session.poses[slot];
                p.robot.as_ref().and_then(|r| session.pose_base_flange(r))
            })
            .collect();
        Some(t.ok_or_else(|| Error::Degenerate {
            stage: "handeye",
            reason: "a pose has no robot pose".into(),
        })?)
    } else {
        None
    };
    let stripes: Vec<Vec<Vector2<f64>>> = vec![Vec::new(); views.len()];
    let (linear, hand_eye_stage, start) = match &robot {
        Some(t) => {
            let (x, z) = handeye::linear(t, &camera_alone.poses, &params.handeye)?;
            let start = Start {
                camera: camera_alone.camera,
                hand_eye: Some(x),
                robot_world: Some(z),
                poses: camera_alone.poses.clone(),
                plane: None,
            };
            let obs = Observations {
                views: &views,
                stripes: &stripes,
                robot: Some(t),
            };
            let he = joint_refine::refine(obs, &start, &params.joint_refine, true, "handeye")?;
            let start = Start {
                hand_eye: he.hand_eye,
                robot_world: he.robot_world,
                ..start
            };
            (Some((x, z)), Some(he), start)
        }
        None => (
            None,
            None,
            Start {
                camera: camera_alone.camera,
                hand_eye: None,
                robot_world: None,
                poses: camera_alone.poses.clone(),
                plane: None,
            },
        ),
    };
    let obs = Observations {
        views: &views,
        stripes: &stripes,
        robot: robot.as_deref(),
    };
    // The one-stage model trusts the robot's poses. When they disagree with the images far
    // beyond the images' own noise (a real robot without kinematic calibration), that model
    // would bend the camera and X, Z to absorb the robot's errors: then the camera is kept from
    // the images, X and Z come from the pose-space refinement, and the result says so.
    let mut robot_inaccurate = false;
    let refined = match (&hand_eye_stage, &robot, &linear) {
        (Some(he), Some(t), Some(lin))
            if he.rms_px / camera_alone.rms_px.max(1e-12) > params.joint_refine.max_rms_ratio =>
        {
            robot_inaccurate = true;
            let target = &meta.target;
            let centre = nalgebra::Point3::new(
                f64::from(target.cols - 1) * target.pitch_mm / 2.0,
                f64::from(target.rows - 1) * target.pitch_mm / 2.0,
                0.0,
            );
            let (x, z) = handeye::refine_pose_space(t, &camera_alone.poses, *lin, centre)?;
            warnings.push(format!(
                "handeye: the robot's poses disagree with the images ({:.3} px RMS through the robot against {:.3} px for the camera alone); the camera is kept from intrinsics, X and Z are fitted in pose space, and joint_refine is skipped",
                he.rms_px, camera_alone.rms_px
            ));
            let start = Start {
                hand_eye: Some(x),
                robot_world: Some(z),
                ..start
            };
            let mut p = params.joint_refine.clone();
            p.rounds = 1;
            let mut r = joint_refine::refine(obs, &start, &p, true, "handeye")?;
            // Report the pose-space X and Z, with the image-side uncertainty of the camera.
            r.hand_eye = Some(x);
            r.robot_world = Some(z);
            r.poses = camera_alone.poses.clone();
            r
        }
        _ => joint_refine::refine(obs, &start, &params.joint_refine, false, "joint_refine")?,
    };
    for (k, &slot) in used.iter().enumerate() {
        poses[slot].pose_cam_world = Some(refined.poses[k]);
        poses[slot].reprojection_rms_px = Some(refined.view_rms_px[k]);
    }
    Ok(Calibration {
        session_id: meta.session_id.clone(),
        camera_alone,
        linear,
        hand_eye_stage,
        robot_inaccurate,
        refined,
        poses,
        warnings,
    })
}

fn view_obs(pose: usize, circles: &[Circle], target: &crate::session::Target) -> ViewObs {
    ViewObs {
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
