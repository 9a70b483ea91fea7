//! The measurement model of a scan point: its stripe pixel's ray through the undistorted
//! normalised point meets the laser plane in `p_c`, and `p_b = T_i·X·p_c` (docs/session-format.md,
//! "Scan points"); with its derivatives by the calibration θ (camera, X, plane), in closed
//! form, for the sphere's uncertainty.

use nalgebra::{DMatrix, Point3, Vector2, Vector3};

use crate::camera::Camera;
use crate::geometry::{Iso3, Plane};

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

/// The base-frame points of `obs` for calibration θ around X = `hand_eye` and the normal of
/// `normal` (NaN where a ray misses the plane or a pixel cannot be undistorted): the model
/// whose derivatives [`PointModel::point_jacobian`] gives in closed form.
pub fn points_at(
    obs: &[Observed],
    hand_eye: &Iso3,
    normal: &crate::solve::params::NormalParam,
    theta: &[f64],
) -> Vec<Point3<f64>> {
    let cam = crate::solve::params::camera_from(&theta[..8]);
    let x = hand_eye_at(hand_eye, theta);
    let n = normal.normal(Vector2::new(theta[14], theta[15]));
    let nan = Point3::new(f64::NAN, f64::NAN, f64::NAN);
    obs.iter()
        .map(|o| {
            let ray = cam.pixel_to_normalised(o.pixel).ok()?;
            let p = Plane {
                normal: n,
                d_mm: theta[16],
            }
            .intersect_ray(&Vector3::new(ray.x, ray.y, 1.0))?;
            Some(o.pose_base_flange * x * p)
        })
        .map(|p| p.unwrap_or(nan))
        .collect()
}

/// X under θ's perturbations: rotated about H's axes by θ[8..11] (radians), moved by
/// θ[11..14] (mm).
fn hand_eye_at(hand_eye: &Iso3, theta: &[f64]) -> Iso3 {
    Iso3::from_parts(
        (hand_eye.translation.vector + Vector3::new(theta[11], theta[12], theta[13])).into(),
        nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(theta[8], theta[9], theta[10]))
            * hand_eye.rotation,
    )
}

/// [`points_at`] at a calibration θ (X's and the normal's perturbations zero), with each
/// point's derivatives by θ there in closed form, where 34 more clouds (central differences)
/// had cost a third of the sphere stage.
///
/// With `p_c = s·r`, `r = (x_n, y_n, 1)`, `s = −d/(n·r)` (the laser plane `n·p + d = 0`) and
/// `p_b = T·(R_δ·R_X·p_c + t_X + δt)`, `R_δ = exp([ω]×)`:
/// - camera `c`: `∂p_c/∂r = s·(I − r·nᵀ/(n·r))`, and `∂(x_n, y_n)/∂c = −(∂distort/∂n)⁻¹·∂e/∂c`
///   from [`crate::camera::undistortion_jacobian`];
/// - X: `∂p_b/∂ω = −R_T·[R_X·p_c]×` at ω = 0, `∂p_b/∂δt = R_T`;
/// - plane: `∂p_c/∂n = −s·r·rᵀ/(n·r)` along `∂n/∂(a, b)`, `∂p_c/∂d = −r/(n·r)`.
pub struct PointModel {
    camera: crate::camera::Camera,
    c: [f64; 8],
    x: Iso3,
    n: Vector3<f64>,
    d_mm: f64,
    /// `∂n/∂a`, `∂n/∂b` at a = b = 0.
    dn: [Vector3<f64>; 2],
}

impl PointModel {
    /// The model at θ; `None` unless X's and the normal's perturbations (θ[8..16]) are zero.
    pub fn new(
        hand_eye: &Iso3,
        normal: &crate::solve::params::NormalParam,
        theta: &[f64; THETA_LEN],
    ) -> Option<Self> {
        if theta[8..16].iter().any(|&v| v != 0.0) {
            return None;
        }
        let mut c = [0.0; 8];
        c.copy_from_slice(&theta[..8]);
        // The normal `normalize(n0 + a·e1 + b·e2)` as `points_at` evaluates it, and its
        // derivatives at a = b = 0: the tangent directions' parts normal to n, over |n0|.
        let n = normal.normal(Vector2::zeros());
        let len = normal.n0.norm();
        let tangent = |e: &Vector3<f64>| (e - n * n.dot(e)) / len;
        Some(Self {
            camera: crate::solve::params::camera_from(&c),
            c,
            // `points_at`'s X, the same values.
            x: hand_eye_at(hand_eye, theta),
            n,
            d_mm: theta[16],
            dn: [tangent(&normal.e1), tangent(&normal.e2)],
        })
    }

