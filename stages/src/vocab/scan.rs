//! The scan of the reference sphere: its point cloud, frame by frame, and the sphere measured
//! from it.

use nalgebra::{Point3, Vector2, Vector3};
use robocal_core::geometry::Iso3;
use robocal_core::point_model::Observed;

/// Points of one scan frame.
#[derive(Debug, Clone)]
pub struct FramePoints {
    pub frame: usize,
    /// In the base frame, mm.
    pub base_mm: Vec<Point3<f64>>,
    /// The stripe pixel of each point.
    pub pixels: Vec<Vector2<f64>>,
    /// Each point's stripe profile variance across the stripe, px² (empty when not measured).
    pub spread_px2: Vec<f64>,
    /// T_B←C of the frame (T_i·X).
    pub pose_base_cam: Iso3,
    /// Where the camera was (base frame, mm) and the laser plane's normal in the base frame:
    /// the geometry of every point of this frame.
    pub camera_base_mm: Point3<f64>,
    pub sheet_normal_base: Vector3<f64>,
    /// The robot's joint axes at the frame's readings (base frame; axis, origin in mm), as
    /// [`robocal_core::kinematics::DhChain::joint_axes`] gives them: how the frame's points
    /// move with its encoder readings. `None` when the session gives flange poses, not readings.
    pub joint_axes: Option<[(Vector3<f64>, Vector3<f64>); 6]>,
}

impl FramePoints {
    /// Keeps the points `keep` (given each point's index and position) holds, with their
    /// pixels and spreads.
    pub fn retain_by(&mut self, mut keep: impl FnMut(usize, &Point3<f64>) -> bool) {
        let held: Vec<bool> = self
            .base_mm
            .iter()
            .enumerate()
            .map(|(k, p)| keep(k, p))
            .collect();
        let mut k = 0;
        self.base_mm.retain(|_| (held[k], k += 1).0);
        k = 0;
        self.pixels
            .retain(|_| (held.get(k) == Some(&true), k += 1).0);
        k = 0;
        self.spread_px2
            .retain(|_| (held.get(k) == Some(&true), k += 1).0);
    }
}

/// The scan's points in the base frame, frame by frame.
#[derive(Debug, Clone)]
pub struct PointCloud {
    pub frames: usize,
    pub frames_without_stripe: Vec<(usize, String)>,
    pub points: Vec<FramePoints>,
}

/// The fitted sphere.
#[derive(Debug, Clone)]
pub struct Sphere {
    pub center_mm: Point3<f64>,
    pub diameter_mm: f64,
    pub center_sd_mm: [f64; 3],
    pub diameter_sd_mm: f64,
    /// PS = fitted − certified diameter (with a certificate).
    pub ps_mm: Option<f64>,
    /// PF = max − min radial residual.
    pub pf_mm: f64,
    pub rms_mm: f64,
    pub inliers: usize,
    pub points: usize,
    /// Indices (into the points given to the fit) of the points the fit kept.
    pub kept: Vec<usize>,
    /// The laser sheet's thickness and its effect, where the fit measured it.
    pub sheet: Option<SheetEffect>,
}

/// The laser sheet's thickness on the ball (`sphere_fit`'s module docs): measured, and what
/// its modelled bias would change in the fit, which the standard deviations include.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SheetEffect {
    /// The sheet's Gaussian σ across its plane, mm, as the scan's profile widths give it.
    pub sigma_mm: f64,
    /// What correcting each point for it would change in the diameter, mm, and the centre
    /// (the length of the change), mm.
    pub diameter_effect_mm: f64,
    pub centre_effect_mm: f64,
}

/// The scan of the reference sphere.
#[derive(Debug, Clone)]
pub struct Scan {
    pub frames: usize,
    /// Frames whose stripe could not be measured, with the reason.
    pub frames_without_stripe: Vec<(usize, String)>,
    pub points: Vec<FramePoints>,
    pub sphere: Sphere,
}

impl Scan {
    /// The points the sphere fit kept, as observed: stripe pixel and the frame's T_B←H
    /// (recovered from the frame's T_B←C with the X it was measured with).
    pub fn kept_observations(&self, hand_eye: &Iso3) -> Vec<Observed> {
        let mut obs = Vec::new();
        for f in &self.points {
            let t = f.pose_base_cam * hand_eye.inverse();
            obs.extend(f.pixels.iter().map(|&pixel| Observed {
                pixel,
                pose_base_flange: t,
            }));
        }
        self.sphere
            .kept
            .iter()
            .filter_map(|&k| obs.get(k).copied())
            .collect()
    }
}
