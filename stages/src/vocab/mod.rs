//! The vocabulary: every value that flows between the stages of one session's run, and the
//! port types that name them. It depends on the core alone; stage files depend on the core and
//! on this, never on each other.
//!
//! A pipeline runs its graph once per session, so every port carries a session-level value: all
//! the board views of the session, all its stripe centres, one camera. Image-level work
//! (`decode`, `circles`, `stripe`) is mapped over a session's images: `decode` yields
//! [`Images`], a lazy set that consumers decode one image at a time, in parallel, and drop
//! after use, so a node never holds a session's pixels.
//!
//! The implicit source node `session` offers the session's own data ([`Source`]). A port the
//! session lacks (no stripe images, no robot, no scan) is absent; a node whose required input
//! is absent does not run, and its outputs are absent in turn: a bench session run through the
//! nightly graph calibrates without hand–eye, scan or sphere.
//!
//! Each value is shared (`Arc`): a node's output is read by its consumers without copies.
//!
//! - [`images`]: image files of one role, and the lazy set of their decoded rasters;
//! - [`views`]: the board views `circles` identified, and what became of each pose;
//! - [`camera`]: the camera `intrinsics` estimated, and each view's own pose;
//! - [`robot`]: the robot's poses and encoder readings;
//! - [`laser`]: stripe centres and the laser plane fitted to them;
//! - [`calibration`]: the hand–eye result and the session's calibration;
//! - [`scan`]: the scan's point cloud and the sphere measured from it;
//! - [`source`]: the session's own data, as the source node offers it;
//! - [`ports`]: the port types, which name the types above, and [`Value`], what a port carries.

pub mod calibration;
pub mod camera;
pub mod images;
pub mod laser;
pub mod ports;
pub mod robot;
pub mod scan;
pub mod source;
pub mod views;

pub use calibration::{Calibration, HandEye, relabel_view};
pub use camera::{CameraEstimate, Poses};
pub use images::{ImagePaths, Images};
pub use laser::{LaserPlane, StripeCentres};
pub use ports::{Port, PortType, SOURCE, TYPES, Value, source_values};
pub use robot::{JointReadings, RobotPoses};
pub use scan::{FramePoints, PointCloud, Scan};
pub use source::Source;
pub use views::{Dropped, PoseResult, Views};

/// Adds warnings to a list, each once (the same JPEG warning comes from every image).
pub fn add_warnings(list: &mut Vec<String>, new: impl IntoIterator<Item = String>) {
    for w in new {
        if !list.contains(&w) {
            list.push(w);
        }
    }
}
