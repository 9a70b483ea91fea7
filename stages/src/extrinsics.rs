//! Stage `extrinsics`: each view's board pose `A_i = T_C←W` from its circle centres.
//!
//! The start is the paper's eq. 13–14: with `H = [h1 h2 h3]` the homography from the board
//! plane to the image, `r1 = λ·K⁻¹h1`, `r2 = λ·K⁻¹h2`, `r3 = r1 × r2`, `t = λ·K⁻¹h3`,
//! `λ = 1/|K⁻¹h1|`, the sign chosen so that the board is in front of the camera (`t_z > 0`),
//! and `[r1 r2 r3]` replaced by the nearest rotation (SVD). When the camera is known, the
//! homography is taken in undistorted normalised coordinates (`K = I`), then the pose is refined
//! by Levenberg–Marquardt on the reprojection error.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};

use crate::camera::Camera;
use crate::geometry::Iso3;
use crate::solve::homography::homography;
use crate::solve::lm::{self, Residuals};
use crate::solve::params::{POSE_LEN, PoseParam};
use crate::{Error, Result};

/// Board points of one view: board-plane coordinates (mm, z = 0) and observed pixels.
#[derive(Debug, Clone, Default)]
pub struct ViewObs {
    /// The pose index in poses.csv.
    pub pose: usize,
    pub world_mm: Vec<Vector2<f64>>,
    /// Observed centroids, pixels.
    pub pixel: Vec<Vector2<f64>>,
    /// Radius of each circle (mm), for the centroid bias correction; empty for point targets
    /// (corners), which have no bias.
    pub radius_mm: Vec<f64>,
}

/// The nearest rotation to a 3 × 3 matrix (polar decomposition by SVD, det = +1).
// `svd(true, true)` always returns U and Vᵀ: the expects cannot fire.
#[allow(clippy::expect_used)]
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.expect("U"), svd.v_t.expect("Vᵀ"));
    let d = (u * vt).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt
}

/// Pose from a board-to-image homography and the camera matrix (paper eq. 13–14).
pub fn pose_from_homography(k: &Matrix3<f64>, h: &Matrix3<f64>) -> Option<Iso3> {
    let kinv = k.try_inverse()?;
    let h1 = kinv * h.column(0);
    let h2 = kinv * h.column(1);
    let h3 = kinv * h.column(2);
    let mut lambda = 1.0 / h1.norm();
    if h3.z * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1 = h1 * lambda;
    let r2 = h2 * lambda;
    let r3 = r1.cross(&r2);
    let r = nearest_rotation(&Matrix3::from_columns(&[r1, r2, r3]));
    let t = h3 * lambda;
    Some(Iso3::from_parts(
        t.into(),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    ))
}

struct PoseProblem<'a> {
    camera: &'a Camera,
    view: &'a ViewObs,
    param: PoseParam,
    idx: [usize; POSE_LEN],
}

impl Residuals for PoseProblem<'_> {
    fn n_params(&self) -> usize {
        POSE_LEN
    }
    fn n_blocks(&self) -> usize {
        self.view.world_mm.len()
    }
    fn block_params(&self, _b: usize) -> &[usize] {
        &self.idx
    }
    fn block_len(&self, _b: usize) -> usize {
        2
    }
    fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
        let pose = self.param.pose(x);
        let w = self.view.world_mm[b];
        let p = pose * nalgebra::Point3::new(w.x, w.y, 0.0);
        let q = self
            .camera
            .project(&p)
            .unwrap_or(Vector2::new(f64::NAN, f64::NAN));
        out[0] = q.x - self.view.pixel[b].x;
        out[1] = q.y - self.view.pixel[b].y;
    }
}

