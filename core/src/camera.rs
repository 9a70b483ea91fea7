//! The camera model of robocal-session/1 (the paper's equations 1–4, extended to OpenCV's
//! model with k3 = 0), and its exact inverse.
//!
//! ```text
//! p_c = R·p_w + t;  x_n = x_c / z_c,  y_n = y_c / z_c;  r² = x_n² + y_n²
//! x_d = x_n·(1 + k1·r² + k2·r⁴) + 2·p1·x_n·y_n + p2·(r² + 2·x_n²)
//! y_d = y_n·(1 + k1·r² + k2·r⁴) + p1·(r² + 2·y_n²) + 2·p2·x_n·y_n
//! u = fu·x_d + u0,  v = fv·y_d + v0
//! ```
//!
//! Pixel coordinates follow the crate convention: centre of the top-left pixel at (0, 0).

use nalgebra::{Matrix2, Point3, Vector2, Vector3};

use crate::dual::Real;
use crate::{Error, Result};

/// Focal lengths and principal point, in pixels. No skew.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fu: f64,
    pub fv: f64,
    pub u0: f64,
    pub v0: f64,
}

/// Radial (k1, k2) and tangential (p1, p2) distortion coefficients, dimensionless
/// (they act on normalised coordinates).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
}

/// A calibrated camera: intrinsics and distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
}

/// Normalised coordinates are solved to this residual; the session format asks for 1e-9.
const UNDISTORT_TOL: f64 = 1e-13;

impl Distortion {
    /// Applies the distortion to normalised coordinates.
    pub fn distort(&self, n: Vector2<f64>) -> Vector2<f64> {
        let [x, y] = distort([self.k1, self.k2, self.p1, self.p2], [n.x, n.y]);
        Vector2::new(x, y)
    }

    /// ∂(x_d, y_d)/∂(x_n, y_n).
    pub fn jacobian(&self, n: Vector2<f64>) -> Matrix2<f64> {
        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        // d(radial)/dx = (k1 + 2 k2 r²)·2x
        let dr = self.k1 + 2.0 * self.k2 * r2;
        let dxx = radial + x * dr * 2.0 * x + 2.0 * self.p1 * y + self.p2 * 6.0 * x;
        let dxy = x * dr * 2.0 * y + 2.0 * self.p1 * x + self.p2 * 2.0 * y;
        let dyx = y * dr * 2.0 * x + self.p1 * 2.0 * x + 2.0 * self.p2 * y;
        let dyy = radial + y * dr * 2.0 * y + self.p1 * 6.0 * y + 2.0 * self.p2 * x;
        Matrix2::new(dxx, dxy, dyx, dyy)
    }

    /// Inverts the distortion by Newton's method from `start` (use `d` itself when nothing
    /// better is known). Fails where the model folds over (singular or orientation-reversing
    /// Jacobian at the solution) or Newton does not converge.
    pub fn undistort_from(&self, d: Vector2<f64>, start: Vector2<f64>) -> Result<Vector2<f64>> {
        let fail = || Error::Undistort { x_d: d.x, y_d: d.y };
        let mut n = start;
        let mut res = self.distort(n) - d;
        for _ in 0..60 {
            if res.norm() < UNDISTORT_TOL {
                return if self.jacobian(n).determinant() > 0.0 {
                    Ok(n)
                } else {
                    Err(fail())
                };
            }
            let j = self.jacobian(n);
            let step = j.try_inverse().ok_or_else(fail)? * res;
            // Damped Newton: halve the step until the residual decreases.
            let mut lambda = 1.0;
            loop {
                let trial = n - step * lambda;
                let trial_res = self.distort(trial) - d;
                if trial_res.norm() < res.norm() || lambda < 1e-6 {
                    n = trial;
                    res = trial_res;
                    break;
                }
                lambda *= 0.5;
            }
            if !n.x.is_finite() || !n.y.is_finite() {
                return Err(fail());
            }
        }
        if res.norm() < UNDISTORT_TOL * 10.0 && self.jacobian(n).determinant() > 0.0 {
            Ok(n)
        } else {
            Err(fail())
        }
    }

    /// Inverts the distortion: the normalised point whose image is `d`.
    pub fn undistort(&self, d: Vector2<f64>) -> Result<Vector2<f64>> {
        self.undistort_from(d, d)
    }
}

