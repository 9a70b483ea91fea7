//! The renderer: board, stripe and scan images of a cell.
//!
//! Each pixel integrates the scene over its area: the pixel is split into S × S samples and
//! every sample's viewing ray comes from the exact inverse of the distortion model (a Newton
//! step from the interpolated inverse at the pixel centres, which converges to machine
//! precision). Pixels far from any edge or stripe are uniform and take one sample. Then the
//! optics blur the image (Gaussian defocus), speckle modulates the laser, Gaussian noise is
//! added and the result is quantised to 8 or 16 bits.
//!
//! Intensities are grey levels on the 8-bit scale until [`quantise`].

use nalgebra::{Matrix3, Point3, Vector2, Vector3};
use rayon::prelude::*;
use robocal_core::camera::Camera;
use robocal_core::geometry::Iso3;
use robocal_core::session::Polarity;

use crate::Result;
use crate::preset::Cell;
use crate::rng::Rng;

/// Samples per pixel side at the edge of a circle (256 samples: coverage to 1/256 of a pixel).
const EDGE_SAMPLES: usize = 16;
/// Samples per pixel side across the laser stripe (smooth, so a few suffice).
const STRIPE_SAMPLES: usize = 4;

/// A float image, row-major, grey levels on the 8-bit scale.
#[derive(Debug, Clone)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f64>,
}

impl Frame {
    pub fn at(&self, u: usize, v: usize) -> f64 {
        self.data[v * self.width + u]
    }
}

/// Undistorted normalised coordinates of every pixel centre, solved once per camera.
pub struct RayLut {
    camera: Camera,
    width: usize,
    height: usize,
    rays: Vec<Vector2<f64>>,
}

impl RayLut {
    pub fn new(camera: &Camera, width: u32, height: u32) -> Result<Self> {
        let (w, h) = (width as usize, height as usize);
        let rows: Vec<Result<Vec<Vector2<f64>>>> = (0..h)
            .into_par_iter()
            .map(|v| {
                (0..w)
                    .map(|u| Ok(camera.pixel_to_normalised(Vector2::new(u as f64, v as f64))?))
                    .collect::<Result<Vec<_>>>()
            })
            .collect();
        let mut rays = Vec::with_capacity(w * h);
        for r in rows {
            rays.extend(r?);
        }
        Ok(Self {
            camera: *camera,
            width: w,
            height: h,
            rays,
        })
    }

    /// The exact normalised coordinates of any image point: bilinear interpolation of the
    /// table as a start, then a Newton step on the distortion model.
    pub fn at(&self, u: f64, v: f64) -> Vector2<f64> {
        // The cell: `u.floor().max(0.0) as usize`, which the conversion is (it truncates, which
        // is the floor from 0 up, and gives 0 below 0 and for NaN) without a call of `floor`.
        let iu = (u as usize).min(self.width - 2);
        let iv = (v as usize).min(self.height - 2);
        let (fu, fv) = (u - iu as f64, v - iv as f64);
        let r = |a: usize, b: usize| self.rays[b * self.width + a];
        let start = r(iu, iv) * ((1.0 - fu) * (1.0 - fv))
            + r(iu + 1, iv) * (fu * (1.0 - fv))
            + r(iu, iv + 1) * ((1.0 - fu) * fv)
            + r(iu + 1, iv + 1) * (fu * fv);
        let d = self.camera.pixel_to_distorted(Vector2::new(u, v));
        let dist = &self.camera.distortion;
        // The bilinear start is within ~1e-8 (normalised) of the root, a pixel's spacing being
        // ~1e-3 and the inverse smooth; Newton converges quadratically, so one step lands at
        // ~1e-16: machine precision. (Checked against the exact inverse in the tests below.)
        match dist.jacobian(start).try_inverse() {
            Some(ji) => start - ji * (dist.distort(start) - d),
            None => start,
        }
    }

    /// Normalised coordinates of a pixel centre.
    pub fn centre(&self, u: usize, v: usize) -> Vector2<f64> {
        self.rays[v * self.width + u]
    }
}