    /// The point of `o` in the base frame (as [`points_at`] gives it, to the bit) and
    /// `∂p_b/∂θ` (3 × [`THETA_LEN`]); `None` where the ray misses the plane or the pixel
    /// cannot be undistorted.
    pub fn point_jacobian(
        &self,
        o: &Observed,
    ) -> Option<(Point3<f64>, nalgebra::SMatrix<f64, 3, THETA_LEN>)> {
        let m = self.camera.pixel_to_normalised(o.pixel).ok()?;
        let r = Vector3::new(m.x, m.y, 1.0);
        let p_c = Plane {
            normal: self.n,
            d_mm: self.d_mm,
        }
        .intersect_ray(&r)?;
        let p_b = o.pose_base_flange * self.x * p_c;
        let nr = self.n.dot(&r);
        let s = -self.d_mm / nr;
        let rot_base_flange = o.pose_base_flange.rotation.to_rotation_matrix();
        let rot_base_cam = rot_base_flange * self.x.rotation.to_rotation_matrix();
        let mut jac = nalgebra::SMatrix::<f64, 3, THETA_LEN>::zeros();
        // Camera: through the undistorted point, then the ray.
        let e = crate::camera::undistortion_jacobian(&self.c, o.pixel, m);
        let jd_inv = self.camera.distortion.jacobian(m).try_inverse()?;
        let dp_dr = (nalgebra::Matrix3::identity() - r * self.n.transpose() / nr) * s;
        let dp_dm = rot_base_cam.matrix() * dp_dr.fixed_columns::<2>(0);
        for k in 0..8 {
            let dm = -(jd_inv * Vector2::new(e[0][k], e[1][k]));
            jac.set_column(k, &(dp_dm * dm));
        }
        // X: rotation about the hand's axes, then translation.
        let u = self.x.rotation * p_c.coords;
        for k in 0..3 {
            let axis = Vector3::ith(k, 1.0);
            jac.set_column(8 + k, &(rot_base_flange * axis.cross(&u)));
            jac.set_column(11 + k, &(rot_base_flange * axis));
        }
        // Plane: the normal's two tilts, then d.
        for k in 0..2 {
            let dp_c = r * (-s * r.dot(&self.dn[k]) / nr);
            jac.set_column(14 + k, &(rot_base_cam * dp_c));
        }
        jac.set_column(16, &(rot_base_cam * (-r / nr)));
        Some((p_b, jac))
    }
}

/// How the fitted sphere moves with the calibration: `G = ∂(centre, radius)/∂θ` (4 × p) for
/// the points of `obs` under `model` (the calibration θ, [`PointModel`]), from each
/// point's derivatives in closed form and the linearised geometric fit, and `(JᵀJ)⁻¹` of the
/// fit (4 × 4), so that `Cov(centre, radius) = G·Σθ·Gᵀ + σ²·(JᵀJ)⁻¹` for point noise σ along
/// the radius.
///
/// An observation with no point at θ (its ray misses the laser plane, or its pixel cannot be
/// undistorted) is left out of both. Its row used to be NaN, which made every entry of `G`
/// NaN; the uncertainty's `max(0.0)` then turned the calibration's share into nothing, and the
/// sphere's standard deviations were reported without it.
pub fn sensitivity(
    model: &PointModel,
    obs: &[Observed],
    center: &Point3<f64>,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let rows: Vec<(Vector3<f64>, _)> = obs
        .iter()
        .filter_map(|o| {
            let (p, jac) = model.point_jacobian(o)?;
            let u = (p - center).normalize();
            Some((u, u.transpose() * jac))
        })
        .collect();
    let mut dr = DMatrix::zeros(rows.len(), THETA_LEN);
    for (k, (_, row)) in rows.iter().enumerate() {
        dr.row_mut(k).copy_from(row);
    }
    let normals: Vec<Vector3<f64>> = rows.iter().map(|(u, _)| *u).collect();
    response(&normals, &dr)
}