/// The distortion of the module docs, `[k1, k2, p1, p2]` on normalised `[x_n, y_n]`, over any
/// [`Real`]: the one implementation of the model, which [`Distortion::distort`] runs on `f64`
/// and `joint_refine` on dual numbers for its Jacobian.
#[inline]
pub fn distort<T: Real>(k: [T; 4], n: [T; 2]) -> [T; 2] {
    let [k1, k2, p1, p2] = k;
    let [x, y] = n;
    let two = T::c(2.0);
    let r2 = x * x + y * y;
    let radial = T::c(1.0) + k1 * r2 + k2 * r2 * r2;
    [
        x * radial + two * p1 * x * y + p2 * (r2 + two * x * x),
        y * radial + p1 * (r2 + two * y * y) + two * p2 * x * y,
    ]
}

/// Pixel of a normalised point, for camera parameters `[fu, fv, u0, v0, k1, k2, p1, p2]`.
#[inline]
pub fn normalised_to_pixel<T: Real>(c: &[T; 8], n: [T; 2]) -> [T; 2] {
    let [x, y] = distort([c[4], c[5], c[6], c[7]], n);
    [c[0] * x + c[2], c[1] * y + c[3]]
}

/// Pixel of a point in the camera frame, for camera parameters as in [`normalised_to_pixel`];
/// `None` behind the camera (z ≤ 0).
#[inline]
pub fn project<T: Real>(c: &[T; 8], p_c: [T; 3]) -> Option<[T; 2]> {
    if p_c[2].value() <= 0.0 {
        return None;
    }
    Some(normalised_to_pixel(c, [p_c[0] / p_c[2], p_c[1] / p_c[2]]))
}

/// A point's pixel and its derivatives in closed form, for camera parameters `c` as in
/// [`normalised_to_pixel`]: `(q, ∂q/∂c, ∂q/∂p_c)`, rows u and v. `None` behind the camera.
/// What [`project`] gives on dual numbers, without carrying every parameter of a problem
/// through the distortion: the solvers chain these eleven to their own parameters.
pub type ProjectionJacobian = ([f64; 2], [[f64; 8]; 2], [[f64; 3]; 2]);

/// See [`ProjectionJacobian`].
pub fn project_with_jacobian(c: &[f64; 8], p_c: &Vector3<f64>) -> Option<ProjectionJacobian> {
    if p_c.z <= 0.0 {
        return None;
    }
    let [fu, fv, _, _, k1, k2, p1, p2] = *c;
    let inv_z = 1.0 / p_c.z;
    let (x, y) = (p_c.x * inv_z, p_c.y * inv_z);
    let [xd, yd] = distort([k1, k2, p1, p2], [x, y]);
    let q = [fu * xd + c[2], fv * yd + c[3]];
    let r2 = x * x + y * y;
    let (xy2, r4) = (2.0 * x * y, r2 * r2);
    let dc = [
        [
            xd,
            0.0,
            1.0,
            0.0,
            fu * x * r2,
            fu * x * r4,
            fu * xy2,
            fu * (r2 + 2.0 * x * x),
        ],
        [
            0.0,
            yd,
            0.0,
            1.0,
            fv * y * r2,
            fv * y * r4,
            fv * (r2 + 2.0 * y * y),
            fv * xy2,
        ],
    ];
    // ∂q/∂p = diag(fu, fv) · ∂d/∂n · ∂n/∂p, with ∂n/∂p = [[1, 0, −x], [0, 1, −y]] / z.
    let jn = Distortion { k1, k2, p1, p2 }.jacobian(Vector2::new(x, y));
    let row = |f: f64, a: f64, b: f64| {
        let (a, b) = (f * a * inv_z, f * b * inv_z);
        [a, b, -(a * x + b * y)]
    };
    let dp = [
        row(fu, jn[(0, 0)], jn[(0, 1)]),
        row(fv, jn[(1, 0)], jn[(1, 1)]),
    ];
    Some((q, dc, dp))
}