/// The printed sheet extends this many pitches beyond the outer circle centres.
pub const BOARD_MARGIN_PITCHES: f64 = 1.5;

/// The printed board and the table around it, in world coordinates on z = 0. What a sample
/// asks of the target (its extent, the albedos, each circle's radius) is worked out once: an
/// edge pixel takes 256 samples.
struct Print {
    pitch_mm: f64,
    margin_mm: f64,
    /// The last column and row, as the nearest centre is clamped to them; times the pitch,
    /// the outer circle centres' extent.
    last: (f64, f64),
    ink: f64,
    paper: f64,
    table: f64,
    /// Radius of the circle in cell (row, col), mm, at `row · cols + col`.
    radius_mm: Vec<f64>,
    cols: usize,
}

impl Print {
    fn new(cell: &Cell) -> Self {
        let t = &cell.target;
        let look = &cell.look;
        let (ink, paper) = match t.polarity {
            Polarity::DarkOnLight => (look.dark_albedo, look.light_albedo),
            Polarity::LightOnDark => (look.light_albedo, look.dark_albedo),
        };
        let radius_mm = (0..t.rows)
            .flat_map(|r| (0..t.cols).map(move |c| (r, c)))
            .map(|(r, c)| t.circle_diameter_mm(r, c) / 2.0)
            .collect();
        Self {
            pitch_mm: t.pitch_mm,
            margin_mm: BOARD_MARGIN_PITCHES * t.pitch_mm,
            last: (f64::from(t.cols - 1), f64::from(t.rows - 1)),
            ink,
            paper,
            table: look.table_albedo,
            radius_mm,
            cols: t.cols as usize,
        }
    }

    /// Albedo at (x, y) on z = 0, and the distance (mm) to the nearest albedo edge.
    fn albedo(&self, x: f64, y: f64) -> (f64, f64) {
        let (w, h) = (self.last.0 * self.pitch_mm, self.last.1 * self.pitch_mm);
        let m = self.margin_mm;
        let border = (x + m).min(w + m - x).min(y + m).min(h + m - y);
        if border < 0.0 {
            return (self.table, -border);
        }
        let c = round(x / self.pitch_mm).clamp(0.0, self.last.0);
        let r = round(y / self.pitch_mm).clamp(0.0, self.last.1);
        let radius = self.radius_mm[r as usize * self.cols + c as usize];
        let d = ((x - c * self.pitch_mm).powi(2) + (y - r * self.pitch_mm).powi(2)).sqrt();
        let edge = (d - radius).abs().min(border);
        (if d < radius { self.ink } else { self.paper }, edge)
    }
}

/// `x.round()` (half away from zero) for |x| < 2⁵², without the call to `round` that the
/// baseline x86-64 target makes of it: the conversions truncate exactly there, and `x − t` is
/// exact. Beyond that range (never on the board), and for NaN, it is `x.round()` itself.
fn round(x: f64) -> f64 {
    if x.abs() >= 4_503_599_627_370_496.0 || x.is_nan() {
        return x.round();
    }
    // The sign copied so that a zero is −0 below 0, as `round` gives it.
    let t = (x as i64 as f64).copysign(x);
    if (x - t).abs() >= 0.5 {
        t + x.signum()
    } else {
        t
    }
}

/// Relative illumination at a pixel (the gradient across the image).
fn illumination(cell: &Cell, u: f64, v: f64) -> f64 {
    let g = cell.look.gradient;
    1.0 + g[0] * (u / f64::from(cell.width) - 0.5) + g[1] * (v / f64::from(cell.height) - 0.5)
}

/// Sample offsets within a pixel for S × S sampling.
fn offsets(s: usize) -> impl Iterator<Item = (f64, f64)> {
    (0..s * s).map(move |k| {
        (
            ((k % s) as f64 + 0.5) / s as f64 - 0.5,
            ((k / s) as f64 + 0.5) / s as f64 - 0.5,
        )
    })
}

/// What one ray sees: the ambient grey level, the laser's grey level, and how many samples
/// per pixel side the pixel needs if this ray is its centre (1 where it is uniform).
struct Sample {
    ambient: f64,
    laser: f64,
    samples: usize,
}

