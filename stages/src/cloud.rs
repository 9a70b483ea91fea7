//! Stage `cloud`: scan stripe points to the robot base frame (SESSION_FORMAT.md, "Scan
//! points"): a stripe pixel's ray through its undistorted normalised point meets the laser
//! plane in `p_c`, and `p_b = T_i·X·p_c`.

use nalgebra::{Point3, Vector2, Vector3};

use crate::Result;
use crate::camera::Camera;
use crate::geometry::Iso3;
use crate::laser_plane::intersect;

/// Points of one scan frame.
#[derive(Debug, Clone)]
pub struct FramePoints {
    pub frame: usize,
    /// In the base frame, mm.
    pub base_mm: Vec<Point3<f64>>,
    /// The stripe pixel of each point.
    pub pixels: Vec<Vector2<f64>>,
    /// T_B←C of the frame (T_i·X).
    pub pose_base_cam: Iso3,
    /// Where the camera was (base frame, mm) and the laser plane's normal in the base frame:
    /// the geometry of every point of this frame.
    pub camera_base_mm: Point3<f64>,
    pub sheet_normal_base: Vector3<f64>,
    /// The robot's joint axes at the frame's readings (base frame; axis, origin in mm), as
    /// [`crate::kinematics::DhChain::joint_axes`] gives them: how the frame's points move with
    /// its encoder readings. `None` when the session gives flange poses, not readings.
    pub joint_axes: Option<[(Vector3<f64>, Vector3<f64>); 6]>,
}

/// Maps one frame's stripe pixels to the base frame.
pub fn transform(
    frame: usize,
    pixels: &[Vector2<f64>],
    camera: &Camera,
    normal: &Vector3<f64>,
    d_mm: f64,
    hand_eye: &Iso3,
    pose_base_flange: &Iso3,
) -> Result<FramePoints> {
    let t = pose_base_flange * hand_eye;
    let mut base_mm = Vec::with_capacity(pixels.len());
    let mut kept = Vec::with_capacity(pixels.len());
    for &q in pixels {
        if let Some(p_c) = intersect(camera, normal, d_mm, q)? {
            base_mm.push(t * p_c);
            kept.push(q);
        }
    }
    Ok(FramePoints {
        frame,
        base_mm,
        pixels: kept,
        pose_base_cam: t,
        camera_base_mm: t * Point3::origin(),
        sheet_normal_base: t.rotation * normal,
        joint_axes: None,
    })
}

/// Parameters of `cloud`.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "CloudParams")]
pub struct Params {}

/// Stage `cloud`.
pub struct Cloud;

/// Input of `cloud`: one scan frame's stripe centres and the calibration.
pub struct Input<'a> {
    pub frame: usize,
    pub pixels: &'a [Vector2<f64>],
    pub camera: &'a Camera,
    pub normal: &'a Vector3<f64>,
    pub d_mm: f64,
    pub hand_eye: &'a Iso3,
    pub pose_base_flange: &'a Iso3,
}

impl crate::stage::Stage for Cloud {
    const KIND: &'static str = "cloud";
    type Params = Params;
    type Input<'a> = Input<'a>;
    type Output = FramePoints;
    fn run(_params: &Params, i: Input<'_>) -> Result<FramePoints> {
        transform(
            i.frame,
            i.pixels,
            i.camera,
            i.normal,
            i.d_mm,
            i.hand_eye,
            i.pose_base_flange,
        )
    }
}

pub const INFO: crate::stage::KindInfo = crate::stage::KindInfo {
    kind: "cloud",
    summary: "scan stripe points → rays → laser plane → base frame",
    inputs: &[
        crate::stage::port("centres", "StripeCentres"),
        crate::stage::port("calibration", "Calibration"),
        crate::stage::port("robot", "RobotPoses"),
    ],
    outputs: &[crate::stage::port("points", "PointCloud")],
    check: crate::stage::check::<Params>,
    schema: crate::stage::schema::<Params>,
    run: node,
};

