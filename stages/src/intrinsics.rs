//! Stage `intrinsics`: the camera from several views of the board.
//!
//! Zhang's closed form (PAMI 2000) from the views' homographies, with zero skew imposed as one
//! more linear constraint (our model has no skew), then Levenberg–Marquardt over the camera
//! (fu, fv, u0, v0 and the coefficients of the chosen distortion model) and every view's pose,
//! on the reprojection error of the circle centres. Circle observations are region centroids;
//! their perspective bias ([`robocal_core::centroid_bias`]) is predicted from the current estimate and
//! removed, and the problem solved again, until the correction settles.
//!
//! Covariance: `σ̂²·(JᵀJ)⁻¹` with σ̂² the a-posteriori variance of the residuals.

use nalgebra::{DMatrix, Matrix3, Point3, Vector2, Vector3};

use robocal_core::camera::{Camera, Distortion, Intrinsics};
use robocal_core::centroid_bias;
use robocal_core::geometry::{Iso3, so3_left_jacobian};
use robocal_core::observation::ViewObs;
use robocal_core::solve::homography::{homography, null_vector};
use robocal_core::solve::lm::{self, Residuals};
use robocal_core::solve::params::{
    CAMERA_LEN, DistortionModel, POSE_LEN, PoseParam, camera_fixed, camera_from, camera_params,
};
use robocal_core::solve::pose::{pose_from_homography, reprojection_rms};

use crate::stage::{Ctx, Stage};
use crate::vocab::{CameraEstimate, Views};
use crate::{Error, Result};

/// Parameters of `intrinsics`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "IntrinsicsParams")]
pub struct Params {
    /// Which distortion coefficients to estimate.
    pub distortion: DistortionModel,
    /// Correct the perspective bias of circle centroids.
    pub centroid_bias: bool,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            distortion: DistortionModel::K1K2P1P2,
            centroid_bias: true,
        }
    }
}

fn degenerate(reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage: IntrinsicsStage::KIND,
        reason: reason.into(),
    }
}

/// Zhang's closed form with zero skew: the camera matrix and each view's pose.
pub fn closed_form(views: &[ViewObs]) -> Result<(Intrinsics, Vec<Iso3>)> {
    if views.len() < 2 {
        return Err(degenerate(format!(
            "{} usable views; the closed form needs at least 2 (3 or more recommended)",
            views.len()
        )));
    }
    let hs: Vec<Matrix3<f64>> = views
        .iter()
        .map(|v| {
            homography(&v.world_mm, &v.pixel).ok_or_else(|| {
                degenerate(format!("pose {}: the board points are collinear", v.pose))
            })
        })
        .collect::<Result<_>>()?;
    // v_ij of Zhang's eq. (8), b = [B11, B12, B22, B13, B23, B33].
    let vij = |h: &Matrix3<f64>, i: usize, j: usize| {
        let (hi, hj) = (h.column(i), h.column(j));
        [
            hi[0] * hj[0],
            hi[0] * hj[1] + hi[1] * hj[0],
            hi[1] * hj[1],
            hi[2] * hj[0] + hi[0] * hj[2],
            hi[2] * hj[1] + hi[1] * hj[2],
            hi[2] * hj[2],
        ]
    };
    let mut a = DMatrix::zeros(2 * hs.len() + 1, 6);
    let mut row = 0;
    for h in &hs {
        let v12 = vij(h, 0, 1);
        let v11 = vij(h, 0, 0);
        let v22 = vij(h, 1, 1);
        for c in 0..6 {
            a[(row, c)] = v12[c];
            a[(row + 1, c)] = v11[c] - v22[c];
        }
        row += 2;
    }
    // Zero skew: B12 = 0, weighted like the other rows.
    let w = (0..row).map(|r| a.row(r).norm()).sum::<f64>() / row as f64;
    a[(row, 1)] = w;
    let (b, ratio) = null_vector(&a);
    if !(ratio < 0.2) {
        return Err(degenerate(
            "the views do not determine the camera (all board planes nearly parallel?)",
        ));
    }
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / den).sqrt();
    let u0 = -b13 * alpha * alpha / lambda;
    let k = Intrinsics {
        fu: alpha,
        fv: beta,
        u0,
        v0,
    };
    if ![alpha, beta, u0, v0].iter().all(|x| x.is_finite()) || alpha <= 0.0 || beta <= 0.0 {
        return Err(degenerate(
            "the closed form has no real solution (the views do not determine the camera)",
        ));
    }
    let km = Matrix3::new(alpha, 0.0, u0, 0.0, beta, v0, 0.0, 0.0, 1.0);
    let poses = hs
        .iter()
        .zip(views)
        .map(|(h, v)| {
            pose_from_homography(&km, h)
                .ok_or_else(|| degenerate(format!("pose {}: singular homography", v.pose)))
        })
        .collect::<Result<_>>()?;
    Ok((k, poses))
}

