//! One view's board pose seen by a known camera, and the reprojection of views.
//!
//! The start is the paper's eq. 13–14: with `H = [h1 h2 h3]` the homography from the board
//! plane to the image, `r1 = λ·K⁻¹h1`, `r2 = λ·K⁻¹h2`, `r3 = r1 × r2`, `t = λ·K⁻¹h3`,
//! `λ = 1/|K⁻¹h1|`, the sign chosen so that the board is in front of the camera (`t_z > 0`),
//! and `[r1 r2 r3]` replaced by the nearest rotation (SVD). When the camera is known, the
//! homography is taken in undistorted normalised coordinates (`K = I`), then the pose is refined
//! by Levenberg–Marquardt on the reprojection error.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2};

use crate::camera::Camera;
use crate::geometry::{Iso3, nearest_rotation};
use crate::observation::ViewObs;
use crate::solve::homography::homography;
use crate::solve::lm::{self, Residuals};
use crate::solve::params::{POSE_LEN, PoseParam};
use crate::{Error, Result};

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
