//! Where the camera goes: calibration views of the board and a scan sweep across the sphere,
//! and the robot joint readings that put it there (numerical inverse kinematics).
//!
//! Calibration views look at the board from the cell's tilt range off its normal (15–35° for
//! the presets), at azimuths spread round
//! the circle and with different rotations about the optical axis, so that the relative
//! rotations between poses have well-spread axes (what AX = ZB needs). Every view keeps the
//! whole board in the image and the laser stripe across the board.

use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use robocal_core::geometry::Iso3;
use robocal_core::kinematics::DhChain;

use crate::preset::Cell;
use crate::rng::Rng;
use crate::{Error, Result};

/// Camera pose looking along `dir_world` (unit, the optical axis) from `centre_world`, rolled
/// by `roll_rad` about the axis; returns T_C←W.
pub fn look_along(centre_world: Vector3<f64>, dir_world: Vector3<f64>, roll_rad: f64) -> Iso3 {
    let z = dir_world.normalize();
    // Reference x: the world x axis made perpendicular to z (world y if z is near x).
    let seed = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x0 = (seed - z * z.dot(&seed)).normalize();
    let y0 = z.cross(&x0);
    let x = x0 * roll_rad.cos() + y0 * roll_rad.sin();
    let y = z.cross(&x);
    let rot_world_cam = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let pose_world_cam = Iso3::from_parts(
        centre_world.into(),
        UnitQuaternion::from_rotation_matrix(&rot_world_cam),
    );
    pose_world_cam.inverse()
}

/// The circles' extreme points, which must all be in view.
fn circle_outline_points(cell: &Cell) -> Vec<Point3<f64>> {
    let t = &cell.target;
    let mut pts = Vec::new();
    for r in 0..t.rows {
        for c in 0..t.cols {
            let rad = t.circle_diameter_mm(r, c) / 2.0;
            let (x, y) = (f64::from(c) * t.pitch_mm, f64::from(r) * t.pitch_mm);
            for k in 0..8 {
                let a = f64::from(k) * std::f64::consts::FRAC_PI_4;
                pts.push(Point3::new(x + rad * a.cos(), y + rad * a.sin(), 0.0));
            }
        }
    }
    pts
}

/// Whether a view keeps every circle `margin_px` inside the image.
pub fn board_in_view(cell: &Cell, pose_cam_world: &Iso3, margin_px: f64) -> bool {
    circle_outline_points(cell).iter().all(|p| {
        cell.camera
            .project(&(pose_cam_world * p))
            .is_some_and(|uv| {
                uv.x >= margin_px
                    && uv.y >= margin_px
                    && uv.x <= f64::from(cell.width) - 1.0 - margin_px
                    && uv.y <= f64::from(cell.height) - 1.0 - margin_px
            })
    })
}

/// Length (mm) of the laser line on the board inside the grid rectangle.
pub fn stripe_length_on_grid(cell: &Cell, pose_cam_world: &Iso3) -> f64 {
    // Laser plane n·p_c + d = 0 in world coordinates: n_w = Rᵀn, d_w = d + n·t.
    let n_c = cell.laser_plane.normal;
    let n_w = pose_cam_world.rotation.inverse() * n_c;
    let d_w = cell.laser_plane.d_mm + n_c.dot(&pose_cam_world.translation.vector);
    // On z = 0: n_w.x·x + n_w.y·y + d_w = 0; clip the line to the grid rectangle.
    let t = &cell.target;
    let (w, h) = (
        f64::from(t.cols - 1) * t.pitch_mm,
        f64::from(t.rows - 1) * t.pitch_mm,
    );
    let (a, b) = (n_w.x, n_w.y);
    let mut hits: Vec<(f64, f64)> = Vec::new();
    if b.abs() > 1e-12 {
        for x in [0.0, w] {
            let y = -(a * x + d_w) / b;
            if (0.0..=h).contains(&y) {
                hits.push((x, y));
            }
        }
    }
    if a.abs() > 1e-12 {
        for y in [0.0, h] {
            let x = -(b * y + d_w) / a;
            if (0.0..=w).contains(&x) {
                hits.push((x, y));
            }
        }
    }
    let mut best: f64 = 0.0;
    for i in 0..hits.len() {
        for j in i + 1..hits.len() {
            best = best
                .max(((hits[i].0 - hits[j].0).powi(2) + (hits[i].1 - hits[j].1).powi(2)).sqrt());
        }
    }
    best
}

/// The laser sheet must meet the board at this angle at least, or the stripe smears into a
/// broad, dim band (as an operator would see and avoid).
const MIN_SHEET_ANGLE_DEG: f64 = 25.0;

/// Angle (degrees) between the laser plane and the board plane in a view.
pub fn sheet_incidence_deg(cell: &Cell, pose_cam_world: &Iso3) -> f64 {
    let board_normal_c = pose_cam_world.rotation * Vector3::z();
    let c = cell.laser_plane.normal.dot(&board_normal_c).abs().min(1.0);
    c.acos().to_degrees()
}

/// Whether the laser's projector stands on the board's front (the camera's side) in a view,
/// so that the sheet lights the face the camera sees.
pub fn projector_in_front(cell: &Cell, pose_cam_world: &Iso3) -> bool {
    let projector_c = crate::render::projector_position(cell);
    let projector_w = pose_cam_world.inverse() * Point3::from(projector_c);
    projector_w.z < 0.0
}

