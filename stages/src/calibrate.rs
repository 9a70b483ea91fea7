//! The calibration stages in their natural order, for one session — what `robocal calibrate`
//! runs until the YAML DAG of the pipeline takes over:
//!
//! `decode` → `circles` (and `stripe`) per pose → `intrinsics` → `extrinsics` → `laser_plane`
//! (with stripe images) → `handeye` (robot sessions) → `joint_refine` → `cloud` → `sphere_fit`
//! (with a scan).
//!
//! A view whose grid cannot be identified is left out with its reason; the session goes on
//! without it. Images are decoded, used and dropped pose by pose.

use nalgebra::Vector2;
use rayon::prelude::*;

use crate::camera::Camera;
use crate::circles::{self, Circle, Circles};
use crate::cloud::{self, Cloud};
use crate::decode::{self, Decode};
use crate::extrinsics::{self, Extrinsics, ViewObs};
use crate::geometry::Iso3;
use crate::handeye::{self, HandEye};
use crate::intrinsics::{self, IntrinsicsStage};
use crate::joint_refine::{self, JointRefine, Observations, Refined, Start};
use crate::laser_plane::{self, LaserPlane};
use crate::session::Session;
use crate::sphere_fit::{self, SphereFit};
use crate::stage::Stage;
use crate::stripe::{self, Stripe};
use crate::{Error, Result};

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

struct Detected {
    circles: std::result::Result<Vec<Circle>, String>,
    stripe: Option<std::result::Result<stripe::Centres, String>>,
    warnings: Vec<String>,
}

