//! Stage `cloud`: scan stripe points to the robot base frame (docs/session-format.md, "Scan
//! points"): a stripe pixel's ray through its undistorted normalised point meets the laser
//! plane in `p_c`, and `p_b = T_i·X·p_c`.

use nalgebra::{Point3, Vector2};
use robocal_core::camera::Camera;
use robocal_core::geometry::{Iso3, Plane};

use crate::stage::{Ctx, Stage};
use crate::vocab::{Calibration, FramePoints, PointCloud, RobotPoses, StripeCentres};
use crate::{Error, Result};

/// Maps one frame's stripe pixels to the base frame; `spread_px2` (one per pixel, or empty)
/// goes with the points.
pub fn transform(
    frame: usize,
    pixels: &[Vector2<f64>],
    spread_px2: &[f64],
    camera: &Camera,
    plane: &Plane,
    hand_eye: &Iso3,
    pose_base_flange: &Iso3,
) -> Result<FramePoints> {
    let t = pose_base_flange * hand_eye;
    let mut base_mm = Vec::with_capacity(pixels.len());
    let mut kept = Vec::with_capacity(pixels.len());
    let mut spread = Vec::with_capacity(spread_px2.len());
    for (k, &q) in pixels.iter().enumerate() {
        if let Some(p_c) = plane.intersect_ray(&camera.ray(q)?) {
            base_mm.push(t * p_c);
            kept.push(q);
            spread.extend(spread_px2.get(k).copied());
        }
    }
    if spread.len() != kept.len() {
        spread.clear();
    }
    Ok(FramePoints {
        frame,
        base_mm,
        pixels: kept,
        spread_px2: spread,
        pose_base_cam: t,
        camera_base_mm: t * Point3::origin(),
        sheet_normal_base: t.rotation * plane.normal,
        joint_axes: None,
    })
}

/// Parameters of `cloud`.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "CloudParams")]
pub struct Params {}

crate::inputs! {
    /// Input of `cloud`: the scan frames' stripe centres, the calibration and the frames'
    /// robot poses.
    pub struct Inputs<'a> {
        pub centres: &'a StripeCentres,
        pub calibration: &'a Calibration,
        pub robot: &'a RobotPoses,
    }
}

crate::outputs! {
    /// Output of `cloud`.
    pub struct Outputs {
        pub points: PointCloud,
    }
}

/// Stage `cloud`.
pub struct Cloud;

impl Stage for Cloud {
    const KIND: &'static str = "cloud";
    const SUMMARY: &'static str = "scan stripe points → rays → laser plane → base frame";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(_ctx: &Ctx<'_>, _params: &Params, i: Inputs<'_>) -> Result<Outputs> {
        Ok(Outputs {
            points: points(i.centres, i.calibration, i.robot)?,
        })
    }
}

/// The scan's points: every frame's stripe centres through the calibration and the frame's
/// robot pose; frames without a stripe are listed with the reason.
pub fn points(
    centres: &StripeCentres,
    calibration: &Calibration,
    robot: &RobotPoses,
) -> Result<PointCloud> {
    let r = &calibration.refined;
    let missing = |what: &str| Error::Degenerate {
        stage: Cloud::KIND,
        reason: format!("the calibration has no {what}: the scan cannot be measured"),
    };
    let plane = r
        .plane
        .as_ref()
        .ok_or_else(|| missing("laser plane"))?
        .plane;
    let hand_eye = r
        .hand_eye
        .as_ref()
        .ok_or_else(|| missing("hand–eye transform"))?
        .x;
    // The scan goes through the corrected kinematics when the calibration estimated θ0.
    let correction = r.kinematics.as_ref().map(|k| k.theta0_model_deg());
    let mut cloud = PointCloud {
        frames: centres.by_index.len(),
        frames_without_stripe: Vec::new(),
        points: Vec::new(),
    };
    for (&frame, c) in &centres.by_index {
        match c {
            Ok(pixels) => {
                let t =
                    robot
                        .pose(frame, correction.as_ref())
                        .ok_or_else(|| Error::Degenerate {
                            stage: Cloud::KIND,
                            reason: format!("scan frame {frame} has no robot pose"),
                        })?;
                let spread = centres.spread_px2.get(&frame).map_or(&[][..], |s| &s[..]);
                let mut f = transform(frame, pixels, spread, &r.camera, &plane, &hand_eye, &t)?;
                f.joint_axes = robot.joint_axes(frame, correction.as_ref());
                cloud.points.push(f);
            }
            Err(e) => cloud.frames_without_stripe.push((frame, e.reason.clone())),
        }
    }
    Ok(cloud)
}