/// The linearised geometric fit's response to radial moves `dr` (n × p) of points whose
/// outward normals are `normals`: `G = −(JᵀJ)⁻¹·Jᵀ·dr` (4 × p), and `(JᵀJ)⁻¹`.
pub fn response(
    normals: &[Vector3<f64>],
    dr: &DMatrix<f64>,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let mut js = DMatrix::zeros(normals.len(), 4);
    for (k, u) in normals.iter().enumerate() {
        js[(k, 0)] = -u.x;
        js[(k, 1)] = -u.y;
        js[(k, 2)] = -u.z;
        js[(k, 3)] = -1.0;
    }
    let jtj_inv = (js.transpose() * &js).try_inverse()?;
    let g = -(&jtj_inv * js.transpose() * dr);
    Some((g, jtj_inv))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Camera, Distortion, Intrinsics};
    use crate::solve::params::NormalParam;
    use nalgebra::{Translation3, UnitQuaternion};

    /// A camera with every distortion term, X, a laser plane about 300 mm out and four flange
    /// poses, with 25 stripe pixels per pose down the image.
    fn scene() -> (Camera, Iso3, NormalParam, f64, Vec<Observed>) {
        let camera = Camera {
            intrinsics: Intrinsics {
                fu: 2100.0,
                fv: 2080.0,
                u0: 390.0,
                v0: 280.0,
            },
            distortion: Distortion {
                k1: -0.21,
                k2: 0.13,
                p1: 1.2e-3,
                p2: -7e-4,
            },
        };
        let x = Iso3::from_parts(
            Translation3::new(12.0, -40.0, 95.0),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 1.3),
        );
        // n·p + d = 0 with n ≈ (0.8, 0, 0.6) and d < 0: the plane in front of the camera.
        let normal = NormalParam::new(Vector3::new(0.8, 0.05, 0.6));
        let poses: Vec<Iso3> = (0..4)
            .map(|i| {
                let f = f64::from(i);
                Iso3::from_parts(
                    Translation3::new(600.0 + 10.0 * f, -50.0 * f, 400.0),
                    UnitQuaternion::from_euler_angles(3.0 - 0.1 * f, 0.2 * f, -0.5 + 0.3 * f),
                )
            })
            .collect();
        let obs = poses
            .iter()
            .flat_map(|&pose| {
                (0..25).map(move |k| Observed {
                    pixel: Vector2::new(300.0 + 7.5 * f64::from(k % 5), 20.0 + 21.3 * f64::from(k)),
                    pose_base_flange: pose,
                })
            })
            .collect();
        (camera, x, normal, -320.0, obs)
    }

    #[test]
    fn point_jacobian_matches_central_differences_of_points_at() {
        let (camera, x, normal, d, obs) = scene();
        let theta = theta(&camera, d);
        let model = PointModel::new(&x, &normal, &theta).expect("θ has zero perturbations");
        // Steps: a thousandth of a pixel for the intrinsics, 1e-6 for the distortion and the
        // radians, 1e-4 mm. Central differences are then exact to O(h²) and to rounding,
        // ε·|p|/h ≈ 1e-16 · 1e3 mm / 1e-6 = 1e-7 mm per unit of θ at most: 1e-6 of each
        // column's size (0.1 to 1e3 mm per unit), or of 1 mm per unit, holds them.
        let steps = [
            1e-3, 1e-3, 1e-3, 1e-3, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4,
            1e-6, 1e-6, 1e-4,
        ];
        let p0 = points_at(&obs, &x, &normal, &theta);
        let mut plus = Vec::new();
        let mut minus = Vec::new();
        for (j, h) in steps.iter().enumerate() {
            let mut t = theta;
            t[j] += h;
            plus.push(points_at(&obs, &x, &normal, &t));
            t[j] = theta[j] - h;
            minus.push(points_at(&obs, &x, &normal, &t));
        }
        for (k, o) in obs.iter().enumerate() {
            let (p, jac) = model.point_jacobian(o).expect("every ray meets the plane");
            // The same arithmetic as `points_at`'s: the same point, to the bit.
            assert_eq!(p, p0[k], "point {k}");
            for (j, h) in steps.iter().enumerate() {
                let num = (plus[j][k] - minus[j][k]) / (2.0 * h);
                let col = jac.column(j).into_owned();
                assert!(
                    (col - num).norm() <= 1e-6 * col.norm().max(1.0),
                    "point {k}, θ[{j}]: {col:?} against {num:?}"
                );
            }
        }
    }

    #[test]
    fn point_model_refuses_a_perturbed_theta() {
        let (camera, x, normal, d, _) = scene();
        for j in 8..16 {
            let mut t = theta(&camera, d);
            t[j] = 1e-9;
            assert!(
                PointModel::new(&x, &normal, &t).is_none(),
                "θ[{j}] ≠ 0 accepted"
            );
        }
    }

    #[test]
    fn the_sphere_sensitivity_leaves_out_an_observation_without_a_point() {
        // Far left of the image the ray meets the plane behind the camera: no point, no
        // Jacobian. The sphere's response to the calibration is then that of the other
        // observations, to the bit, and finite (it was NaN throughout).
        let (camera, x, normal, d, obs) = scene();
        let model = PointModel::new(&x, &normal, &theta(&camera, d)).expect("zero perturbations");
        let lost = Observed {
            pixel: Vector2::new(-1500.0, 280.0),
            pose_base_flange: obs[0].pose_base_flange,
        };
        assert!(model.point_jacobian(&lost).is_none());
        let points = points_at(&obs, &x, &normal, &theta(&camera, d));
        let n = points.len() as f64;
        let centre = Point3::from(points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n)
            + Vector3::new(0.0, 0.0, 25.0);
        let mut with_lost = obs.clone();
        with_lost.insert(40, lost);
        let (g, cov) = sensitivity(&model, &with_lost, &centre).expect("fits");
        let (g0, cov0) = sensitivity(&model, &obs, &centre).expect("fits");
        assert!(g.iter().chain(cov.iter()).all(|v| v.is_finite()));
        assert_eq!(g, g0);
        assert_eq!(cov, cov0);
    }

    #[test]
    fn a_ray_that_misses_the_plane_has_no_point() {
        let (camera, x, _, d, obs) = scene();
        // A plane z = −320 mm, behind the camera: s < 0 for every ray.
        let behind = NormalParam::new(Vector3::new(0.0, 0.0, 1.0));
        let t = theta(&camera, -d);
        let model = PointModel::new(&x, &behind, &t).expect("zero perturbations");
        assert!(obs.iter().all(|o| model.point_jacobian(o).is_none()));
        assert!(
            points_at(&obs, &x, &behind, &t)
                .iter()
                .all(|p| p.x.is_nan())
        );
    }
}