/// Runs the calibration stages on a session.
pub fn calibrate(session: &Session, params: &Params) -> Result<Calibration> {
    let meta = &session.meta;
    let (w, h) = (meta.width, meta.height);
    // decode → circles (→ stripe), pose by pose; each pose's images are dropped after.
    let detected: Vec<Detected> = session
        .poses
        .par_iter()
        .map(|p| -> Result<Detected> {
            let img = Decode::run(
                &params.decode,
                decode::Input {
                    path: &p.board_image,
                    width: w,
                    height: h,
                },
            )?;
            let circles = Circles::run(
                &params.circles,
                circles::Input {
                    image: &img.image,
                    target: &meta.target,
                },
            )?;
            let mut warnings = img.warnings;
            let stripe = match &p.stripe_image {
                Some(path) if circles.is_ok() => {
                    let s = Decode::run(
                        &params.decode,
                        decode::Input {
                            path,
                            width: w,
                            height: h,
                        },
                    )?;
                    warnings.extend(s.warnings);
                    Some(Stripe::run(
                        &params.stripe,
                        stripe::Input {
                            stripe: &s.image,
                            board: Some(&img.image),
                            along_rows: true,
                        },
                    )?)
                }
                _ => None,
            };
            Ok(Detected {
                circles,
                stripe,
                warnings,
            })
        })
        .collect::<Result<_>>()?;
    let mut warnings: Vec<String> = Vec::new();
    let mut views = Vec::new();
    let mut stripes: Vec<Vec<Vector2<f64>>> = Vec::new();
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
            stripe_points: 0,
            stripe_problem: None,
        };
        match &d.circles {
            Ok(c) => {
                r.circles = c.len();
                views.push(view_obs(p.index, c, &meta.target));
                used.push(poses.len());
                match &d.stripe {
                    Some(Ok(s)) => {
                        r.stripe_points = s.pixels.len();
                        stripes.push(s.pixels.clone());
                    }
                    Some(Err(e)) => {
                        r.stripe_problem = Some(e.clone());
                        stripes.push(Vec::new());
                    }
                    None => stripes.push(Vec::new()),
                }
            }
            Err(reason) => r.rejected = Some(reason.clone()),
        }
        poses.push(r);
    }
    if views.len() < crate::session::MIN_POSES {
        let reasons: Vec<String> = poses
            .iter()
            .filter_map(|p| p.rejected.as_ref().map(|r| format!("pose {}: {r}", p.pose)))
            .collect();
        return Err(Error::Degenerate {
            stage: "circles",
            reason: format!(
                "the board was identified in {} of {} views; a calibration needs at least {} ({})",
                views.len(),
                poses.len(),
                crate::session::MIN_POSES,
                reasons.join("; ")
            ),
        });
    }
    // intrinsics → extrinsics (each view's own pose, from the bias-corrected centres).
    let camera_alone = IntrinsicsStage::run(&params.intrinsics, &views)?;
    let corrected: Vec<ViewObs> = views
        .iter()
        .zip(&camera_alone.corrected)
        .map(|(v, c)| ViewObs {
            pixel: c.clone(),
            radius_mm: Vec::new(),
            ..v.clone()
        })
        .collect();
    let own = Extrinsics::run(
        &params.extrinsics,
        extrinsics::Input {
            camera: &camera_alone.camera,
            views: &corrected,
        },
    )?;
    for (k, &slot) in used.iter().enumerate() {
        poses[slot].own_pose_cam_world = Some(own[k]);
    }
    // laser_plane, from the views' own poses.
    let has_stripes = session.poses.iter().any(|p| p.stripe_image.is_some());
    let plane_alone = if has_stripes {
        Some(LaserPlane::run(
            &params.laser_plane,
            laser_plane::Input {
                camera: &camera_alone.camera,
                poses: &own,
                stripes: &stripes,
            },
        )?)
    } else {
        None
    };
    let stripes: Vec<Vec<Vector2<f64>>> = match &plane_alone {
        Some(f) => f.kept.clone(),
        None => vec![Vec::new(); views.len()],
    };
    let plane_start = plane_alone.as_ref().map(|f| (f.normal, f.d_mm));
    // handeye (robot sessions).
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
    let target = &meta.target;
    let board_centre_mm = nalgebra::Point3::new(
        f64::from(target.cols - 1) * target.pitch_mm / 2.0,
        f64::from(target.rows - 1) * target.pitch_mm / 2.0,
        0.0,
    );
    let hand_eye = match &robot {
        Some(t) => Some(HandEye::run(
            &params.handeye,
            handeye::Input {
                camera: &camera_alone.camera,
                camera_rms_px: camera_alone.rms_px,
                views: &views,
                robot: t,
                poses: &own,
                board_centre_mm,
            },
        )?),
        None => None,
    };
    let start = Start {
        camera: camera_alone.camera,
        hand_eye: hand_eye.as_ref().and_then(|h| h.refined.hand_eye),
        robot_world: hand_eye.as_ref().and_then(|h| h.refined.robot_world),
        poses: own.clone(),
        plane: plane_start,
    };
    // joint_refine — unless the robot is too inaccurate for the one-stage model.
    let robot_inaccurate = hand_eye.as_ref().is_some_and(|h| h.robot_inaccurate);
    let refined = match &hand_eye {
        Some(h) if h.robot_inaccurate => {
            warnings.push(format!(
                "handeye: the robot's poses disagree with the images ({:.3} px RMS through the robot against {:.3} px for the camera alone); the camera and laser plane come from the images alone, X and Z are fitted in pose space, and the one-stage joint refinement is not used",
                h.chain_rms_px, camera_alone.rms_px
            ));
            // The camera and the plane from the images alone: the joint model without the
            // robot (a free pose per view), then X and Z from the pose-space fit.
            let mut r = JointRefine::run(
                &params.joint_refine,
                joint_refine::Input {
                    observations: Observations {
                        views: &views,
                        stripes: &stripes,
                        robot: None,
                    },
                    start: &start,
                },
            )?;
            r.hand_eye = h.refined.hand_eye;
            r.robot_world = h.refined.robot_world;
            r.hand_eye_sd = h.refined.hand_eye_sd;
            r.robot_world_sd = h.refined.robot_world_sd;
            r.hand_eye_cov = h.refined.hand_eye_cov.clone();
            r.x_index = None;
            r
        }
        _ => JointRefine::run(
            &params.joint_refine,
            joint_refine::Input {
                observations: Observations {
                    views: &views,
                    stripes: &stripes,
                    robot: robot.as_deref(),
                },
                start: &start,
            },
        )?,
    };
    for (k, &slot) in used.iter().enumerate() {
        poses[slot].pose_cam_world = Some(refined.poses[k]);
        poses[slot].reprojection_rms_px = Some(refined.view_rms_px[k]);
    }
    // cloud → sphere_fit (with a scan).
    let scan = match (&session.scan, &refined.plane, &refined.hand_eye) {
        (Some(frames), Some((n, d)), Some(x)) => Some(
            run_scan(session, frames, &refined.camera, n, *d, x, params)
                .map(|s| with_calibration_uncertainty(s, &refined))
                .map_err(|e| e.to_string()),
        ),
        _ => None,
    };
    Ok(Calibration {
        session_id: meta.session_id.clone(),
        camera_alone,
        linear: hand_eye.as_ref().map(|h| h.linear),
        hand_eye_stage: hand_eye.map(|h| h.refined),
        robot_inaccurate,
        plane_alone,
        refined,
        scan,
        poses,
        warnings,
        views,
        stripes,
        robot,
    })
}