/// `n` calibration views T_C←W of the board, each one the robot reaches (`reachable`).
pub fn calibration_views(
    cell: &Cell,
    n: usize,
    rng: &mut Rng,
    reachable: &dyn Fn(&Iso3) -> bool,
) -> Result<Vec<Iso3>> {
    let t = &cell.target;
    let centre = Vector3::new(
        f64::from(t.cols - 1) * t.pitch_mm / 2.0,
        f64::from(t.rows - 1) * t.pitch_mm / 2.0,
        0.0,
    );
    let min_stripe = 0.5 * f64::from(t.rows.min(t.cols) - 1) * t.pitch_mm;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut views = Vec::with_capacity(n);
    for i in 0..n {
        let mut found = None;
        for attempt in 0..1000 {
            // First within this view's share of the tilt range and near its golden-angle
            // azimuth; if that finds nothing, anywhere in the range and all round.
            let spread = attempt >= 300;
            let tilt_frac = if spread {
                rng.uniform()
            } else {
                (i as f64 + rng.uniform()) / n as f64
            };
            let [t0, t1] = cell.view_tilt_deg;
            let tilt = (t0 + (t1 - t0) * tilt_frac).to_radians();
            let azimuth = if spread {
                rng.range(0.0, std::f64::consts::TAU)
            } else {
                i as f64 * golden + rng.range(-0.3, 0.3)
            };
            let roll = rng.range(-0.6, 0.6)
                + if i % 2 == 0 {
                    0.0
                } else {
                    std::f64::consts::FRAC_PI_2 * 0.5
                };
            let dist = cell.view_distance_mm * rng.range(0.97, 1.05);
            let aim =
                centre + Vector3::new(rng.range(-0.1, 0.1), rng.range(-0.1, 0.1), 0.0) * t.pitch_mm;
            // Toward the board (+z_w) from the −z side, tilted by `tilt` toward `azimuth`.
            let dir = Vector3::new(
                tilt.sin() * azimuth.cos(),
                tilt.sin() * azimuth.sin(),
                tilt.cos(),
            );
            let pose = look_along(aim - dir * dist, dir, roll);
            if board_in_view(cell, &pose, 8.0)
                && stripe_length_on_grid(cell, &pose) >= min_stripe
                && sheet_incidence_deg(cell, &pose) >= MIN_SHEET_ANGLE_DEG
                && projector_in_front(cell, &pose)
                && reachable(&pose)
            {
                found = Some(pose);
                break;
            }
        }
        views.push(found.ok_or_else(|| {
            Error::Geometry(format!(
                "no view {i} keeps the whole board in the image with the stripe across it"
            ))
        })?);
    }
    Ok(views)
}

/// The scan sweep: `n` camera poses T_C←W looking straight down at the sphere, moving so that
/// the laser plane crosses the whole sphere and the table on both sides.
pub fn scan_views(
    cell: &Cell,
    sphere_centre_world: &Vector3<f64>,
    radius_mm: f64,
    n: usize,
) -> Vec<Iso3> {
    let plane = &cell.laser_plane;
    // Depth at which the laser plane crosses the optical axis.
    let z0 = -plane.d_mm / plane.normal.z;
    let down = Vector3::z();
    let base = look_along(*sphere_centre_world - down * z0, down, 0.0);
    let rot_world_cam = base.rotation.inverse();
    let n_w = rot_world_cam * plane.normal;
    let sweep = Vector3::new(n_w.x, n_w.y, 0.0).normalize();
    // Moving the camera by s along `sweep` changes the sphere centre's signed distance to the
    // plane by −s·(n_w·sweep); cover ±1.3 R of it.
    let rate = n_w.dot(&sweep);
    let half = 1.3 * radius_mm / rate;
    (0..n)
        .map(|k| {
            let s = if n == 1 {
                0.0
            } else {
                -half + 2.0 * half * k as f64 / (n - 1) as f64
            };
            look_along(*sphere_centre_world - down * z0 + sweep * s, down, 0.0)
        })
        .collect()
}

/// Encoder readings (degrees) that put the flange at `pose_base_flange` on the true robot,
/// starting from `previous` when given. Tries a spread of seeds for the first pose.
pub fn joints_for(
    chain_true: &DhChain,
    pose_base_flange: &Iso3,
    previous: Option<&[f64; 6]>,
) -> Result<[f64; 6]> {
    let mut seeds: Vec<[f64; 6]> = Vec::new();
    if let Some(p) = previous {
        seeds.push(*p);
    }
    // Seeds are joint angles θ; the solver works in encoder readings, θ + θ0.
    let j1 = pose_base_flange
        .translation
        .vector
        .y
        .atan2(pose_base_flange.translation.vector.x)
        .to_degrees();
    for j2 in [0.0, -30.0, 30.0] {
        for j3 in [0.0, -30.0, 30.0] {
            for j5 in [-90.0, 90.0, 0.0] {
                let theta = [j1, j2, j3, 0.0, j5, 0.0];
                seeds.push(std::array::from_fn(|i| {
                    theta[i] + chain_true.rows[i].theta0_deg
                }));
            }
        }
    }
    Ok(chain_true.inverse(pose_base_flange, &seeds)?)
}
