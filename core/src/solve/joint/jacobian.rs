//! The joint problem's residuals and their exact Jacobian, as the solver asks for them
//! ([`Residuals`]), and the checks that the Jacobian is the model's.

use nalgebra::{Point3, Vector2, Vector3};

use super::problem::{
    D, Kind, Problem, SEED_CAM, SEED_OMEGA, SEED_PLANE, SEED_TAU, StripeLine, build, camera_slot,
    stripe_residual_dual, stripe_residual_on,
};
use super::{Observations, Params, Start};
use crate::Result;
use crate::camera;
use crate::dual::{Real, v3};
use crate::solve::lm::{self, Residuals};
use crate::solve::params::{CAMERA_LEN, camera_from, camera_params};

impl Residuals for Problem<'_> {
    fn n_params(&self) -> usize {
        self.layout.len()
    }
    fn n_blocks(&self) -> usize {
        self.blocks.len()
    }
    fn block_params(&self, b: usize) -> &[usize] {
        &self.block_params[b]
    }
    fn block_len(&self, b: usize) -> usize {
        if self.blocks[b].2 == Kind::Circle {
            2
        } else {
            1
        }
    }
    fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
        let (v, k, kind) = self.blocks[b];
        if let Kind::Prior(j) = kind {
            out[0] = x[self.layout.kin() + j] / self.theta0_prior_sd_deg;
            return;
        }
        let cam = camera_from(&x[..CAMERA_LEN]);
        if kind == Kind::Stripe {
            let q = self.obs.stripes[v][k];
            let Some(nrm) = self.stripe_point(&cam, x, v, k) else {
                out[0] = f64::NAN;
                return;
            };
            let ray = Vector3::new(nrm.x, nrm.y, 1.0);
            // `stripe_residual_of_ray`, its line kept for the view.
            let pose_key = self.pose_key(x, v);
            let make = || StripeLine::of_view(&self.pose_at(&pose_key, x, v), &self.plane(x));
            let params = camera_params(&cam);
            let r = self.line_in(&self.stripe_line_value[v], &pose_key, x, make, |line| {
                stripe_residual_on(&params, line, q, v3::c(&ray))
            });
            out[0] = r.unwrap_or(f64::NAN) / self.sigma_stripe;
        } else {
            let pose = self.pose(x, v);
            let w = self.obs.views[v].world_mm[k];
            let q = cam
                .project(&(pose * Point3::new(w.x, w.y, 0.0)))
                .unwrap_or(Vector2::new(f64::NAN, f64::NAN));
            let m = self.circles[v][k];
            out[0] = (q.x - m.x) / self.sigma_circle;
            out[1] = (q.y - m.y) / self.sigma_circle;
        }
    }
    fn step(&self, j: usize, xj: f64) -> f64 {
        if (4..CAMERA_LEN).contains(&j) {
            1e-7
        } else {
            1e-6 * xj.abs().max(1.0)
        }
    }

    /// The residuals and their exact derivatives: the model on dual numbers, seeded by the
    /// camera, the view's pose perturbation and the plane ([`SEEDS`]), then the chain rule
    /// through the view's [`PoseJacobian`]. One evaluation of the block where forward
    /// differences took one per parameter (24 for a stripe point).
    fn eval_jacobian(&self, b: usize, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> bool {
        let (v, k, kind) = self.blocks[b];
        if let Kind::Prior(j) = kind {
            r[0] = x[self.layout.kin() + j] / self.theta0_prior_sd_deg;
            jac[0] = 1.0 / self.theta0_prior_sd_deg;
            return true;
        }
        let cam = camera_from(&x[..CAMERA_LEN]);
        let omega: [D; 3] = std::array::from_fn(|i| D::var(0.0, SEED_OMEGA + i));
        let tau: [D; 3] = std::array::from_fn(|i| D::var(0.0, SEED_TAU + i));
        // A point (or direction, without τ) of the camera frame under the perturbation δ.
        let moved = |p: &Vector3<f64>, with_tau: bool| {
            let p = v3::c::<D>(p);
            let q = v3::add(p, v3::cross(omega, p));
            if with_tau { v3::add(q, tau) } else { q }
        };
        // The pose's key, built once for every cache the block asks.
        let pose_key = self.pose_key(x, v);
        let pose = || self.with_pose_jacobian(&pose_key, x, v, |pj| pj.pose);
        // The block's residuals (one or two) before whitening.
        let (values, sigma): (Option<([D; 2], usize)>, f64) = if kind == Kind::Circle {
            let w = self.obs.views[v].world_mm[k];
            let p = (pose() * Point3::new(w.x, w.y, 0.0)).coords;
            let m = self.circles[v][k];
            let mut c = [0.0; CAMERA_LEN];
            c.copy_from_slice(&x[..CAMERA_LEN]);
            // The pixel's derivatives in closed form, by the camera and by the point; the
            // point moves by δ as p + ω × p + τ, so ∂p/∂ω = −[p]× and ∂p/∂τ = I.
            let q = camera::project_with_jacobian(&c, &p).map(|(q, dc, dp)| {
                let dp_domega = -p.cross_matrix();
                let residual = |i: usize, observed: f64| D {
                    v: q[i] - observed,
                    d: std::array::from_fn(|s| match s {
                        SEED_CAM..SEED_OMEGA => dc[i][s - SEED_CAM],
                        SEED_OMEGA..SEED_TAU => (0..3)
                            .map(|j| dp[i][j] * dp_domega[(j, s - SEED_OMEGA)])
                            .sum(),
                        SEED_TAU..SEED_PLANE => dp[i][s - SEED_TAU],
                        _ => 0.0,
                    }),
                };
                ([residual(0, m.x), residual(1, m.y)], 2)
            });
            (q, self.sigma_circle)
        } else {
            let value = self.stripe_dual(&pose_key, x, v, k, || {
                let q = self.obs.stripes[v][k];
                let mut key = [0.0; CAMERA_LEN];
                key.copy_from_slice(&x[..CAMERA_LEN]);
                let nrm = self.stripe_point(&cam, x, v, k);
                nrm.filter(|n| n.x.is_finite()).and_then(|nrm| {
                    // The ray's derivative by the camera, from the undistortion's implicit
                    // equation distort(n; k) = ((q − c)/f): one Newton step from the solution
                    // (its value stays the solution), the equation's derivatives in closed
                    // form; they are the camera's slots alone.
                    let j_inv = cam.distortion.jacobian(nrm).try_inverse()?;
                    let de = camera::undistortion_jacobian(&key, q, nrm);
                    let ray_xy: [D; 2] = std::array::from_fn(|i| D {
                        v: nrm[i],
                        d: std::array::from_fn(|s| {
                            -(j_inv[(i, 0)] * camera_slot(&de[0], s)
                                + j_inv[(i, 1)] * camera_slot(&de[1], s))
                        }),
                    });
                    let ray = [ray_xy[0], ray_xy[1], D::c(1.0)];
                    let make = || {
                        let o = self.layout.plane();
                        let ab = [D::var(x[o], SEED_PLANE), D::var(x[o + 1], SEED_PLANE + 1)];
                        let normal = self.np.normal_model(ab[0], ab[1]);
                        let d_mm = D::var(x[o + 2], SEED_PLANE + 2);
                        let pose = pose();
                        let m = moved(&(pose.rotation * Vector3::z()), false);
                        let t = moved(&pose.translation.vector, true);
                        StripeLine::new(m, t, normal, d_mm)
                    };
                    self.with_stripe_line(&pose_key, x, v, make, |line| {
                        stripe_residual_dual(&key, line, q, ray)
                    })
                })
            });
            (value.map(|r| ([r, D::c(0.0)], 1)), self.sigma_stripe)
        };
        let params = &self.block_params[b];
        let n_res = r.len();
        let Some((values, len)) = values else {
            r.fill(f64::NAN);
            jac.fill(0.0);
            return true;
        };
        // The block's parameters are the camera's, the pose's dependencies, then the plane's:
        // each range filled by its own loop (one loop testing which range each is in took a
        // mispredicted branch at every boundary, a few a residual).
        let n_pose = self.pose_deps[v].len();
        let cam_end = CAMERA_LEN.min(params.len());
        let pose_end = (CAMERA_LEN + n_pose).min(params.len());
        self.with_pose_jacobian(&pose_key, x, v, |pj| {
            for (i, val) in values[..len].iter().enumerate() {
                r[i] = val.v / sigma;
                let g = val.d.map(|x| x / sigma);
                for kk in 0..cam_end {
                    jac[kk * n_res + i] = g[SEED_CAM + kk];
                }
                for kk in cam_end..pose_end {
                    let c = kk - CAMERA_LEN;
                    jac[kk * n_res + i] =
                        (0..6).map(|l| g[SEED_OMEGA + l] * pj.d_delta[l][c]).sum();
                }
                for kk in pose_end..params.len() {
                    jac[kk * n_res + i] = g[SEED_PLANE + kk - CAMERA_LEN - n_pose];
                }
            }
        });
        true
    }
}