/// The derivatives by the camera parameters `c` (as in [`normalised_to_pixel`]) of the
/// undistortion's implicit equation at pixel `q` and its solution `n`:
/// `e(c) = distort(n; k) − ((q − (u0, v0)) / (fu, fv))`, rows x and y. A solver takes the
/// ray's derivatives from them, `∂n/∂c = −(∂distort/∂n)⁻¹ · ∂e/∂c`, instead of carrying the
/// camera's dual numbers through the distortion at constant `n`. The arithmetic is the dual
/// numbers' own, term by term (unit-tested to the bit).
pub fn undistortion_jacobian(c: &[f64; 8], q: Vector2<f64>, n: Vector2<f64>) -> [[f64; 8]; 2] {
    let (x, y) = (n.x, n.y);
    let r2 = x * x + y * y;
    let (r4, xy2) = (r2 * r2, 2.0 * x * y);
    // (q − u0)/fu by the quotient rule: ∂/∂fu = −(value/fu), ∂/∂u0 = −1/fu; e subtracts it.
    let (inv_u, inv_v) = (1.0 / c[0], 1.0 / c[1]);
    let (xd, yd) = ((q.x - c[2]) * inv_u, (q.y - c[3]) * inv_v);
    [
        [
            xd * inv_u,
            0.0,
            inv_u,
            0.0,
            x * r2,
            x * r4,
            xy2,
            r2 + 2.0 * x * x,
        ],
        [
            0.0,
            yd * inv_v,
            0.0,
            inv_v,
            y * r2,
            y * r4,
            r2 + 2.0 * y * y,
            xy2,
        ],
    ]
}

impl Camera {
    /// Pixel of a point in the camera frame, or `None` behind the camera (z ≤ 0).
    pub fn project(&self, p_c: &Point3<f64>) -> Option<Vector2<f64>> {
        if p_c.z <= 0.0 {
            return None;
        }
        Some(self.normalised_to_pixel(Vector2::new(p_c.x / p_c.z, p_c.y / p_c.z)))
    }

    /// Pixel of an (undistorted) normalised point.
    pub fn normalised_to_pixel(&self, n: Vector2<f64>) -> Vector2<f64> {
        let (k, d) = (&self.intrinsics, &self.distortion);
        let c = [k.fu, k.fv, k.u0, k.v0, d.k1, d.k2, d.p1, d.p2];
        let [u, v] = normalised_to_pixel(&c, [n.x, n.y]);
        Vector2::new(u, v)
    }

    /// Distorted normalised coordinates of a pixel (the inverse of the linear part only).
    pub fn pixel_to_distorted(&self, uv: Vector2<f64>) -> Vector2<f64> {
        let k = &self.intrinsics;
        Vector2::new((uv.x - k.u0) / k.fu, (uv.y - k.v0) / k.fv)
    }

    /// Undistorted normalised coordinates of a pixel.
    pub fn pixel_to_normalised(&self, uv: Vector2<f64>) -> Result<Vector2<f64>> {
        self.distortion.undistort(self.pixel_to_distorted(uv))
    }

