//! θ0, X and Z in pose space, for robots whose encoder noise dwarfs the image noise.
//!
//! When the joint readings scatter more than the images can tolerate (0.005° of encoder noise
//! moves a camera 110 mm from the board by about 0.5 px, a hundred times the noise of a circle
//! centre), the one-stage model, which takes every reading as exact, would push that scatter
//! into the camera. Here the camera and each view's pose `A_i = T_C←W` come from the images
//! alone, with their covariance `V_i`; X, Z and the identifiable θ0 corrections then minimise
//!
//! ```text
//! Σ_i r_iᵀ (V_i + σ²·J_i·J_iᵀ)⁻¹ r_i,   r_i = A_i^chain ⊖ A_i,   A_i^chain = X⁻¹·T_i(q_i; θ0 + c)⁻¹·Z
//! ```
//!
//! where `J_i = ∂r_i/∂q_i` (per degree) carries the encoders' noise σ (degrees, the same on
//! every joint) into the view's pose. σ is estimated so that the weighted residuals have
//! their expected size (χ² = its degrees of freedom), and is 0 when the readings agree with
//! the images within the images' own noise. `⊖`: rotation `log(R_chain·R_iᵀ)` (rad, about
//! the camera axes) and translation difference (mm), the parametrisation of `V_i`.

use nalgebra::{DMatrix, Matrix6, Vector6};

use crate::geometry::Iso3;
use crate::kinematics::DhChain;
use crate::solve::lm::{self, Residuals};
use crate::solve::params::PoseParam;
use crate::{Error, Result};

/// The pose-space fit.
#[derive(Debug, Clone)]
pub struct Fit {
    pub hand_eye: Iso3,
    pub robot_world: Iso3,
    /// The corrections, degrees (0 where held).
    pub theta0_correction_deg: [f64; 6],
    /// Covariance of `[X rot, X t, Z rot, Z t, c_1 … c_6]` (rad, mm, degrees; zero rows and
    /// columns for held corrections).
    pub cov: DMatrix<f64>,
    /// The encoders' noise, degrees.
    pub encoder_sigma_deg: f64,
    /// χ² per degree of freedom with the readings taken as exact (σ = 0): about 1 when the
    /// corrected robot agrees with the images.
    pub exact_chi2_per_dof: f64,
}

/// Weak prior of each correction, degrees: it steadies the solve and decides nothing.
const PRIOR_SD_DEG: f64 = 0.1;

struct Problem<'a> {
    chain: &'a DhChain,
    joints: &'a [[f64; 6]],
    views: &'a [Iso3],
    xp: PoseParam,
    zp: PoseParam,
    /// L_i⁻¹ of C_i = L_i·L_iᵀ.
    whiten: Vec<Matrix6<f64>>,
    held: [bool; 6],
    params: Vec<usize>,
}

impl Problem<'_> {
    fn residual(&self, x: &[f64], i: usize, q: &[f64; 6]) -> Vector6<f64> {
        let xx = self.xp.pose(&x[..6]);
        let zz = self.zp.pose(&x[6..12]);
        let c = [x[12], x[13], x[14], x[15], x[16], x[17]];
        let t = self.chain.with_theta0_offsets(&c).pose_base_flange(q);
        let a = xx.inverse() * t.inverse() * zz;
        let v = &self.views[i];
        let dr = (a.rotation * v.rotation.inverse()).scaled_axis();
        let dt = a.translation.vector - v.translation.vector;
        Vector6::new(dr.x, dr.y, dr.z, dt.x, dt.y, dt.z)
    }

    /// ∂r_i/∂q_i, per degree.
    fn joint_jacobian(&self, x: &[f64], i: usize) -> Matrix6<f64> {
        let h = 1e-4;
        let mut jac = Matrix6::zeros();
        for k in 0..6 {
            let (mut qp, mut qm) = (self.joints[i], self.joints[i]);
            qp[k] += h;
            qm[k] -= h;
            let col = (self.residual(x, i, &qp) - self.residual(x, i, &qm)) / (2.0 * h);
            jac.set_column(k, &col);
        }
        jac
    }
}

impl Residuals for Problem<'_> {
    fn n_params(&self) -> usize {
        18
    }
    fn n_blocks(&self) -> usize {
        self.views.len() + 6
    }
    fn block_params(&self, b: usize) -> &[usize] {
        if b < self.views.len() {
            &self.params
        } else {
            &self.params[12 + b - self.views.len()..13 + b - self.views.len()]
        }
    }
    fn block_len(&self, b: usize) -> usize {
        if b < self.views.len() { 6 } else { 1 }
    }
    fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
        let n = self.views.len();
        if b >= n {
            let j = b - n;
            out[0] = if self.held[j] {
                0.0
            } else {
                x[12 + j] / PRIOR_SD_DEG
            };
            return;
        }
        let r = self.whiten[b] * self.residual(x, b, &self.joints[b]);
        out.copy_from_slice(r.as_slice());
    }
}

