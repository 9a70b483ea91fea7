//! What the detectors measured, in the units the solvers take.

use nalgebra::Vector2;

/// Board points of one view: board-plane coordinates (mm, z = 0) and observed pixels.
#[derive(Debug, Clone, Default)]
pub struct ViewObs {
    /// The pose index in poses.csv.
    pub pose: usize,
    pub world_mm: Vec<Vector2<f64>>,
    /// Observed centroids, pixels.
    pub pixel: Vec<Vector2<f64>>,
    /// Radius of each circle (mm), for the centroid bias correction; empty for point targets
    /// (corners), which have no bias.
    pub radius_mm: Vec<f64>,
}
