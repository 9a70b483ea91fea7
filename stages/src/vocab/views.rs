//! The board views of a session: what `circles` identified, and what became of each pose.
//!
//! A session degrades per pose: a pose whose board image cannot be read or identified, whose
//! robot pose disagrees with the rest, or whose stripe disagrees with the others' laser plane
//! is left out with a [`Dropped`] saying which stage left it out and why, and the session
//! calibrates from the others. It fails only when too few poses remain, and then names every
//! pose's reason.

use std::path::PathBuf;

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
    pub rejected: Option<Dropped>,
    /// A_i = T_C←W: from the final calibration (through the chain with a robot).
    pub pose_cam_world: Option<Iso3>,
    /// The view's own A_i (camera calibration alone).
    pub own_pose_cam_world: Option<Iso3>,
    pub reprojection_rms_px: Option<f64>,
    pub circles: usize,
    /// Stripe centres measured, and why none were, or why `laser_plane` left them out.
    pub stripe_points: usize,
    pub stripe_problem: Option<Dropped>,
}

/// Why a pose, or its stripe, was left out.
#[derive(Debug, Clone, PartialEq)]
pub struct Dropped {
    /// The kind of the stage that left it out (`circles`, `stripe`, `laser_plane`, `handeye`).
    pub stage: &'static str,
    pub reason: String,
    /// The file to blame, where one is (an image that cannot be decoded).
    pub file: Option<PathBuf>,
}

impl Dropped {
    pub fn new(stage: &'static str, reason: impl Into<String>) -> Self {
        Self {
            stage,
            reason: reason.into(),
            file: None,
        }
    }

    /// A stage's error on one pose: its message, and the file it names.
    pub fn error(stage: &'static str, e: &crate::Error) -> Self {
        Self {
            stage,
            reason: e.to_string(),
            file: e.file().map(std::path::Path::to_path_buf),
        }
    }
}

impl std::fmt::Display for Dropped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.stage, self.reason)
    }
}

/// Every pose's reason, `pose 3 (circles): …; pose 7 (handeye): …`, for the error of a
/// session that has too few poses left.
pub fn reasons<'a>(dropped: impl IntoIterator<Item = (usize, &'a Dropped)>) -> String {
    dropped
        .into_iter()
        .map(|(pose, d)| format!("pose {pose} ({}): {}", d.stage, d.reason))
        .collect::<Vec<_>>()
        .join("; ")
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