/// Bundle adjustment of the camera and every view's pose.
struct Bundle<'a> {
    views: &'a [ViewObs],
    obs: &'a [Vec<Vector2<f64>>],
    params: Vec<PoseParam>,
    /// Block b → (view, point).
    index: Vec<(usize, usize)>,
    block_params: Vec<[usize; CAMERA_LEN + POSE_LEN]>,
}

impl Bundle<'_> {
    /// The parameters a circle of view `v` reads: the camera, then the view's pose.
    fn block_params_of(v: usize) -> [usize; CAMERA_LEN + POSE_LEN] {
        std::array::from_fn(|i| {
            if i < CAMERA_LEN {
                i
            } else {
                CAMERA_LEN + POSE_LEN * v + (i - CAMERA_LEN)
            }
        })
    }
}

impl Residuals for Bundle<'_> {
    fn n_params(&self) -> usize {
        CAMERA_LEN + POSE_LEN * self.views.len()
    }
    fn n_blocks(&self) -> usize {
        self.index.len()
    }
    fn block_params(&self, b: usize) -> &[usize] {
        &self.block_params[b]
    }
    fn block_len(&self, _b: usize) -> usize {
        2
    }
    fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
        let (v, k) = self.index[b];
        let cam = camera_from(&x[..CAMERA_LEN]);
        let o = CAMERA_LEN + POSE_LEN * v;
        let pose = self.params[v].pose(&x[o..o + POSE_LEN]);
        let w = self.views[v].world_mm[k];
        let q = cam
            .project(&(pose * Point3::new(w.x, w.y, 0.0)))
            .unwrap_or(Vector2::new(f64::NAN, f64::NAN));
        let m = self.obs[v][k];
        out[0] = q.x - m.x;
        out[1] = q.y - m.y;
    }
    /// In closed form ([`robocal_core::camera::project_with_jacobian`]): the point is
    /// `p = exp(δr)·R0·w + t`, so `∂p/∂t = I` and `∂p/∂δr = −[p − t]×·J_l(δr)`.
    fn eval_jacobian(&self, b: usize, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> bool {
        let (v, k) = self.index[b];
        let o = CAMERA_LEN + POSE_LEN * v;
        let pose = self.params[v].pose(&x[o..o + POSE_LEN]);
        let w = self.views[v].world_mm[k];
        let p = (pose * Point3::new(w.x, w.y, 0.0)).coords;
        let mut c = [0.0; CAMERA_LEN];
        c.copy_from_slice(&x[..CAMERA_LEN]);
        let Some((q, dc, dp)) = robocal_core::camera::project_with_jacobian(&c, &p) else {
            return false;
        };
        let m = self.obs[v][k];
        r[0] = q[0] - m.x;
        r[1] = q[1] - m.y;
        let rotated = p - pose.translation.vector;
        let dr =
            -rotated.cross_matrix() * so3_left_jacobian(&Vector3::new(x[o], x[o + 1], x[o + 2]));
        for i in 0..2 {
            for (kk, d) in dc[i].iter().enumerate() {
                jac[kk * 2 + i] = *d;
            }
            for l in 0..3 {
                jac[(CAMERA_LEN + l) * 2 + i] = (0..3).map(|j| dp[i][j] * dr[(j, l)]).sum();
                jac[(CAMERA_LEN + 3 + l) * 2 + i] = dp[i][l];
            }
        }
        true
    }
    fn step(&self, j: usize, xj: f64) -> f64 {
        // Distortion coefficients act on r² ≈ 0.1: a fixed small step.
        if (4..CAMERA_LEN).contains(&j) {
            1e-7
        } else {
            1e-6 * xj.abs().max(1.0)
        }
    }
}