/// Renders by calling `shade` on each pixel's centre ray; where that asks for S > 1 samples the
/// pixel is re-shaded at S × S sub-pixel rays (their own `samples` are ignored). One closure
/// does both, so a centre ray's surface is found once. Returns (ambient + laser) and the laser
/// alone.
fn render_with<F>(cell: &Cell, lut: &RayLut, shade: F) -> (Frame, Frame)
where
    F: Fn(Vector2<f64>) -> Sample + Sync,
{
    let (w, h) = (cell.width as usize, cell.height as usize);
    let rows: Vec<(Vec<f64>, Vec<f64>)> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut amb = Vec::with_capacity(w);
            let mut las = Vec::with_capacity(w);
            for u in 0..w {
                let centre = shade(lut.centre(u, v));
                let s = centre.samples;
                let (mut a, mut l) = (centre.ambient, centre.laser);
                if s > 1 {
                    (a, l) = (0.0, 0.0);
                    for (du, dv) in offsets(s) {
                        let sub = shade(lut.at(u as f64 + du, v as f64 + dv));
                        a += sub.ambient;
                        l += sub.laser;
                    }
                    let k = (s * s) as f64;
                    a /= k;
                    l /= k;
                }
                let illum = illumination(cell, u as f64, v as f64);
                amb.push(a * illum);
                las.push(l);
            }
            (amb, las)
        })
        .collect();
    let mut ambient = Vec::with_capacity(w * h);
    let mut laser = Vec::with_capacity(w * h);
    for (a, l) in rows {
        ambient.extend(a);
        laser.extend(l);
    }
    let total: Vec<f64> = ambient.iter().zip(&laser).map(|(a, l)| a + l).collect();
    (
        Frame {
            width: w,
            height: h,
            data: total,
        },
        Frame {
            width: w,
            height: h,
            data: laser,
        },
    )
}

/// The board plane seen from a pose: ray → world point on z = 0, and the pixel's footprint.
struct BoardView<'a> {
    cell: &'a Cell,
    /// The camera's rotation in the world frame and the world's in the camera frame, as
    /// matrices (every sample's ray and point is turned by them), and the pose's translation.
    rot_world_cam: Matrix3<f64>,
    rot_cam_world: Matrix3<f64>,
    t_cam_world_mm: Vector3<f64>,
    centre_w: Vector3<f64>,
    print: Print,
}

impl<'a> BoardView<'a> {
    fn new(cell: &'a Cell, pose_cam_world: &Iso3) -> Self {
        let centre_w = pose_cam_world.inverse().translation.vector;
        Self {
            cell,
            rot_world_cam: pose_cam_world
                .rotation
                .inverse()
                .to_rotation_matrix()
                .into_inner(),
            rot_cam_world: pose_cam_world.rotation.to_rotation_matrix().into_inner(),
            t_cam_world_mm: pose_cam_world.translation.vector,
            centre_w,
            print: Print::new(cell),
        }
    }

    /// World point hit by the normalised ray `n`, its distance along the ray, and the cosine
    /// of the viewing angle; `None` if the ray misses the plane.
    fn hit(&self, n: Vector2<f64>) -> Option<(Vector3<f64>, f64, f64)> {
        let dir_w = self.rot_world_cam * Vector3::new(n.x, n.y, 1.0);
        if dir_w.z <= 1e-9 {
            return None;
        }
        let s = -self.centre_w.z / dir_w.z;
        let p = self.centre_w + dir_w * s;
        let len = dir_w.norm();
        Some((p, s * len, dir_w.z / len))
    }

    /// A world point in the camera frame.
    fn to_camera(&self, p_w: &Vector3<f64>) -> Vector3<f64> {
        self.rot_cam_world * p_w + self.t_cam_world_mm
    }

    /// A camera-frame point in the world frame.
    fn to_world(&self, p_c: &Vector3<f64>) -> Vector3<f64> {
        self.rot_world_cam * (p_c - self.t_cam_world_mm)
    }