/// [`lm::jacobian_discrepancy`] of the problem `refine` would solve, at its start: the check
/// that the dual-number Jacobian is the model's.
pub fn jacobian_discrepancy(obs: Observations<'_>, start: &Start, params: &Params) -> Result<f64> {
    let (mut problem, x0, fixed) = build(obs, start, params, false, "joint_refine")?;
    problem.push_priors(&fixed);
    Ok(lm::jacobian_discrepancy(&problem, &x0))
}

/// Whether a linearisation from the kept stripe points' dual numbers ([`StripeDualsAt`]) is a
/// fresh problem's to the bit (`JᵀJ`, `Jᵀr` and the cost), at the start of the problem `refine`
/// would solve and under weights other than those of the linearisation that kept them; false
/// also when nothing was kept. The check that a round's reuse changes nothing, for tests, as
/// [`jacobian_discrepancy`] is.
pub fn kept_duals_agree(obs: Observations<'_>, start: &Start, params: &Params) -> Result<bool> {
    let (mut kept, x0, fixed) = build(obs, start, params, false, "joint_refine")?;
    let (mut fresh, _, _) = build(obs, start, params, false, "joint_refine")?;
    kept.push_priors(&fixed);
    fresh.push_priors(&fixed);
    let (slot, free) = lm::slots(kept.n_params(), &fixed);
    let bits = lm::linearisation_bits;
    lm::linearise(&kept, &x0, &slot, free.len());
    for p in [&mut kept, &mut fresh] {
        p.sigma_circle *= 0.6;
        p.sigma_stripe *= 1.7;
    }
    let again = bits(lm::linearise(&kept, &x0, &slot, free.len()));
    let anew = bits(lm::linearise(&fresh, &x0, &slot, free.len()));
    let any_kept = kept
        .stripe_duals
        .iter()
        .any(|c| c.borrow().values.iter().any(Option::is_some));
    Ok(any_kept && again == anew)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dual::Real;
    use crate::solve::params::CAMERA_LEN;

    #[test]
    fn closed_form_stripe_projections_are_the_dual_numbers() {
        // The stripe residual with its two projections in closed form against the same
        // residual on dual numbers through `camera::project`, every slot seeded (the camera's
        // eight, the line's from the pose and plane slots, the ray's from the camera's):
        // value and derivatives to 1e-9 of the largest. The same arithmetic in another
        // order, but the residual's direction is the difference of two projections 1e-3 mm
        // apart: rounding of ~1e-16 in pixels of ~1e3 grows to ~1e-10 there. A wrong chain is
        // off by O(1).
        let c = [1271.65, 1322.52, 346.14, 262.6, -0.35, 0.12, -2e-3, 1.5e-3];
        let cam_d: [D; CAMERA_LEN] = std::array::from_fn(|i| D::var(c[i], SEED_CAM + i));
        let var3 = |v: [f64; 3], seed: usize| -> [D; 3] {
            std::array::from_fn(|i| D::var(v[i], seed + i))
        };
        // The board tilted 20° about x and 6° about y, 300 mm ahead; the laser plane
        // crossing it.
        let (sin, cos) = 20f64.to_radians().sin_cos();
        let (sin_y, cos_y) = 6f64.to_radians().sin_cos();
        let m = var3([sin_y * cos, -sin, cos_y * cos], SEED_OMEGA);
        let t = var3([5.0, -3.0, 300.0], SEED_TAU);
        let normal = v3::normalize([
            D::var(0.94, SEED_PLANE),
            D::var(0.05, SEED_PLANE + 1),
            D::c(-0.34),
        ]);
        let line = StripeLine::new(m, t, normal, D::var(12.0, SEED_PLANE + 2)).expect("a line");
        let mut checked = 0;
        for (qx, qy) in [
            (120.0, 80.0),
            (346.0, 262.0),
            (610.0, 420.0),
            (400.0, 100.0),
        ] {
            let q = Vector2::new(qx, qy);
            // A ray near the pixel's with a derivative in every camera slot.
            let ray: [D; 3] = [
                (D::c(q.x + 3.0) - cam_d[2]) / cam_d[0] * (D::c(1.0) + cam_d[4] * D::c(0.1)),
                (D::c(q.y - 2.0) - cam_d[3]) / cam_d[1] + cam_d[5] * cam_d[6] + cam_d[7],
                D::c(1.0),
            ];
            let want = stripe_residual_on(&cam_d, &line, q, ray).expect("in front");
            let got = stripe_residual_dual(&c, &line, q, ray).expect("in front");
            let scale = want.d.iter().fold(want.v.abs(), |m, v| m.max(v.abs()));
            assert!(
                (got.v - want.v).abs() <= 1e-9 * scale,
                "value {} vs {}",
                got.v,
                want.v
            );
            for (s, (a, b)) in got.d.iter().zip(&want.d).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-9 * scale,
                    "pixel {q:?}, slot {s}: {a} vs {b}"
                );
            }
            assert!(
                want.d.iter().all(|d| *d != 0.0),
                "every slot moves the residual"
            );
            checked += 1;
        }
        assert_eq!(checked, 4);
    }
}
