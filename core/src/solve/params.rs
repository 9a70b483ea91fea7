//! How cameras and rigid transforms are laid out in a solver's parameter vector.
//!
//! - A camera is 8 numbers `[fu, fv, u0, v0, k1, k2, p1, p2]` (pixels, dimensionless); the
//!   distortion model fixes the coefficients it does not have at zero.
//! - A rigid transform is 6 numbers `[δr (3, radians), t (3, mm)]` around a reference rotation
//!   `R0` chosen when the problem is built: `R = exp(δr)·R0`. The perturbation is small near the
//!   start, so no rotation vector ever nears π (where axis–angle is singular), and the
//!   covariance of `δr` is that of the rotation about the axes of the outer frame.

use crate::dual::{Real, v3};
use nalgebra::{UnitQuaternion, Vector2, Vector3};

use crate::camera::{Camera, Distortion, Intrinsics};
use crate::geometry::Iso3;

/// Parameters per camera.
pub const CAMERA_LEN: usize = 8;
/// Parameters per rigid transform.
pub const POSE_LEN: usize = 6;

/// The distortion models `intrinsics` and `joint_refine` can estimate.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "lowercase")]
pub enum DistortionModel {
    /// Pinhole, no distortion.
    None,
    /// The paper's single radial coefficient `k` (= k1).
    K1,
    /// Radial k1, k2.
    K1K2,
    /// Radial k1, k2 and tangential p1, p2 (OpenCV with k3 = 0): the session format's full model.
    #[default]
    K1K2P1P2,
}

impl DistortionModel {
    /// Which of `[k1, k2, p1, p2]` the model estimates.
    pub fn free(self) -> [bool; 4] {
        match self {
            Self::None => [false; 4],
            Self::K1 => [true, false, false, false],
            Self::K1K2 => [true, true, false, false],
            Self::K1K2P1P2 => [true; 4],
        }
    }

    /// The YAML / JSON name.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::K1 => "k1",
            Self::K1K2 => "k1_k2",
            Self::K1K2P1P2 => "k1_k2_p1_p2",
        }
    }
}

/// The camera as 8 parameters.
pub fn camera_params(c: &Camera) -> [f64; CAMERA_LEN] {
    let (k, d) = (&c.intrinsics, &c.distortion);
    [k.fu, k.fv, k.u0, k.v0, d.k1, d.k2, d.p1, d.p2]
}

/// The camera from 8 parameters.
pub fn camera_from(x: &[f64]) -> Camera {
    Camera {
        intrinsics: Intrinsics {
            fu: x[0],
            fv: x[1],
            u0: x[2],
            v0: x[3],
        },
        distortion: Distortion {
            k1: x[4],
            k2: x[5],
            p1: x[6],
            p2: x[7],
        },
    }
}

/// Which camera parameters are fixed under a distortion model.
pub fn camera_fixed(model: DistortionModel) -> [bool; CAMERA_LEN] {
    let f = model.free();
    [false, false, false, false, !f[0], !f[1], !f[2], !f[3]]
}

/// A transform parametrised around a reference rotation.
#[derive(Debug, Clone, Copy)]
pub struct PoseParam {
    pub rot0: UnitQuaternion<f64>,
}

impl PoseParam {
    /// The parameter block (δr = 0) and its parametrisation for a starting transform.
    pub fn new(start: &Iso3) -> (Self, [f64; POSE_LEN]) {
        let t = start.translation.vector;
        (
            Self {
                rot0: start.rotation,
            },
            [0.0, 0.0, 0.0, t.x, t.y, t.z],
        )
    }

    /// The transform of a parameter block.
    pub fn pose(&self, x: &[f64]) -> Iso3 {
        let dr = Vector3::new(x[0], x[1], x[2]);
        Iso3::from_parts(
            Vector3::new(x[3], x[4], x[5]).into(),
            UnitQuaternion::from_scaled_axis(dr) * self.rot0,
        )
    }
}

/// A unit normal parametrised by two tangent coordinates around a reference normal.
#[derive(Debug, Clone, Copy)]
pub struct NormalParam {
    pub n0: Vector3<f64>,
    pub e1: Vector3<f64>,
    pub e2: Vector3<f64>,
}

impl NormalParam {
    pub fn new(n0: Vector3<f64>) -> Self {
        let n0 = n0.normalize();
        let helper = if n0.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let e1 = n0.cross(&helper).normalize();
        let e2 = n0.cross(&e1);
        Self { n0, e1, e2 }
    }

    pub fn normal(&self, ab: Vector2<f64>) -> Vector3<f64> {
        let [x, y, z] = self.normal_model(ab.x, ab.y);
        Vector3::new(x, y, z)
    }

    /// [`Self::normal`] over any [`Real`] (dual numbers for a Jacobian).
    pub fn normal_model<T: Real>(&self, a: T, b: T) -> [T; 3] {
        v3::normalize(v3::add(
            v3::c(&self.n0),
            v3::add(v3::scale(v3::c(&self.e1), a), v3::scale(v3::c(&self.e2), b)),
        ))
    }
}
