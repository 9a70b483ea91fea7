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

use nalgebra::Vector2;
use rayon::prelude::*;
use robocal_core::camera::Camera;

use crate::Result;
use crate::preset::Cell;
use crate::rng::Rng;

mod shots;
mod world;

pub use shots::{Ball, board_image, scan_image, stripe_image};
pub use world::{BOARD_MARGIN_PITCHES, projector_position};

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

/// Relative illumination at a pixel: the gradient `g` across the image.
fn illumination(cell: &Cell, g: [f64; 2], u: f64, v: f64) -> f64 {
    1.0 + g[0] * (u / f64::from(cell.width) - 0.5) + g[1] * (v / f64::from(cell.height) - 0.5)
}

/// Natural vignetting at the pixel whose normalised ray is `n`: the fourth power of the cosine
/// of its field angle, `1 / (1 + |n|²)²`.
fn vignetting(n: Vector2<f64>) -> f64 {
    let c2 = 1.0 / (1.0 + n.norm_squared());
    c2 * c2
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
/// does both, so a centre ray's surface is found once. The ambient light falls off by the
/// gradient `gradient`, and both lights by the vignetting where the cell has it. Returns
/// (ambient + laser) and the laser alone.
fn render_with<F>(cell: &Cell, lut: &RayLut, gradient: [f64; 2], shade: F) -> (Frame, Frame)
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
                let illum = illumination(cell, gradient, u as f64, v as f64);
                if cell.look.vignetting {
                    let vig = vignetting(lut.centre(u, v));
                    amb.push(a * illum * vig);
                    las.push(l * vig);
                } else {
                    amb.push(a * illum);
                    las.push(l);
                }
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
    use super::world::round;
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