/// Calibrates the camera from views of the board.
pub fn estimate(views: &[ViewObs], params: &Params) -> Result<CameraEstimate> {
    let (k0, poses0) = closed_form(views)?;
    let mut camera = Camera {
        intrinsics: k0,
        distortion: Distortion::default(),
    };
    let mut poses = poses0;
    let mut obs: Vec<Vec<Vector2<f64>>> = views.iter().map(|v| v.pixel.clone()).collect();
    let mut index = Vec::new();
    let mut block_params = Vec::new();
    for (v, view) in views.iter().enumerate() {
        for k in 0..view.world_mm.len() {
            index.push((v, k));
            block_params.push(Bundle::block_params_of(v));
        }
    }
    // Without circle radii there is no bias to predict: one round.
    let rounds = if params.centroid_bias && views.iter().any(|v| !v.radius_mm.is_empty()) {
        4
    } else {
        1
    };
    let mut solution = None;
    for round in 0..rounds {
        if round > 0 {
            // Remove the centroid bias predicted by the current estimate.
            for (v, view) in views.iter().enumerate() {
                centroid_bias::correct_view(&camera, &poses[v], view, &mut obs[v]);
            }
        }
        let mut x0 = camera_params(&camera).to_vec();
        let mut pp = Vec::new();
        for p in &poses {
            let (param, x) = PoseParam::new(p);
            pp.push(param);
            x0.extend_from_slice(&x);
        }
        let mut fixed = vec![false; x0.len()];
        fixed[..CAMERA_LEN].copy_from_slice(&camera_fixed(params.distortion));
        let problem = Bundle {
            views,
            obs: &obs,
            params: pp,
            index: index.clone(),
            block_params: block_params.clone(),
        };
        let opts = lm::Options::for_round(round + 1 == rounds);
        let sol = lm::solve(&problem, &x0, &fixed, &opts).map_err(|e| {
            degenerate(format!(
                "the camera is not determined by these views ({e:?}); add views with more tilt"
            ))
        })?;
        camera = camera_from(&sol.x[..CAMERA_LEN]);
        poses = (0..views.len())
            .map(|v| {
                let o = CAMERA_LEN + POSE_LEN * v;
                problem.params[v].pose(&sol.x[o..o + POSE_LEN])
            })
            .collect();
        solution = Some((sol, problem.n_params()));
    }
    let (sol, n) = solution.ok_or_else(|| degenerate("no solve ran"))?;
    let cov = sol
        .covariance_unit(n)
        .ok_or_else(|| degenerate("singular information matrix"))?;
    let s2 = sol.variance_factor();
    let mut camera_sd = [0.0; CAMERA_LEN];
    for (j, sd) in camera_sd.iter_mut().enumerate() {
        *sd = (cov[(j, j)] * s2).max(0.0).sqrt();
    }
    let (view_rms_px, rms_px) = reprojection_rms(&camera, &poses, views, &obs);
    Ok(CameraEstimate {
        camera,
        camera_sd,
        poses,
        view_rms_px,
        rms_px,
        corrected: obs,
    })
}

crate::inputs! {
    /// Input of `intrinsics`: the identified board views.
    pub struct Inputs<'a> {
        pub views: &'a Views,
    }
}

crate::outputs! {
    /// Output of `intrinsics`: the camera from the views alone.
    pub struct Outputs {
        pub camera: CameraEstimate,
    }
}

/// Stage `intrinsics`.
pub struct IntrinsicsStage;

impl Stage for IntrinsicsStage {
    const KIND: &'static str = "intrinsics";
    const SUMMARY: &'static str =
        "Zhang's closed form, then Levenberg–Marquardt over the camera and the views' poses";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(_ctx: &Ctx<'_>, params: &Params, i: Inputs<'_>) -> Result<Outputs> {
        Ok(Outputs {
            camera: estimate(&i.views.views, params)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use robocal_core::geometry::iso_from_rotvec;

    #[test]
    fn bundle_jacobian_agrees_with_central_differences() {
        // Two tilted views of a 4 × 3 grid, at parameters away from the reference rotations
        // (δr ≠ 0, where the left Jacobian is not I) and with distortion.
        let grid: Vec<Vector2<f64>> = (0..12)
            .map(|k| Vector2::new((k % 4) as f64 * 50.0 - 75.0, (k / 4) as f64 * 50.0 - 50.0))
            .collect();
        let poses = [
            iso_from_rotvec(Vector3::new(0.3, -0.2, 0.1), Vector3::new(5.0, -3.0, 300.0)),
            iso_from_rotvec(
                Vector3::new(-0.25, 0.35, -0.05),
                Vector3::new(-8.0, 4.0, 350.0),
            ),
        ];
        let views: Vec<ViewObs> = (0..2)
            .map(|pose| ViewObs {
                pose,
                world_mm: grid.clone(),
                pixel: grid
                    .iter()
                    .map(|g| Vector2::new(g.x + 320.0, g.y + 240.0))
                    .collect(),
                radius_mm: Vec::new(),
            })
            .collect();
        let obs: Vec<Vec<Vector2<f64>>> = views.iter().map(|v| v.pixel.clone()).collect();
        let mut x = vec![1200.0, 1180.0, 330.0, 250.0, -0.2, 0.05, 1e-3, -2e-3];
        let mut params = Vec::new();
        for (p, dr) in poses
            .iter()
            .zip([[0.02, -0.01, 0.015], [-0.03, 0.02, 0.01]])
        {
            let (param, x0) = PoseParam::new(p);
            params.push(param);
            x.extend_from_slice(&dr);
            x.extend_from_slice(&x0[3..]);
        }
        let index: Vec<(usize, usize)> =
            (0..2).flat_map(|v| (0..12).map(move |k| (v, k))).collect();
        let block_params = index
            .iter()
            .map(|&(v, _)| Bundle::block_params_of(v))
            .collect();
        let bundle = Bundle {
            views: &views,
            obs: &obs,
            params,
            index,
            block_params,
        };
        // Central differences at the solver's steps are exact to ~1e-8 of a column's largest
        // entry (truncation O(h²), round-off ε·|r|/h); a wrong derivative is off by O(1).
        let worst = lm::jacobian_discrepancy(&bundle, &x);
        assert!(worst < 1e-6, "discrepancy {worst:e}");
        assert!(worst > 0.0, "the exact Jacobian was not used");
    }
}