    /// Footprint of one pixel on the plane, mm (generous: it is used to find edge pixels).
    fn footprint(&self, range_mm: f64, cos_view: f64) -> f64 {
        let k = &self.cell.camera.intrinsics;
        // One pixel's reach, ≥ the half-diagonal (0.71 px) for any in-image distortion.
        range_mm / (k.fu.min(k.fv) * cos_view.max(0.2))
    }
}

/// The board image (laser off), as float grey levels.
pub fn board_image(cell: &Cell, lut: &RayLut, pose_cam_world: &Iso3) -> Frame {
    let view = BoardView::new(cell, pose_cam_world);
    let level = cell.look.board_level;
    let (frame, _) = render_with(cell, lut, |n| match view.hit(n) {
        Some((p, range, cosv)) => {
            let (albedo, edge) = view.print.albedo(p.x, p.y);
            let samples = if edge < view.footprint(range, cosv) {
                EDGE_SAMPLES
            } else {
                1
            };
            Sample {
                ambient: level * albedo,
                laser: 0.0,
                samples,
            }
        }
        None => Sample {
            ambient: 0.0,
            laser: 0.0,
            samples: 1,
        },
    });
    frame
}

/// Signed distance (mm) of a camera-frame point from the laser plane.
fn plane_distance(cell: &Cell, p_c: &Vector3<f64>) -> f64 {
    cell.laser_plane.normal.dot(p_c) + cell.laser_plane.d_mm
}

/// Where the laser projector sits: on the laser plane, on the camera's x axis (or y axis when
/// the plane is nearly parallel to x), i.e. at the sensor's baseline.
pub fn projector_position(cell: &Cell) -> Vector3<f64> {
    let n = cell.laser_plane.normal;
    let d = cell.laser_plane.d_mm;
    if n.x.abs() >= n.y.abs() {
        Vector3::new(-d / n.x, 0.0, 0.0)
    } else {
        Vector3::new(0.0, -d / n.y, 0.0)
    }
}

/// Laser sheet intensity (before albedo) at a lit surface point: Gaussian across the sheet,
/// times the cosine of incidence.
fn sheet(
    cell: &Cell,
    p_c: &Vector3<f64>,
    normal_c: &Vector3<f64>,
    projector: &Vector3<f64>,
) -> f64 {
    let delta = plane_distance(cell, p_c);
    let sigma = cell.look.sheet_sigma_mm;
    if delta.abs() > 8.0 * sigma {
        return 0.0;
    }
    let to_proj = (projector - p_c).normalize();
    let cos_inc = normal_c.dot(&to_proj).max(0.0);
    cell.look.laser_level * cos_inc * (-0.5 * (delta / sigma).powi(2)).exp()
}

/// The stripe image (laser on, same pose, dimmer ambient), before speckle: total and laser.
pub fn stripe_image(cell: &Cell, lut: &RayLut, pose_cam_world: &Iso3) -> (Frame, Frame) {
    let view = BoardView::new(cell, pose_cam_world);
    let projector = projector_position(cell);
    // Board normal in the camera frame, facing the camera (−z_w).
    let normal_c = pose_cam_world.rotation * -Vector3::z();
    let ambient = cell.look.board_level * cell.look.ambient_factor;
    let sigma = cell.look.sheet_sigma_mm;
    render_with(cell, lut, |n| match view.hit(n) {
        Some((p, range, cosv)) => {
            let fp = view.footprint(range, cosv);
            let (albedo, edge) = view.print.albedo(p.x, p.y);
            let p_c = view.to_camera(&p);
            let near_stripe = plane_distance(cell, &p_c).abs() < 6.0 * sigma + 2.0 * fp;
            let samples = if edge < fp {
                EDGE_SAMPLES
            } else if near_stripe {
                STRIPE_SAMPLES
            } else {
                1
            };
            Sample {
                ambient: ambient * albedo,
                laser: albedo * sheet(cell, &p_c, &normal_c, &projector),
                samples,
            }
        }
        None => Sample {
            ambient: 0.0,
            laser: 0.0,
            samples: 1,
        },
    })
}

