//! The three kinds of image a session holds, each rendered from the [`World`] seen from its
//! pose: the board image (laser off), the stripe image (laser on, the same pose, its own
//! ambient light) and the scan image (the laser across the reference sphere).

use nalgebra::Vector3;
use robocal_core::geometry::Iso3;

use super::world::World;
use super::{EDGE_SAMPLES, Frame, RayLut, STRIPE_SAMPLES, Sample, render_with};
use crate::preset::Cell;

/// A ball that stands in the scene: centre (world frame, mm), radius, albedo.
pub type Ball = (Vector3<f64>, f64, f64);

const NOTHING: Sample = Sample {
    ambient: 0.0,
    laser: 0.0,
    samples: 1,
};

/// The board image (laser off), as float grey levels; `balls` stand in the scene too (the
/// reference sphere, where it stands in view).
pub fn board_image(cell: &Cell, lut: &RayLut, pose_cam_world: &Iso3, balls: &[Ball]) -> Frame {
    let world = World::new(cell, pose_cam_world, balls);
    let level = cell.look.board_level;
    let (frame, _) = render_with(cell, lut, cell.look.gradient, |n| match world.hit(n) {
        Some(h) => {
            let samples = if h.any_edge_mm() < world.view.footprint(h.range_mm, h.cos_view) {
                EDGE_SAMPLES
            } else {
                1
            };
            Sample {
                ambient: level * h.albedo,
                laser: 0.0,
                samples,
            }
        }
        None => NOTHING,
    });
    frame
}

/// The ambient light's gradient in stripe and scan images.
fn stripe_gradient(cell: &Cell) -> [f64; 2] {
    cell.look.stripe_gradient.unwrap_or(cell.look.gradient)
}

/// The stripe image (laser on, same pose, its own ambient light), before speckle: total and
/// laser.
pub fn stripe_image(
    cell: &Cell,
    lut: &RayLut,
    pose_cam_world: &Iso3,
    balls: &[Ball],
) -> (Frame, Frame) {
    let world = World::new(cell, pose_cam_world, balls);
    let ambient = cell.look.board_level * cell.look.ambient_factor;
    let sigma = cell.look.sheet_sigma_mm;
    render_with(cell, lut, stripe_gradient(cell), |n| match world.hit(n) {
        Some(h) => {
            let fp = world.view.footprint(h.range_mm, h.cos_view);
            let samples = if h.any_edge_mm() < fp {
                EDGE_SAMPLES
            } else if world.near_sheet(&h, 6.0 * sigma + 2.0 * fp) {
                STRIPE_SAMPLES
            } else {
                1
            };
            Sample {
                ambient: ambient * h.albedo,
                laser: world.laser_returned(&h),
                samples,
            }
        }
        None => NOTHING,
    })
}

/// A scan image: the laser sheet on the sphere and on the table (and the board, when in view),
/// nearest surface per pixel, the sphere shadowing the table from the projector. Returns total
/// and laser.
pub fn scan_image(
    cell: &Cell,
    lut: &RayLut,
    pose_cam_world: &Iso3,
    sphere_centre_world: &Vector3<f64>,
    radius_mm: f64,
) -> (Frame, Frame) {
    let sphere = [(*sphere_centre_world, radius_mm, cell.look.sphere_albedo)];
    let world = World::new(cell, pose_cam_world, &sphere);
    let ambient = cell.look.board_level * cell.look.ambient_factor;
    let sigma = cell.look.sheet_sigma_mm;
    let k = &cell.camera.intrinsics;
    let f_px = k.fu.min(k.fv);
    render_with(cell, lut, stripe_gradient(cell), |n| match world.hit(n) {
        Some(h) => {
            // The sphere's silhouette, the plate's outline and the stripe get several samples.
            let fp = 1.5 * h.p_c.norm() / f_px;
            let samples = if world.near_sheet(&h, 6.0 * sigma + fp)
                || h.silhouette_mm < fp
                || h.outline_mm < fp
            {
                STRIPE_SAMPLES
            } else {
                1
            };
            Sample {
                ambient: ambient * h.albedo,
                laser: world.laser_returned(&h),
                samples,
            }
        }
        None => NOTHING,
    })
}