fn node(
    _ctx: &crate::flow::Ctx<'_>,
    params: &serde_json::Value,
    inputs: &crate::flow::Inputs<'_>,
) -> Result<Vec<crate::flow::Value>> {
    use crate::flow::Value;
    let params: Params = crate::stage::params(params)?;
    Ok(vec![Value::PointCloud(std::sync::Arc::new(points(
        inputs.get("centres", Value::as_stripe_centres)?,
        inputs.get("calibration", Value::as_calibration)?,
        inputs.get("robot", Value::as_robot_poses)?,
        &params,
    )?))])
}

/// The scan's points: every frame's stripe centres through the calibration and the frame's
/// robot pose; frames without a stripe are listed with the reason.
pub fn points(
    centres: &crate::flow::StripeCentres,
    calibration: &crate::calibrate::Calibration,
    robot: &crate::flow::RobotPoses,
    params: &Params,
) -> Result<crate::flow::PointCloud> {
    let r = &calibration.refined;
    let missing = |what: &str| crate::Error::Degenerate {
        stage: "cloud",
        reason: format!("the calibration has no {what}: the scan cannot be measured"),
    };
    let (normal, d_mm) = r.plane.ok_or_else(|| missing("laser plane"))?;
    let hand_eye = r.hand_eye.ok_or_else(|| missing("hand–eye transform"))?;
    // The scan goes through the corrected kinematics when the calibration estimated θ0.
    let correction = r.kinematics.as_ref().map(|k| k.theta0_model_deg());
    let mut cloud = crate::flow::PointCloud {
        frames: centres.by_index.len(),
        frames_without_stripe: Vec::new(),
        points: Vec::new(),
    };
    for (&frame, c) in &centres.by_index {
        match c {
            Ok(pixels) => {
                let t = robot.pose(frame, correction.as_ref()).ok_or_else(|| {
                    crate::Error::Degenerate {
                        stage: "cloud",
                        reason: format!("scan frame {frame} has no robot pose"),
                    }
                })?;
                let mut f = <Cloud as crate::stage::Stage>::run(
                    params,
                    Input {
                        frame,
                        pixels,
                        camera: &r.camera,
                        normal: &normal,
                        d_mm,
                        hand_eye: &hand_eye,
                        pose_base_flange: &t,
                    },
                )?;
                f.joint_axes = robot.joint_axes(frame, correction.as_ref());
                cloud.points.push(f);
            }
            Err(e) => cloud.frames_without_stripe.push((frame, e.clone())),
        }
    }
    Ok(cloud)
}
/// A scan point as observed: its stripe pixel and its frame's T_B←H.
#[derive(Debug, Clone, Copy)]
pub struct Observed {
    pub pixel: Vector2<f64>,
    pub pose_base_flange: Iso3,
}

/// Length of the calibration vector θ the scan depends on: camera (8), X (6: rotation
/// perturbation about the axes of H, radians; translation offset, mm), plane (a, b tangent
/// tilts, radians; d, mm).
pub const THETA_LEN: usize = 17;

/// Finite-difference steps for θ.
pub const THETA_STEPS: [f64; THETA_LEN] = [
    1e-4, 1e-4, 1e-4, 1e-4, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-7, 1e-5, 1e-5, 1e-5, 1e-7, 1e-7,
    1e-5,
];

/// The covariance of θ out of a joint covariance whose camera block starts at 0, X at
/// `x_index` and the plane `[a, b, d]` at `plane_index`.
pub fn theta_covariance(
    full: &nalgebra::DMatrix<f64>,
    x_index: usize,
    plane_index: usize,
) -> nalgebra::DMatrix<f64> {
    let idx: Vec<usize> = (0..8)
        .chain(x_index..x_index + 6)
        .chain(plane_index..plane_index + 3)
        .collect();
    nalgebra::DMatrix::from_fn(THETA_LEN, THETA_LEN, |a, b| full[(idx[a], idx[b])])
}