/// First intersection parameter of the ray `o + t·dir` (t > 0) with a sphere.
fn ray_sphere(o: &Vector3<f64>, dir: &Vector3<f64>, centre: &Vector3<f64>, r: f64) -> Option<f64> {
    let oc = o - centre;
    let a = dir.norm_squared();
    let b = oc.dot(dir);
    let c = oc.norm_squared() - r * r;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let t1 = (-b - sq) / a;
    let t2 = (-b + sq) / a;
    if t1 > 1e-9 {
        Some(t1)
    } else if t2 > 1e-9 {
        Some(t2)
    } else {
        None
    }
}

/// A scan image: the laser sheet on the sphere and on the table, nearest surface per pixel,
/// the sphere shadowing the table from the projector. Returns total and laser.
pub fn scan_image(
    cell: &Cell,
    lut: &RayLut,
    pose_cam_world: &Iso3,
    sphere_centre_world: &Vector3<f64>,
    radius_mm: f64,
) -> (Frame, Frame) {
    let view = BoardView::new(cell, pose_cam_world);
    let projector = projector_position(cell);
    let centre_c = (pose_cam_world * Point3::from(*sphere_centre_world)).coords;
    let table_normal_c = pose_cam_world.rotation * -Vector3::z();
    let ambient = cell.look.board_level * cell.look.ambient_factor;
    let sigma = cell.look.sheet_sigma_mm;
    let look = &cell.look;
    // Nearest surface along the camera ray through `n`: point, normal, albedo, range.
    let surface = |n: Vector2<f64>| -> Option<(Vector3<f64>, Vector3<f64>, f64, bool)> {
        let dir = Vector3::new(n.x, n.y, 1.0);
        let ts = ray_sphere(&Vector3::zeros(), &dir, &centre_c, radius_mm);
        let tt = view.hit(n).map(|(p, _, _)| view.to_camera(&p).z);
        match (ts, tt) {
            (Some(ts), tt) if tt.is_none_or(|t| ts <= t) => {
                let p = dir * ts;
                Some((p, (p - centre_c) / radius_mm, look.sphere_albedo, true))
            }
            (_, Some(t)) => {
                let p = dir * t;
                let pw = view.to_world(&p);
                Some((p, table_normal_c, view.print.albedo(pw.x, pw.y).0, false))
            }
            _ => None,
        }
    };
    let k = &cell.camera.intrinsics;
    let f_px = k.fu.min(k.fv);
    render_with(cell, lut, |n| match surface(n) {
        Some((p, normal, albedo, on_sphere)) => {
            // The sphere's silhouette and the stripe get several samples.
            let fp = 1.5 * p.norm() / f_px;
            let dir = Vector3::new(n.x, n.y, 1.0).normalize();
            let miss = (centre_c - dir * centre_c.dot(&dir)).norm();
            let samples = if plane_distance(cell, &p).abs() < 6.0 * sigma + fp
                || (miss - radius_mm).abs() < fp
            {
                STRIPE_SAMPLES
            } else {
                1
            };
            let lit = if on_sphere {
                normal.dot(&(projector - p)) > 0.0
            } else {
                // Shadowed if the sphere blocks the segment projector → p.
                let seg = p - projector;
                ray_sphere(&projector, &seg, &centre_c, radius_mm).is_none_or(|t| t >= 1.0 - 1e-9)
            };
            let laser = if lit {
                albedo * sheet(cell, &p, &normal, &projector)
            } else {
                0.0
            };
            Sample {
                ambient: ambient * albedo,
                laser,
                samples,
            }
        }
        None => Sample {
            ambient: 0.0,
            laser: 0.0,
            samples: 1,
        },
    })
}

/// Speckle: multiplies the laser part of `total` by a per-pixel factor 1 + c·N(0, 1) (≥ 0).
pub fn add_speckle(total: &mut Frame, laser: &Frame, contrast: f64, rng: &mut Rng) {
    for (t, l) in total.data.iter_mut().zip(&laser.data) {
        if *l > 0.0 {
            let f = (1.0 + contrast * rng.normal()).max(0.0);
            *t += l * (f - 1.0);
        }
    }
}