fn run_scan(
    session: &Session,
    frames: &[crate::session::ScanFrame],
    camera: &Camera,
    normal: &nalgebra::Vector3<f64>,
    d_mm: f64,
    hand_eye: &Iso3,
    params: &Params,
) -> Result<Scan> {
    let meta = &session.meta;
    let along_rows = stripe::scan_direction(normal, camera.intrinsics.fu, camera.intrinsics.fv);
    let per_frame: Vec<std::result::Result<cloud::FramePoints, (usize, String)>> = frames
        .par_iter()
        .map(|f| -> Result<_> {
            let img = Decode::run(
                &params.decode,
                decode::Input {
                    path: &f.image,
                    width: meta.width,
                    height: meta.height,
                },
            )?;
            let t = session
                .pose_base_flange(&f.robot)
                .ok_or_else(|| Error::Degenerate {
                    stage: "cloud",
                    reason: format!("scan frame {} has no robot pose", f.index),
                })?;
            let centres = Stripe::run(
                &params.stripe,
                stripe::Input {
                    stripe: &img.image,
                    board: None,
                    along_rows,
                },
            )?;
            Ok(match centres {
                Ok(c) => Ok(Cloud::run(
                    &params.cloud,
                    cloud::Input {
                        frame: f.index,
                        pixels: &c.pixels,
                        camera,
                        normal,
                        d_mm,
                        hand_eye,
                        pose_base_flange: &t,
                    },
                )?),
                Err(e) => Err((f.index, e)),
            })
        })
        .collect::<Result<_>>()?;
    let mut points = Vec::new();
    let mut frames_without_stripe = Vec::new();
    for r in per_frame {
        match r {
            Ok(p) => points.push(p),
            Err(e) => frames_without_stripe.push(e),
        }
    }
    let all: Vec<nalgebra::Point3<f64>> = points
        .iter()
        .flat_map(|p| p.base_mm.iter().copied())
        .collect();
    let certified = meta.reference.as_ref().map(|r| r.diameter_mm);
    let seen: Vec<sphere_fit::Seen> = points
        .iter()
        .flat_map(|f| {
            std::iter::repeat_n(
                sphere_fit::Seen {
                    camera_mm: f.camera_base_mm,
                    sheet_normal: f.sheet_normal_base,
                },
                f.base_mm.len(),
            )
        })
        .collect();
    let sphere = SphereFit::run(
        &params.sphere_fit,
        sphere_fit::Input {
            points: &all,
            seen: Some(&seen),
            certified_mm: certified,
        },
    )?;
    Ok(Scan {
        frames: frames.len(),
        frames_without_stripe,
        points,
        sphere,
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

/// Adds the calibration's own uncertainty (camera, X, plane, with their correlations) to the
/// sphere's, which the fit alone would understate: `Cov = G·Σθ·Gᵀ + Cov_fit`.
fn with_calibration_uncertainty(mut scan: Scan, refined: &Refined) -> Scan {
    let (Some(x), Some((n, d)), Some(xi), Some(pi), Some((e1, e2))) = (
        refined.hand_eye,
        refined.plane,
        refined.x_index,
        refined.plane_index,
        refined.plane_basis,
    ) else {
        return scan;
    };
    let kept = scan.kept_observations(&x);
    let np = crate::solve::params::NormalParam { n0: n, e1, e2 };
    let theta = cloud::theta(&refined.camera, d);
    let at = |th: &[f64]| cloud::points_at(&kept, &x, &np, th);
    let Some((g, _)) =
        sphere_fit::sensitivity(&at, &theta, &cloud::THETA_STEPS, &scan.sphere.center_mm)
    else {
        return scan;
    };
    let sigma = cloud::theta_covariance(&refined.full_cov, xi, pi);
    let cal = &g * sigma * g.transpose();
    let s = &mut scan.sphere;
    for k in 0..3 {
        s.center_sd_mm[k] = (s.center_sd_mm[k].powi(2) + cal[(k, k)].max(0.0)).sqrt();
    }
    s.diameter_sd_mm = (s.diameter_sd_mm.powi(2) + 4.0 * cal[(3, 3)].max(0.0)).sqrt();
    scan
}