/// θ at a calibration (zero perturbations of X and of the normal).
pub fn theta(camera: &Camera, d_mm: f64) -> [f64; THETA_LEN] {
    let c = crate::solve::params::camera_params(camera);
    let mut t = [0.0; THETA_LEN];
    t[..8].copy_from_slice(&c);
    t[16] = d_mm;
    t
}

/// The observations' pixels undistorted at the camera of θ (`None` where that fails): what
/// [`points_at`] starts from when θ's camera is near, and uses as is when it is the same.
#[derive(Debug, Clone)]
pub struct RayBase {
    pub camera: [f64; 8],
    pub normalised: Vec<Option<Vector2<f64>>>,
}

impl RayBase {
    pub fn new(obs: &[Observed], theta: &[f64]) -> Self {
        let cam = crate::solve::params::camera_from(&theta[..8]);
        let mut camera = [0.0; 8];
        camera.copy_from_slice(&theta[..8]);
        Self {
            camera,
            normalised: obs
                .iter()
                .map(|o| cam.pixel_to_normalised(o.pixel).ok())
                .collect(),
        }
    }
}

/// Whether two poses are the same values, bit for bit.
fn same_pose(a: &Iso3, b: &Iso3) -> bool {
    let values = |p: &Iso3| {
        let (q, t) = (p.rotation.coords, p.translation.vector);
        [q.x, q.y, q.z, q.w, t.x, t.y, t.z]
    };
    crate::solve::same_bits(&values(a), &values(b))
}

/// The base-frame points of `obs` for calibration θ around X = `hand_eye` and the normal of
/// `normal` (NaN where a ray misses the plane). With `base` (of the same `obs`), rays at its
/// camera are taken from it, and others are undistorted starting from it.
pub fn points_at(
    obs: &[Observed],
    hand_eye: &Iso3,
    normal: &crate::solve::params::NormalParam,
    theta: &[f64],
    base: Option<&RayBase>,
) -> Vec<Point3<f64>> {
    let cam = crate::solve::params::camera_from(&theta[..8]);
    let x = Iso3::from_parts(
        (hand_eye.translation.vector + Vector3::new(theta[11], theta[12], theta[13])).into(),
        nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(theta[8], theta[9], theta[10]))
            * hand_eye.rotation,
    );
    let n = normal.normal(Vector2::new(theta[14], theta[15]));
    let same_camera = base.is_some_and(|b| b.camera[..] == theta[..8]);
    let nan = Point3::new(f64::NAN, f64::NAN, f64::NAN);
    // A scan frame's points share its flange pose: `pose · X` once per frame, not per point
    // (the same product of the same values, so the same points to the bit).
    let mut frame: Option<(&Iso3, Iso3)> = None;
    obs.iter()
        .enumerate()
        .map(|(k, o)| {
            let start = base.and_then(|b| b.normalised.get(k).copied().flatten());
            let nrm = match start {
                Some(s) if same_camera => Some(s),
                Some(s) => {
                    let d = cam.pixel_to_distorted(o.pixel);
                    cam.distortion.undistort_from(d, s).ok()
                }
                None if base.is_some() => None,
                None => cam.pixel_to_normalised(o.pixel).ok(),
            };
            let ray = nrm.map(|m| Vector3::new(m.x, m.y, 1.0));
            match ray.and_then(|r| crate::laser_plane::intersect_ray(&n, theta[16], &r)) {
                Some(p) => {
                    let base_cam = match frame {
                        Some((pose, t)) if same_pose(pose, &o.pose_base_flange) => t,
                        _ => {
                            let t = o.pose_base_flange * x;
                            frame = Some((&o.pose_base_flange, t));
                            t
                        }
                    };
                    base_cam * p
                }
                None => nan,
            }
        })
        .collect()
}