/// Gaussian defocus blur (separable, clamped borders).
pub fn blur(frame: &Frame, sigma_px: f64) -> Frame {
    if sigma_px <= 0.0 {
        return frame.clone();
    }
    let radius = (3.5 * sigma_px).ceil() as isize;
    let kernel: Vec<f64> = (-radius..=radius)
        .map(|k| (-0.5 * (k as f64 / sigma_px).powi(2)).exp())
        .collect();
    let sum: f64 = kernel.iter().sum();
    let kernel: Vec<f64> = kernel.iter().map(|k| k / sum).collect();
    let (w, h) = (frame.width, frame.height);
    let pass = |src: &[f64], horizontal: bool| -> Vec<f64> {
        let rows: Vec<Vec<f64>> = (0..h)
            .into_par_iter()
            .map(|v| {
                (0..w)
                    .map(|u| {
                        kernel
                            .iter()
                            .enumerate()
                            .map(|(i, k)| {
                                let off = i as isize - radius;
                                let (uu, vv) = if horizontal {
                                    ((u as isize + off).clamp(0, w as isize - 1) as usize, v)
                                } else {
                                    (u, (v as isize + off).clamp(0, h as isize - 1) as usize)
                                };
                                k * src[vv * w + uu]
                            })
                            .sum()
                    })
                    .collect()
            })
            .collect();
        rows.concat()
    };
    let hpass = pass(&frame.data, true);
    Frame {
        width: w,
        height: h,
        data: pass(&hpass, false),
    }
}

/// Adds Gaussian noise (grey levels on the output's own scale) and quantises to `bits` (8 or
/// 16); 16-bit images are the 8-bit scale × 257.
pub fn quantise(frame: &Frame, pixel_sigma: f64, bits: u8, rng: &mut Rng) -> Vec<u16> {
    let (scale, max) = if bits == 16 {
        (257.0, 65_535.0)
    } else {
        (1.0, 255.0)
    };
    frame
        .data
        .iter()
        .map(|x| {
            let noisy = x * scale + pixel_sigma * rng.normal();
            noisy.round().clamp(0.0, max) as u16
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_is_the_standard_round() {
        let mut x: f64 = 0.0;
        let mut cases = vec![
            0.5,
            -0.5,
            1.5,
            2.5,
            -2.5,
            0.499_999_999_999_999_94,
            -0.499_999_999_999_999_94,
            -0.0,
            4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for k in 0..10_000 {
            x = (x * 1.618_033_988 + 0.377) % 97.0 - 40.0;
            cases.push(x);
            cases.push(f64::from(k) * 0.5 - 2500.0);
        }
        for x in cases {
            assert_eq!(round(x).to_bits(), x.round().to_bits(), "{x:e}");
        }
        assert!(round(f64::NAN).is_nan());
    }

    #[test]
    fn sub_pixel_rays_are_the_exact_inverse() {
        for name in crate::preset::PRESETS {
            let cell = Cell::preset(name).expect("preset");
            let lut = RayLut::new(&cell.camera, cell.width, cell.height).expect("lut");
            let (w, h) = (f64::from(cell.width), f64::from(cell.height));
            let mut worst: f64 = 0.0;
            for k in 0..2000 {
                // A spread of sub-pixel points, corners included.
                let u = (k as f64 * 0.618_034 % 1.0) * (w - 1.0);
                let v = (k as f64 * 0.414_214 % 1.0) * (h - 1.0);
                let exact = cell
                    .camera
                    .pixel_to_normalised(Vector2::new(u, v))
                    .expect("invertible");
                worst = worst.max((lut.at(u, v) - exact).norm());
            }
            // The reference is solved to a residual of 1e-13 normalised, so agreement is bounded
            // by that; 1e-12 normalised is ~1e-9 px.
            assert!(
                worst < 1e-12,
                "{name}: sub-pixel ray off the exact inverse by {worst:e}"
            );
        }
    }
}
