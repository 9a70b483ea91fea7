//! Rigid transforms between named frames.
//!
//! A transform is an [`Iso3`] (rotation + translation in mm) named `pose_<to>_<from>`; see the
//! crate docs for the frames. Rotation vectors are axis × angle in radians.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

/// A rigid transform T_to←from: `p_to = pose * p_from`, translation in millimetres.
pub type Iso3 = Isometry3<f64>;

/// Builds T from a rotation vector (radians) and a translation (mm).
pub fn iso_from_rotvec(rotvec_rad: Vector3<f64>, t_mm: Vector3<f64>) -> Iso3 {
    Iso3::from_parts(
        Translation3::from(t_mm),
        UnitQuaternion::from_scaled_axis(rotvec_rad),
    )
}

/// The rotation vector (axis × angle, radians, angle in [0, π]) of a rotation.
pub fn rotvec(rot: &UnitQuaternion<f64>) -> Vector3<f64> {
    rot.scaled_axis()
}

/// The rotation from a unit quaternion given as (w, x, y, z); the caller has checked the norm.
pub fn quat_wxyz(w: f64, x: f64, y: f64, z: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z))
}

/// A rotation by `angle_rad` about the x axis, as a transform.
pub fn rot_x(angle_rad: f64) -> Iso3 {
    Iso3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), angle_rad),
    )
}

/// A rotation by `angle_rad` about the z axis, as a transform.
pub fn rot_z(angle_rad: f64) -> Iso3 {
    Iso3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle_rad),
    )
}

/// A pure translation.
pub fn translation(t_mm: Vector3<f64>) -> Iso3 {
    Iso3::from_parts(Translation3::from(t_mm), UnitQuaternion::identity())
}

/// The left Jacobian of SO(3) at the rotation vector `phi`: `exp(φ + dφ) ≈ exp(J·dφ)·exp(φ)`,
/// so that `∂(exp(φ)·v)/∂φ = −[exp(φ)·v]× · J`. `I + (1 − cos θ)/θ²·[φ]× + (θ − sin θ)/θ³·[φ]×²`,
/// by its series below θ = 1e-4 rad (where the closed form loses digits).
pub fn so3_left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta2 = phi.norm_squared();
    let (a, b) = if theta2 < 1e-8 {
        (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        let theta = theta2.sqrt();
        (
            (1.0 - theta.cos()) / theta2,
            (theta - theta.sin()) / (theta2 * theta),
        )
    };
    let k = phi.cross_matrix();
    Matrix3::identity() + k * a + k * k * b
}

/// The rotation about `axis` (need not be unit, must be non-zero) by `angle_rad`.
pub fn rotation_about(axis: Vector3<f64>, angle_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), angle_rad)
}

/// Angle (radians) and distance (mm) between two transforms: the rotation angle of
/// `a⁻¹·b` and the distance between their translations.
pub fn pose_difference(a: &Iso3, b: &Iso3) -> (f64, f64) {
    let angle = a.rotation.angle_to(&b.rotation);
    let dist = (a.translation.vector - b.translation.vector).norm();
    (angle, dist)
}

/// The intersection parameter `s` of the ray `origin + s·dir` with the plane `n·p + d = 0`,
/// or `None` if the ray is parallel to the plane.
pub fn ray_plane(
    origin: &Point3<f64>,
    dir: &Vector3<f64>,
    n: &Vector3<f64>,
    d: f64,
) -> Option<f64> {
    let denom = n.dot(dir);
    if denom.abs() < 1e-15 {
        return None;
    }
    Some(-(n.dot(&origin.coords) + d) / denom)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotvec_round_trip() {
        let rv = Vector3::new(-0.3087, 0.2362, 3.0369);
        let t = Vector3::new(29.19, 5.37, 62.64);
        let iso = iso_from_rotvec(rv, t);
        // 1e-12 rad: double precision on a round trip through a quaternion.
        assert!(
            (rotvec(&iso.rotation) - rv).norm() < 1e-12,
            "rotation vector round trip"
        );
        assert!((iso.translation.vector - t).norm() < 1e-12);
    }

    #[test]
    fn ray_plane_hits_and_misses() {
        let o = Point3::origin();
        let n = Vector3::z();
        let s = ray_plane(&o, &Vector3::new(0.0, 0.0, 2.0), &n, -10.0).expect("not parallel");
        assert!((s - 5.0).abs() < 1e-15);
        assert!(ray_plane(&o, &Vector3::x(), &n, -10.0).is_none());
    }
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

/// The standard deviations of a rotation vector's components, from the covariance `cov` of a
/// rotation perturbation δ about the left frame's axes (R' = exp(δ)·R), by the rotation
/// vector's Jacobian (central differences).
pub fn rotvec_sd(rotation: &UnitQuaternion<f64>, cov: &Matrix3<f64>) -> [f64; 3] {
    let h = 1e-6;
    let mut j = Matrix3::zeros();
    for k in 0..3 {
        let mut e = Vector3::zeros();
        e[k] = h;
        let plus = rotvec(&(UnitQuaternion::from_scaled_axis(e) * rotation));
        let minus = rotvec(&(UnitQuaternion::from_scaled_axis(-e) * rotation));
        j.set_column(k, &((plus - minus) / (2.0 * h)));
    }
    let c = j * cov * j.transpose();
    std::array::from_fn(|k| c[(k, k)].max(0.0).sqrt())
}

/// A plane `n·p + d = 0` with `|n| = 1`, in the frame its user names (the laser plane is in the
/// camera frame, with `d < 0` for a plane in front of the camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub d_mm: f64,
}

impl Plane {
    /// Signed distance of `p` from the plane, mm (positive on the side the normal points to).
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) + self.d_mm
    }

    /// Where the ray `s·ray` (s > 0, from the origin, any length) meets the plane; `None` when
    /// it runs parallel to it or meets it behind the origin.
    pub fn intersect_ray(&self, ray: &Vector3<f64>) -> Option<Point3<f64>> {
        let denom = self.normal.dot(ray);
        if denom.abs() < 1e-12 {
            return None;
        }
        let s = -self.d_mm / denom;
        (s > 0.0).then(|| Point3::from(ray * s))
    }
}
