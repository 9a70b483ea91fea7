//! The board views of a session: what `circles` identified, and what became of each pose.

use robocal_core::geometry::Iso3;
pub use robocal_core::observation::ViewObs;

/// The board views of a session, per pose.
#[derive(Debug, Clone)]
pub struct Views {
    /// The identified views (raw centroids with the circles' radii).
    pub views: Vec<ViewObs>,
    /// One entry per board image, used or not, with the reason when not.
    pub poses: Vec<PoseResult>,
    /// Decoder warnings (JPEG, …), once each.
    pub warnings: Vec<String>,
}

/// What became of one pose.
#[derive(Debug, Clone)]
pub struct PoseResult {
    pub pose: usize,
    /// Why the view was left out; `None` when used.
    pub rejected: Option<String>,
    /// A_i = T_C←W: from the final calibration (through the chain with a robot).
    pub pose_cam_world: Option<Iso3>,
    /// The view's own A_i (camera calibration alone).
    pub own_pose_cam_world: Option<Iso3>,
    pub reprojection_rms_px: Option<f64>,
    pub circles: usize,
    /// Stripe centres measured, and why none were (when the pose has a stripe image).
    pub stripe_points: usize,
    pub stripe_problem: Option<String>,
}

impl PoseResult {
    /// A pose before any stage but the detector has looked at it.
    pub fn new(pose: usize) -> Self {
        Self {
            pose,
            rejected: None,
            pose_cam_world: None,
            own_pose_cam_world: None,
            reprojection_rms_px: None,
            circles: 0,
            stripe_points: 0,
            stripe_problem: None,
        }
    }
}