fn degenerate(reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage: "joint_refine",
        reason: reason.into(),
    }
}

/// χ² of the views at `x` with encoder noise `sigma`, and the whitening it implies.
fn weigh(jac: &[Matrix6<f64>], view_cov: &[Matrix6<f64>], sigma: f64) -> Option<Vec<Matrix6<f64>>> {
    jac.iter()
        .zip(view_cov)
        .map(|(j, v)| {
            let c = v + j * j.transpose() * (sigma * sigma);
            let l = c.cholesky()?.l();
            l.try_inverse()
        })
        .collect()
}

fn chi2(p: &Problem<'_>, x: &[f64], whiten: &[Matrix6<f64>]) -> f64 {
    (0..p.views.len())
        .map(|i| (whiten[i] * p.residual(x, i, &p.joints[i])).norm_squared())
        .sum()
}

/// Fits X, Z and the corrections not `held`, from the views' own poses `views` (A_i) with
/// their covariances `view_cov` (rotation about the camera axes, rad; translation, mm) and
/// each view's encoder readings `joints` through the written table `chain`.
pub fn fit(
    chain: &DhChain,
    joints: &[[f64; 6]],
    views: &[Iso3],
    view_cov: &[Matrix6<f64>],
    start: (Iso3, Iso3),
    held: [bool; 6],
) -> Result<Fit> {
    let n = views.len();
    if joints.len() != n || view_cov.len() != n {
        return Err(degenerate(format!(
            "{n} views, {} sets of readings, {} covariances",
            joints.len(),
            view_cov.len()
        )));
    }
    let (xp, xx) = PoseParam::new(&start.0);
    let (zp, zx) = PoseParam::new(&start.1);
    let mut x: Vec<f64> = xx.iter().chain(&zx).copied().collect();
    x.extend_from_slice(&[0.0; 6]);
    let mut fixed = vec![false; 18];
    fixed[12..18].copy_from_slice(&held);
    let n_free = fixed.iter().filter(|f| !**f).count();
    let dof = (6 * n).saturating_sub(n_free).max(1) as f64;
    let mut p = Problem {
        chain,
        joints,
        views,
        xp,
        zp,
        whiten: Vec::new(),
        held,
        params: (0..18).collect(),
    };
    let singular = || degenerate("the views' own covariances are singular");
    let mut sigma = 0.0;
    for _ in 0..5 {
        let jac: Vec<Matrix6<f64>> = (0..n).map(|i| p.joint_jacobian(&x, i)).collect();
        // σ such that χ² = dof (χ² falls as σ grows); 0 if the exact readings already fit.
        let exact = weigh(&jac, view_cov, 0.0).ok_or_else(singular)?;
        sigma = if chi2(&p, &x, &exact) <= dof {
            0.0
        } else {
            let (mut lo, mut hi) = (-7.0f64, 1.0f64);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                let w = weigh(&jac, view_cov, 10f64.powf(mid)).ok_or_else(singular)?;
                if chi2(&p, &x, &w) > dof {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            10f64.powf(0.5 * (lo + hi))
        };
        p.whiten = weigh(&jac, view_cov, sigma).ok_or_else(singular)?;
        let s = lm::solve(&p, &x, &fixed, &lm::Options::default())
            .map_err(|e| degenerate(format!("pose-space kinematic fit: {e:?}")))?;
        x = s.x;
    }
    let jac: Vec<Matrix6<f64>> = (0..n).map(|i| p.joint_jacobian(&x, i)).collect();
    let exact = weigh(&jac, view_cov, 0.0).ok_or_else(singular)?;
    let exact_chi2_per_dof = chi2(&p, &x, &exact) / dof;
    let cov = lm::covariance_at(&p, &x, &fixed)
        .map_err(|e| degenerate(format!("pose-space kinematic fit: {e:?} information")))?;
    Ok(Fit {
        hand_eye: p.xp.pose(&x[..6]),
        robot_world: p.zp.pose(&x[6..12]),
        theta0_correction_deg: std::array::from_fn(|j| x[12 + j]),
        cov,
        encoder_sigma_deg: sigma,
        exact_chi2_per_dof,
    })
}