    /// The viewing ray of a pixel in the camera frame, as `(x_n, y_n, 1)`.
    pub fn ray(&self, uv: Vector2<f64>) -> Result<Vector3<f64>> {
        let n = self.pixel_to_normalised(uv)?;
        Ok(Vector3::new(n.x, n.y, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Camera {
        Camera {
            intrinsics: Intrinsics {
                fu: 1271.65,
                fv: 1322.52,
                u0: 346.14,
                v0: 262.60,
            },
            distortion: Distortion {
                k1: -0.12,
                k2: 0.03,
                p1: 4e-4,
                p2: -3e-4,
            },
        }
    }

    /// Parameters as [`normalised_to_pixel`] takes them: the paper's camera, and a strongly
    /// distorted one.
    fn paper_and_strong() -> [[f64; 8]; 2] {
        let (k, d) = (paper().intrinsics, paper().distortion);
        [
            [k.fu, k.fv, k.u0, k.v0, d.k1, d.k2, d.p1, d.p2],
            [900.0, 880.0, 330.0, 250.0, -0.35, 0.12, -2e-3, 1.5e-3],
        ]
    }

    #[test]
    fn closed_form_projection_derivatives_are_the_dual_numbers() {
        // Value and all eleven derivatives against dual numbers through `project`, for the
        // paper's camera and a strongly distorted one, at points across the field of view:
        // to 1e-12 of each row's largest derivative (the same arithmetic in another order).
        use crate::dual::Dual;
        let [paper, strong] = paper_and_strong();
        for c in [paper, strong] {
            for p in [
                Vector3::new(0.0, 0.0, 300.0),
                Vector3::new(40.0, -25.0, 310.0),
                Vector3::new(-90.0, 70.0, 280.0),
                Vector3::new(120.0, 95.0, 400.0),
            ] {
                let (q, dc, dp) = project_with_jacobian(&c, &p).expect("in front");
                let cd: [Dual<11>; 8] = std::array::from_fn(|i| Dual::var(c[i], i));
                let pd: [Dual<11>; 3] = std::array::from_fn(|i| Dual::var(p[i], 8 + i));
                let want = project(&cd, pd).expect("in front");
                for i in 0..2 {
                    let got: Vec<f64> = dc[i].iter().chain(&dp[i]).copied().collect();
                    let scale = want[i].d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    assert!(
                        (q[i] - want[i].v).abs() < 1e-9,
                        "value {i}: {} vs {}",
                        q[i],
                        want[i].v
                    );
                    for (s, (a, b)) in got.iter().zip(&want[i].d).enumerate() {
                        assert!(
                            (a - b).abs() <= 1e-12 * scale,
                            "row {i}, slot {s}: {a} vs {b}"
                        );
                    }
                }
            }
        }
        assert!(project_with_jacobian(&paper, &Vector3::new(1.0, 1.0, 0.0)).is_none());
    }

    #[test]
    fn undistortion_derivatives_are_the_dual_numbers_to_the_bit() {
        // `undistortion_jacobian` against the equation formed on dual numbers (the camera's
        // eight seeded, n held), for two cameras at pixels across the image: equal to the bit,
        // because `joint_refine`'s results are compared byte for byte across this change.
        use crate::dual::Dual;
        let [paper, strong] = paper_and_strong();
        for c in [paper, strong] {
            for (q, n) in [
                (Vector2::new(12.5, 7.25), Vector2::new(-0.27, -0.2)),
                (Vector2::new(346.0, 262.5), Vector2::new(1e-4, -3e-5)),
                (Vector2::new(700.0, 480.0), Vector2::new(0.29, 0.17)),
                (Vector2::new(40.0, 470.0), Vector2::new(-0.25, 0.16)),
            ] {
                let got = undistortion_jacobian(&c, q, n);
                let cd: [Dual<8>; 8] = std::array::from_fn(|i| Dual::var(c[i], i));
                let x_d = [
                    (Dual::c(q.x) - cd[2]) / cd[0],
                    (Dual::c(q.y) - cd[3]) / cd[1],
                ];
                let dist = distort([cd[4], cd[5], cd[6], cd[7]], [Dual::c(n.x), Dual::c(n.y)]);
                for i in 0..2 {
                    let want = (dist[i] - x_d[i]).d;
                    assert!(
                        got[i].iter().zip(&want).all(|(a, b)| a == b),
                        "row {i}: {:?} vs {want:?}",
                        got[i]
                    );
                    assert!(got[i].iter().filter(|v| **v != 0.0).count() >= 6);
                }
            }
        }
    }

    #[test]
    fn undistort_inverts_distort_over_the_image() {
        let cam = paper();
        for v in (0..576).step_by(31) {
            for u in (0..768).step_by(37) {
                let uv = Vector2::new(u as f64, v as f64);
                let n = cam
                    .pixel_to_normalised(uv)
                    .expect("paper model is invertible in the image");
                let back = cam.normalised_to_pixel(n);
                // 1e-9 px: the inverse is solved to 1e-13 in normalised units (× f ≈ 1.3e3).
                assert!(
                    (back - uv).norm() < 1e-9,
                    "round trip error {} px at {uv:?}",
                    (back - uv).norm()
                );
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let dist = paper().distortion;
        let n = Vector2::new(0.21, -0.17);
        let j = dist.jacobian(n);
        let h = 1e-6;
        for k in 0..2 {
            let mut dn = Vector2::zeros();
            dn[k] = h;
            let num = (dist.distort(n + dn) - dist.distort(n - dn)) / (2.0 * h);
            // Central differences are exact to O(h²) ≈ 1e-12 here.
            assert!(
                (j.column(k) - num).norm() < 1e-9,
                "column {k}: {:?} vs {num:?}",
                j.column(k)
            );
        }
    }

    #[test]
    fn fold_over_is_an_error() {
        // k1 = -0.5: r_d = r(1 - 0.5 r²) peaks at r = 0.816 (r_d = 0.544); beyond it nothing maps.
        let dist = Distortion {
            k1: -0.5,
            ..Default::default()
        };
        assert!(dist.undistort(Vector2::new(0.6, 0.0)).is_err());
        assert!(dist.undistort(Vector2::new(0.3, 0.0)).is_ok());
    }
}
