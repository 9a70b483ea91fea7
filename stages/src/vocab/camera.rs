//! The camera `intrinsics` estimated from the views, and each view's own pose.

use nalgebra::Vector2;
use robocal_core::camera::Camera;
use robocal_core::geometry::Iso3;
use robocal_core::solve::params::CAMERA_LEN;

/// The camera estimated from the board views alone.
#[derive(Debug, Clone)]
pub struct CameraEstimate {
    pub camera: Camera,
    /// Standard deviations of `[fu, fv, u0, v0, k1, k2, p1, p2]`; 0 for fixed coefficients.
    pub camera_sd: [f64; CAMERA_LEN],
    /// `A_i = T_C←W` of every view, in input order.
    pub poses: Vec<Iso3>,
    /// Reprojection RMS of every view, pixels.
    pub view_rms_px: Vec<f64>,
    /// Reprojection RMS over all views, pixels.
    pub rms_px: f64,
    /// Corrected observations (centroid bias removed), per view.
    pub corrected: Vec<Vec<Vector2<f64>>>,
}

/// Each identified view's own A_i = T_C←W (from the camera alone), in the order of
/// [`super::Views::views`].
#[derive(Debug, Clone)]
pub struct Poses(pub Vec<Iso3>);
