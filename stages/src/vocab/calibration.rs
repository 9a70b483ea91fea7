//! The hand–eye result and the session's calibration.

use nalgebra::Vector2;
use robocal_core::camera::Camera;
use robocal_core::geometry::Iso3;
use robocal_core::observation::ViewObs;
use robocal_core::solve::joint::Refined;

use super::camera::CameraEstimate;
use super::laser::LaserPlane;
use super::views::PoseResult;

/// What `handeye` found: X and Z, and how far the robot can be trusted.
#[derive(Debug, Clone)]
pub struct HandEye {
    /// The linear (Kronecker) solution, (X, Z).
    pub linear: (Iso3, Iso3),
    /// X, Z refined on the images with the camera held; their uncertainty.
    pub refined: Refined,
    /// The robot's poses disagree with the images far beyond the image noise: `refined`
    /// then holds the pose-space X and Z.
    pub robot_inaccurate: bool,
    /// Reprojection RMS through the robot with the image-refined X, Z, pixels.
    pub chain_rms_px: f64,
    /// The `max_rms_ratio` it was judged by.
    pub max_rms_ratio: f64,
    /// Per view of the input, why its robot pose was left out (it disagrees with the others');
    /// `linear` and `refined` are of the views kept.
    pub dropped: Vec<Option<super::views::Dropped>>,
    /// Per view of the input, the board symmetry (world → world) its labels were turned by:
    /// the identity with markers; without them, what the robot resolved (`handeye`'s
    /// symmetry.rs). `refined` is of the relabelled views; `joint_refine` relabels the same.
    pub relabel: Vec<Iso3>,
}

/// A view's observations relabelled by the board symmetry `s` (world → world): each circle's
/// world point p becomes s·p (the view's own pose T_C←W becomes T_C←W·s⁻¹).
pub fn relabel_view(view: &ViewObs, s: &Iso3) -> ViewObs {
    let mut out = view.clone();
    for w in &mut out.world_mm {
        let p = s * nalgebra::Point3::new(w.x, w.y, 0.0);
        *w = Vector2::new(p.x, p.y);
    }
    out
}

/// The calibration of a session.
#[derive(Debug, Clone)]
pub struct Calibration {
    pub session_id: String,
    /// The camera from `intrinsics` alone (before the joint refinement).
    pub camera_alone: CameraEstimate,
    /// Linear AX = ZB solution, (X, Z).
    pub linear: Option<(Iso3, Iso3)>,
    /// X and Z refined with the camera held at `camera_alone` (stage `handeye`).
    pub hand_eye_stage: Option<Refined>,
    /// True when the robot's poses disagree with the images far beyond the image noise, so
    /// that X and Z come from the pose-space refinement and the camera from the images alone.
    pub robot_inaccurate: bool,
    /// The laser plane from `laser_plane` (before the joint refinement).
    pub plane_alone: Option<LaserPlane>,
    /// The final, jointly refined calibration.
    pub refined: Refined,
    pub poses: Vec<PoseResult>,
    pub warnings: Vec<String>,
    /// What the solvers saw, per used view: raw circle centroids, kept stripe centres, and
    /// the robot's T_B←H.
    pub views: Vec<ViewObs>,
    pub stripes: Vec<Vec<Vector2<f64>>>,
    pub robot: Option<Vec<Iso3>>,
}

impl Calibration {
    pub fn camera(&self) -> &Camera {
        &self.refined.camera
    }
}
