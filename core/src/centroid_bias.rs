//! The perspective bias of circle centroids.
//!
//! A circle seen in perspective (and through lens distortion) images to a region whose centroid
//! is not the image of the circle's centre: the near half of the circle is magnified more than
//! the far half. On the paper's geometry the offset is 0.07–0.15 px, ten times the noise of a
//! good centroid. The detector measures region centroids (the gravity method); the solvers
//! predict them here, by projecting the circle's rim through the full camera model and taking
//! the area centroid of the resulting polygon (Green's theorem), and compare like with like:
//! `observed − offset` is an unbiased measurement of the projected centre.

use std::sync::LazyLock;

use nalgebra::{Point3, Vector2};

use crate::camera::Camera;
use crate::geometry::Iso3;

/// Rim samples. The inscribed polygon's centroid differs from the curve's by a series in even
/// powers of the samples' spacing, `c₂·h² + c₄·h⁴ + …`: the centroids of the 64-gon and of the
/// 32-gon of every other sample give `(4·C₆₄ − C₃₂)/3` (Richardson), rid of the h² term. On a
/// board tilted 57° under strong distortion that is 6e-7 px from the curve's centroid, where
/// the 128-gon alone, twice the projections, was 5e-5 px (unit-tested below). An error common
/// to every circle moves the calibration coherently: 5e-5 px moved the `paper` session's Z by
/// 0.07 of its standard deviation, and 6e-7 px moves it by about a thousandth.
const RIM_SAMPLES: usize = 64;

/// The rim's directions `(cos a, sin a)` at `a = 2πk/N`: the same for every circle, so computed
/// once: the sines and cosines were half of this function's instructions.
static UNIT_RIM: LazyLock<[Vector2<f64>; RIM_SAMPLES]> = LazyLock::new(|| {
    std::array::from_fn(|k| {
        let a = std::f64::consts::TAU * k as f64 / RIM_SAMPLES as f64;
        Vector2::new(a.cos(), a.sin())
    })
});

/// Centroid of the image of a disc minus the image of its centre, pixels. `None` if any rim
/// point falls behind the camera.
pub fn offset(
    camera: &Camera,
    pose_cam_world: &Iso3,
    centre_mm: Vector2<f64>,
    radius_mm: f64,
) -> Option<Vector2<f64>> {
    let centre = camera.project(&(pose_cam_world * Point3::new(centre_mm.x, centre_mm.y, 0.0)))?;
    let mut rim = [Vector2::zeros(); RIM_SAMPLES];
    for (out, unit) in rim.iter_mut().zip(UNIT_RIM.iter()) {
        let w = centre_mm + unit * radius_mm;
        *out = camera.project(&(pose_cam_world * Point3::new(w.x, w.y, 0.0)))? - centre;
    }
    // Coordinates relative to the centre's image, for precision.
    let fine = polygon_centroid(rim.iter().copied(), RIM_SAMPLES)?;
    let coarse = polygon_centroid(rim.iter().step_by(2).copied(), RIM_SAMPLES / 2)?;
    Some((4.0 * fine - coarse) / 3.0)
}

/// Area centroid of the closed polygon of `n` vertices (Green's theorem); `None` if its area
/// vanishes.
fn polygon_centroid(
    vertices: impl Iterator<Item = Vector2<f64>> + Clone,
    n: usize,
) -> Option<Vector2<f64>> {
    let next = vertices.clone().cycle().skip(1);
    let (mut area2, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for (p, q) in vertices.zip(next).take(n) {
        let cross = p.x * q.y - q.x * p.y;
        area2 += cross;
        cx += (p.x + q.x) * cross;
        cy += (p.y + q.y) * cross;
    }
    if area2.abs() < 1e-300 {
        return None;
    }
    Some(Vector2::new(cx, cy) / (3.0 * area2))
}

/// Removes the predicted bias from a view's observed centroids, where the view gives the
/// circles' radii (points without a radius, or whose rim leaves the camera's front, keep the
/// value in `corrected`).
pub fn correct_view(
    camera: &Camera,
    pose_cam_world: &Iso3,
    view: &crate::observation::ViewObs,
    corrected: &mut [Vector2<f64>],
) {
    for (k, out) in corrected.iter_mut().enumerate() {
        let r = view.radius_mm.get(k).copied().unwrap_or(0.0);
        if r > 0.0
            && let Some(d) = offset(camera, pose_cam_world, view.world_mm[k], r)
        {
            *out = view.pixel[k] - d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Distortion, Intrinsics};
    use crate::geometry::iso_from_rotvec;
    use nalgebra::Vector3;

    #[test]
    fn fronto_parallel_circle_has_no_bias_and_tilted_has_some() {
        let cam = Camera {
            intrinsics: Intrinsics {
                fu: 1200.0,
                fv: 1200.0,
                u0: 320.0,
                v0: 240.0,
            },
            distortion: Distortion::default(),
        };
        let front = iso_from_rotvec(Vector3::zeros(), Vector3::new(0.0, 0.0, 100.0));
        let o = offset(&cam, &front, Vector2::zeros(), 2.0).expect("in front");
        // On the axis and fronto-parallel the image is a circle centred on the centre's image.
        assert!(o.norm() < 1e-12, "{o:?}");
        let tilted = iso_from_rotvec(Vector3::new(0.5, 0.0, 0.0), Vector3::new(0.0, 0.0, 100.0));
        let o = offset(&cam, &tilted, Vector2::zeros(), 2.0).expect("in front");
        // Order of magnitude of the paper's 0.07–0.15 px on a tilted board.
        assert!(o.norm() > 0.01 && o.norm() < 1.0, "{o:?}");
    }

    /// The centroid of the image of a disc on a board tilted 57°, near the image corner,
    /// under strong distortion: the 4096-gon's centroid (its own error 5e-8 px, the h²
    /// series) against the 64/32 extrapolation, which holds it to 2e-6 px; the 64-gon alone
    /// is 2e-4 px off, so the test fails without the extrapolation.
    #[test]
    fn extrapolated_centroid_matches_a_fine_polygon() {
        let cam = Camera {
            intrinsics: Intrinsics {
                fu: 2000.0,
                fv: 2000.0,
                u0: 384.0,
                v0: 288.0,
            },
            distortion: Distortion {
                k1: -0.25,
                k2: 0.15,
                p1: 1e-3,
                p2: -8e-4,
            },
        };
        let pose = iso_from_rotvec(
            Vector3::new(0.9, 0.4, 0.1),
            Vector3::new(-60.0, 40.0, 350.0),
        );
        for centre in [
            Vector2::zeros(),
            Vector2::new(80.0, 60.0),
            Vector2::new(-90.0, 70.0),
        ] {
            let fine = {
                let n = 4096;
                let c = cam
                    .project(&(pose * Point3::new(centre.x, centre.y, 0.0)))
                    .expect("in front");
                let rim = (0..n).map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / n as f64;
                    let w = centre + 5.0 * Vector2::new(a.cos(), a.sin());
                    cam.project(&(pose * Point3::new(w.x, w.y, 0.0)))
                        .expect("in front")
                        - c
                });
                polygon_centroid(rim.collect::<Vec<_>>().into_iter(), n).expect("an area")
            };
            let o = offset(&cam, &pose, centre, 5.0).expect("in front");
            assert!((o - fine).norm() < 2e-6, "{o:?} against {fine:?}");
            assert!(fine.norm() > 0.02, "a bias to measure: {fine:?}");
        }
    }
}
