//! Robot kinematics: the standard Denavit–Hartenberg chain of robocal-session/1.
//!
//! ```text
//! A_i = RotZ(θ_i) · TransZ(d_i) · TransX(a_i) · RotX(α_i)
//! θ_i = encoder_i − θ0_i        (encoder readings from poses.csv / scan.csv, degrees)
//! T_B←H = A_1 · A_2 · … · A_6
//! ```
//!
//! Joint values in and out of this module are raw encoder readings in degrees, as the files
//! store them; the offset θ0 is applied here and nowhere else.

use nalgebra::{Matrix3x6, Matrix6, Vector3, Vector6};

use crate::geometry::{Iso3, rot_x, rot_z, translation};
use crate::{Error, Result};

/// One row of the DH table: offsets in degrees, lengths in mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    pub theta0_deg: f64,
    pub alpha_deg: f64,
    pub a_mm: f64,
    pub d_mm: f64,
}

/// A six-joint serial arm, base to flange.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhChain {
    pub rows: [DhRow; 6],
}

/// Weight of rotation against translation in the IK residual: 1 rad counts as 100 mm.
const IK_ROT_WEIGHT_MM: f64 = 100.0;

impl DhRow {
    /// A_i for the encoder reading `encoder_deg`.
    pub fn transform(&self, encoder_deg: f64) -> Iso3 {
        let theta = (encoder_deg - self.theta0_deg).to_radians();
        rot_z(theta)
            * translation(Vector3::new(0.0, 0.0, self.d_mm))
            * translation(Vector3::new(self.a_mm, 0.0, 0.0))
            * rot_x(self.alpha_deg.to_radians())
    }
}

impl DhChain {
    /// Forward kinematics: T_B←H for six encoder readings (degrees).
    pub fn pose_base_flange(&self, encoder_deg: &[f64; 6]) -> Iso3 {
        self.rows
            .iter()
            .zip(encoder_deg)
            .fold(Iso3::identity(), |acc, (row, &q)| acc * row.transform(q))
    }

    /// The six joint axes at `encoder_deg`, in the base frame: joint i turns everything beyond
    /// it about the z axis of `A_1⋯A_(i−1)`, through that frame's origin. A point p carried by
    /// the flange moves with reading i as `∂p/∂q_i = (π/180)·ω_i × (p − o_i)` (mm per degree),
    /// for the returned `(ω_i, o_i)` (unit axis; origin, mm).
    pub fn joint_axes(&self, encoder_deg: &[f64; 6]) -> [(Vector3<f64>, Vector3<f64>); 6] {
        let mut frame = Iso3::identity();
        std::array::from_fn(|i| {
            let axis = (frame.rotation * Vector3::z(), frame.translation.vector);
            frame *= self.rows[i].transform(encoder_deg[i]);
            axis
        })
    }

    /// The same chain with every θ0 shifted by `delta_deg` (θ0 + δ).
    pub fn with_theta0_offsets(&self, delta_deg: &[f64; 6]) -> Self {
        let mut out = *self;
        for (row, d) in out.rows.iter_mut().zip(delta_deg) {
            row.theta0_deg += d;
        }
        out
    }

    /// Where θ0 errors on joints 1 and 6, which no view can tell from Z and X, end up. With
    /// true errors `error_deg` (true θ0 minus written) on this written table, the true robot is
    /// `T_true = L·T'·R`, T' the table with joints 2–5 corrected and 1 and 6 as written; so a
    /// calibration through T' finds `Z' = L⁻¹·Z`, `X' = R·X`, and base-frame points `L⁻¹·p`.
    /// Returns (L, R).
    pub fn end_joint_gauge(&self, error_deg: &[f64; 6]) -> (Iso3, Iso3) {
        let shifted = |row: &DhRow, e: f64| DhRow {
            theta0_deg: row.theta0_deg + e,
            ..*row
        };
        let (w1, w6) = (&self.rows[0], &self.rows[5]);
        let l = shifted(w1, error_deg[0]).transform(0.0) * w1.transform(0.0).inverse();
        let r = w6.transform(0.0).inverse() * shifted(w6, error_deg[5]).transform(0.0);
        (l, r)
    }

    /// Numerical inverse kinematics: encoder readings (degrees) whose flange pose is
    /// `pose_base_flange`, by Levenberg–Marquardt from each seed in turn; the first seed that
    /// converges wins, so order the seeds by preference (e.g. the previous pose first).
    pub fn inverse(&self, pose_base_flange: &Iso3, seeds: &[[f64; 6]]) -> Result<[f64; 6]> {
        let mut best = (f64::INFINITY, f64::INFINITY);
        for seed in seeds {
            match self.solve_from(pose_base_flange, seed) {
                Ok(q) => return Ok(q),
                Err((p, r)) => {
                    if p + r * IK_ROT_WEIGHT_MM < best.0 + best.1 * IK_ROT_WEIGHT_MM {
                        best = (p, r);
                    }
                }
            }
        }
        Err(Error::InverseKinematics {
            position_mm: best.0,
            rotation_rad: best.1,
        })
    }

    fn residual(&self, target: &Iso3, q: &[f64; 6]) -> Vector6<f64> {
        let pose = self.pose_base_flange(q);
        let dp = target.translation.vector - pose.translation.vector;
        let dr = (target.rotation * pose.rotation.inverse()).scaled_axis() * IK_ROT_WEIGHT_MM;
        Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
    }