/// The pose of one view seen by a known camera: homography start, then refinement.
pub fn estimate(camera: &Camera, view: &ViewObs) -> Result<Iso3> {
    let degenerate = |reason: String| Error::Degenerate {
        stage: "extrinsics",
        reason: format!("pose {}: {reason}", view.pose),
    };
    if view.world_mm.len() < 4 {
        return Err(degenerate(format!(
            "{} board points; a pose needs at least 4",
            view.world_mm.len()
        )));
    }
    let norm: Vec<Vector2<f64>> = view
        .pixel
        .iter()
        .map(|&p| camera.pixel_to_normalised(p))
        .collect::<Result<_>>()?;
    let h = homography(&view.world_mm, &norm)
        .ok_or_else(|| degenerate("the board points are collinear".into()))?;
    let start = pose_from_homography(&Matrix3::identity(), &h)
        .ok_or_else(|| degenerate("singular homography".into()))?;
    let (param, x0) = PoseParam::new(&start);
    let problem = PoseProblem {
        camera,
        view,
        param,
        idx: [0, 1, 2, 3, 4, 5],
    };
    let sol = lm::solve(&problem, &x0, &[false; POSE_LEN], &lm::Options::default())
        .map_err(|e| degenerate(format!("pose refinement failed: {e:?}")))?;
    Ok(param.pose(&sol.x))
}

/// Parameters of `extrinsics`.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "ExtrinsicsParams")]
pub struct Params {}

/// Stage `extrinsics`.
pub struct Extrinsics;

/// Input of `extrinsics`: the camera and the views (observations already bias-corrected).
pub struct Input<'a> {
    pub camera: &'a Camera,
    pub views: &'a [ViewObs],
}

impl crate::stage::Stage for Extrinsics {
    const KIND: &'static str = "extrinsics";
    type Params = Params;
    type Input<'a> = Input<'a>;
    /// A_i = T_C←W of every view.
    type Output = Vec<Iso3>;
    fn run(_params: &Params, input: Input<'_>) -> Result<Vec<Iso3>> {
        input
            .views
            .iter()
            .map(|v| estimate(input.camera, v))
            .collect()
    }
}

pub const INFO: crate::stage::KindInfo = crate::stage::KindInfo {
    kind: "extrinsics",
    summary: "each view's board pose from its homography (paper eq. 13–14), refined, on the bias-corrected centres",
    inputs: &[
        crate::stage::port("camera", "Camera"),
        crate::stage::port("views", "Views"),
    ],
    outputs: &[crate::stage::port("poses", "Poses")],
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
    let camera = inputs.get("camera", Value::as_camera)?;
    let views = inputs.get("views", Value::as_views)?;
    Ok(vec![Value::Poses(std::sync::Arc::new(crate::flow::Poses(
        own_poses(camera, &views.views, &params)?,
    )))])
}

/// Each view's own A_i from the camera alone, on its perspective-bias-corrected centres.
pub fn own_poses(
    camera: &crate::intrinsics::Estimate,
    views: &[ViewObs],
    params: &Params,
) -> Result<Vec<Iso3>> {
    let corrected: Vec<ViewObs> = views
        .iter()
        .zip(&camera.corrected)
        .map(|(v, c)| ViewObs {
            pixel: c.clone(),
            radius_mm: Vec::new(),
            ..v.clone()
        })
        .collect();
    <Extrinsics as crate::stage::Stage>::run(
        params,
        Input {
            camera: &camera.camera,
            views: &corrected,
        },
    )
}
/// Reprojection RMS (of the 2-D distance) of every view and over all views, pixels, for
/// observations `obs` (one list per view, as the views' points).
pub fn reprojection_rms(
    camera: &Camera,
    poses: &[Iso3],
    views: &[ViewObs],
    obs: &[Vec<Vector2<f64>>],
) -> (Vec<f64>, f64) {
    let mut per_view = Vec::with_capacity(views.len());
    let (mut total, mut count) = (0.0, 0usize);
    for ((view, pose), o) in views.iter().zip(poses).zip(obs) {
        let ssr: f64 = view
            .world_mm
            .iter()
            .zip(o)
            .map(|(w, m)| {
                camera
                    .project(&(pose * nalgebra::Point3::new(w.x, w.y, 0.0)))
                    .map_or(f64::NAN, |q| (q - m).norm_squared())
            })
            .sum();
        total += ssr;
        count += view.world_mm.len();
        per_view.push((ssr / view.world_mm.len().max(1) as f64).sqrt());
    }
    (per_view, (total / count.max(1) as f64).sqrt())
}
