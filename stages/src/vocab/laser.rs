//! The laser stripe: its centres in each image, and the laser plane fitted to them.

use std::collections::BTreeMap;

use nalgebra::Vector2;
use robocal_core::geometry::Plane;
use robocal_core::observation::ViewObs;

use super::views::Dropped;

/// Stripe centres per pose or scan-frame index, or why none were measured.
#[derive(Debug, Clone, Default)]
pub struct StripeCentres {
    pub by_index: BTreeMap<usize, std::result::Result<Vec<Vector2<f64>>, Dropped>>,
    /// Where the stripe stage measured them (scan frames): each centre's profile variance
    /// across the stripe, px², in the order of its centres.
    pub spread_px2: BTreeMap<usize, Vec<f64>>,
    pub warnings: Vec<String>,
}

impl StripeCentres {
    /// The centres of each view in `views` (empty where it has none), in their order.
    pub fn for_views(&self, views: &[ViewObs]) -> Vec<Vec<Vector2<f64>>> {
        views
            .iter()
            .map(|v| match self.by_index.get(&v.pose) {
                Some(Ok(c)) => c.clone(),
                _ => Vec::new(),
            })
            .collect()
    }
}

/// The laser plane fitted to the stripes on the board, in the camera frame.
#[derive(Debug, Clone)]
pub struct LaserPlane {
    pub plane: Plane,
    /// RMS distance of the kept points from the plane, mm.
    pub fit_rms_mm: f64,
    /// Per view, the stripe pixels kept.
    pub kept: Vec<Vec<Vector2<f64>>>,
    /// Per view, why its stripe was left out of the plane (it disagrees with the others'),
    /// where it was.
    pub dropped: Vec<Option<Dropped>>,
    pub points: usize,
}