    fn solve_from(
        &self,
        target: &Iso3,
        seed: &[f64; 6],
    ) -> std::result::Result<[f64; 6], (f64, f64)> {
        let mut q = *seed;
        let mut r = self.residual(target, &q);
        let mut lambda = 1e-3;
        for _ in 0..200 {
            let pos = r.fixed_rows::<3>(0).norm();
            let rot = r.fixed_rows::<3>(3).norm() / IK_ROT_WEIGHT_MM;
            if pos < 1e-10 && rot < 1e-13 {
                return Ok(q.map(wrap_deg));
            }
            // Numerical Jacobian of the residual in encoder degrees (central differences).
            let mut jac = Matrix6::zeros();
            let h = 1e-6;
            for k in 0..6 {
                let (mut qp, mut qm) = (q, q);
                qp[k] += h;
                qm[k] -= h;
                let col = (self.residual(target, &qp) - self.residual(target, &qm)) / (2.0 * h);
                jac.set_column(k, &col);
            }
            let jtj = jac.transpose() * jac;
            let g = jac.transpose() * r;
            let mut improved = false;
            for _ in 0..20 {
                let mut a = jtj;
                for k in 0..6 {
                    a[(k, k)] += lambda * (jtj[(k, k)] + 1e-9);
                }
                let Some(step) = a.lu().solve(&g) else {
                    lambda *= 10.0;
                    continue;
                };
                let mut qn = q;
                for k in 0..6 {
                    qn[k] -= step[k];
                }
                let rn = self.residual(target, &qn);
                if rn.norm() < r.norm() {
                    q = qn;
                    r = rn;
                    lambda = (lambda * 0.3).max(1e-12);
                    improved = true;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        Err((
            r.fixed_rows::<3>(0).norm(),
            r.fixed_rows::<3>(3).norm() / IK_ROT_WEIGHT_MM,
        ))
    }
}

/// Wraps an angle in degrees into (−180, 180].
pub fn wrap_deg(a: f64) -> f64 {
    let w = (a + 180.0).rem_euclid(360.0) - 180.0;
    if w <= -180.0 { w + 360.0 } else { w }
}

/// `∂p/∂q` (3 × 6, mm per degree) of a point `p` (base frame, mm) carried by the flange, for
/// the joint axes [`DhChain::joint_axes`] returned: column i is `(π/180)·ω_i × (p − o_i)`.
pub fn point_jacobian(
    axes: &[(Vector3<f64>, Vector3<f64>); 6],
    p: &Vector3<f64>,
) -> Matrix3x6<f64> {
    let per_deg = std::f64::consts::PI / 180.0;
    let cols: [Vector3<f64>; 6] =
        std::array::from_fn(|j| axes[j].0.cross(&(p - axes[j].1)) * per_deg);
    Matrix3x6::from_columns(&cols)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The MOTOMAN HP3 table of the session format's example (the paper's Table 1).
    pub(crate) fn hp3() -> DhChain {
        let r = |theta0_deg, alpha_deg, a_mm, d_mm| DhRow {
            theta0_deg,
            alpha_deg,
            a_mm,
            d_mm,
        };
        DhChain {
            rows: [
                r(0.0, -90.0, 100.0, 0.0),
                r(90.0, 180.0, 370.0, 0.0),
                r(0.0, -90.0, 85.0, 0.0),
                r(0.0, 90.0, 0.0, -380.0),
                r(-180.0, 90.0, 0.0, 0.0),
                r(-180.0, 180.0, 0.0, -90.0),
            ],
        }
    }

    #[test]
    fn single_row_matches_the_dh_definition() {
        let row = DhRow {
            theta0_deg: 10.0,
            alpha_deg: -90.0,
            a_mm: 100.0,
            d_mm: 20.0,
        };
        let t = row.transform(40.0); // θ = 30°
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        // Standard DH: translation (a cosθ, a sinθ, d).
        let expect = Vector3::new(100.0 * c, 100.0 * s, 20.0);
        assert!(
            (t.translation.vector - expect).norm() < 1e-12,
            "translation {:?}",
            t.translation
        );
        // z axis of frame i is RotZ(θ)·RotX(α)·e_z = (s·sinα, −c·sinα, cosα) with α = −90°.
        let z = t.rotation * Vector3::z();
        assert!(
            (z - Vector3::new(-s, c, 0.0)).norm() < 1e-12,
            "z axis {z:?}"
        );
    }

    #[test]
    fn inverse_kinematics_recovers_a_pose() {
        let chain = hp3();
        let q_true = [12.0, -20.0, 35.0, 10.0, -60.0, 25.0];
        let target = chain.pose_base_flange(&q_true);
        let q = chain
            .inverse(&target, &[[10.0, -15.0, 30.0, 5.0, -50.0, 20.0]])
            .expect("converges");
        let back = chain.pose_base_flange(&q);
        let (ang, dist) = crate::geometry::pose_difference(&target, &back);
        // Solved to 1e-10 mm / 1e-13 rad.
        assert!(
            dist < 1e-9 && ang < 1e-12,
            "IK residual {dist} mm, {ang} rad"
        );
    }

    #[test]
    fn unreachable_pose_is_an_error() {
        let chain = hp3();
        let target = translation(Vector3::new(5000.0, 0.0, 0.0));
        assert!(matches!(
            chain.inverse(&target, &[[0.0; 6]]),
            Err(Error::InverseKinematics { .. })
        ));
    }

    #[test]
    fn wrap_deg_range() {
        assert_eq!(wrap_deg(190.0), -170.0);
        assert_eq!(wrap_deg(-180.0), 180.0);
        assert_eq!(wrap_deg(45.0), 45.0);
    }
}
