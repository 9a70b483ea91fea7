//! The laser sheet's thickness on a curved surface: why a sphere scanned by a stripe looks
//! smaller than it is, by how much, and the correction.
//!
//! The sheet is not a plane but a beam of Gaussian thickness σ (mm, across the sheet). On a
//! flat board that changes nothing: the light is symmetric about the sheet's centre plane and so
//! is its image. On a ball of radius R it is not. Across the stripe, the lit band curves away
//! from the camera's view of it by u²/2R at a distance u from the centre line, the image
//! coordinate `s` therefore grows non-linearly with the distance δ from the centre plane, and
//! the light falls off with the cosine of incidence across the band where the sheet meets the
//! ball obliquely. The intensity centroid the stripe stage measures lies off the image of the
//! centre line by a few hundredths of a pixel, always to the same side, and the point
//! triangulated from it lies inside the ball: −1.7 σ²/R radially where the sheet passes through
//! the centre, more off it (a second-order expansion; in the small-σ limit
//! `s̄ = σ²·(3·S₂ + S₁·ℓ)` with `s = S₁δ + S₂δ²` and `ℓ = d ln cos(incidence)/dδ`). With 0.25
//! mm of sheet on a 38 mm ball that is 6–10 µm of radius, above the noise of a 16-bit camera.
//!
//! σ is the sensor's own and is measured from the scan: each profile's variance across the
//! stripe is `σ²·S₁² + σ_b²`, with `S₁` (px per mm of δ) known from the fitted ball, the laser
//! plane and the camera, and `σ_b²` the optics' blur with the pixel's width (the same for every
//! profile). `S₁` varies along each stripe and from frame to frame (foreshortening, the angle
//! of the sheet on the ball), so a least-squares line through (S₁², variance) gives both
//! (measured on `wide`, σ = 0.25 mm: 0.248, 0.243 and 0.198 mm on three sessions).
//! Then each point's bias follows from the centroid of the modelled profile, integrated along
//! the image normal of the stripe through the fitted ball (the blur convolves the profile and
//! leaves its centroid where it was). The projector is taken at the foot of the camera centre
//! on the laser plane: only the shading along the stripe depends on where it is, by about 10%
//! for 15° of its direction.
//!
//! **Why an uncertainty and not a correction.** Measured against clouds made with the true
//! calibration, the model's mean bias is the measured one (−1.19 µm against −1.18 µm on
//! `paper`, 19 118 points; −5.27 against −5.19 µm on `wide`, 3 334 points), but its pattern
//! over the ball is not (on `wide`, −3.0 µm predicted where −6.5 µm is measured on the
//! broadside profiles, −7.4 against −4.4 µm on the foreshortened ones: the stripe stage's
//! row-wise profiles and their obliquity correction are not the normal profile modelled here).
//! And the fit turns the pattern, not the mean, into its error: on `paper` the true
//! calibration's points fit the right diameter to 0.002 mm with the centre 1–2 µm off, on
//! `wide` 16-bit the diameter is 0.018–0.034 mm small. Moving each point by its modelled bias
//! changed `wide`'s diameter by +0.036 mm where +0.018 mm was needed, and taking the mean bias
//! off the radius made `paper`'s right diameter wrong. So the fit is left as it is, and what
//! correcting each point would change in its diameter and centre is added to their standard
//! deviations, whole (a standard uncertainty equal to the modelled effect: the model
//! over-states the measured effect by up to 2× on `wide` and the sds stay honest).

use nalgebra::{Point3, Vector2, Vector3};

use super::Seen;

/// The fewest profiles with a spread the width fit takes.
const MIN_PROFILES: usize = 50;

/// The sheet's thickness as the scan measured it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SheetThickness {
    /// σ² of the sheet across its plane, mm², and its standard deviation.
    pub sigma2_mm2: f64,
    pub sigma2_sd_mm2: f64,
    /// The blur and pixel width every profile adds, px².
    pub blur2_px2: f64,
}

/// A profile's point on the ball: its index, its view, and S₁ there.
type Viewed = (usize, Local, f64);

/// The camera's view of one point of the ball.
struct Local {
    /// Camera centre and rotation base → camera.
    origin: Point3<f64>,
    rot: nalgebra::UnitQuaternion<f64>,
    focal: [f64; 2],
    /// The point on the ball, its pixel (pinhole) and the stripe's image normal there.
    q0: Point3<f64>,
    u0: Vector2<f64>,
    w: Vector2<f64>,
    sheet: Vector3<f64>,
}

impl Local {
    fn new(p: &Point3<f64>, g: &Seen, c: &Point3<f64>, r: f64) -> Option<Self> {
        let rot = g.rot_cam_base;
        let origin = g.camera_mm;
        let sheet = g.sheet_normal.try_normalize(1e-12)?;
        let q0 = front_hit(&origin, &(p - origin), c, r)?;
        let n0 = (q0 - c) / r;
        let along = sheet.cross(&n0).try_normalize(1e-6)?;
        let mut l = Self {
            origin,
            rot,
            focal: g.focal_px,
            q0,
            u0: Vector2::zeros(),
            w: Vector2::zeros(),
            sheet,
        };
        l.u0 = l.project(&q0)?;
        let e = 1e-3;
        let tangent =
            (l.project(&(q0 + along * e))? - l.project(&(q0 - along * e))?).try_normalize(1e-12)?;
        l.w = Vector2::new(-tangent.y, tangent.x);
        Some(l)
    }

    fn project(&self, x: &Point3<f64>) -> Option<Vector2<f64>> {
        let v = self.rot * (x - self.origin);
        (v.z > 1e-9).then(|| Vector2::new(self.focal[0] * v.x / v.z, self.focal[1] * v.y / v.z))
    }

    /// The ray (base frame) of the pixel `s` px along the stripe's image normal.
    fn ray(&self, s: f64) -> Vector3<f64> {
        let u = self.u0 + self.w * s;
        let d = Vector3::new(u.x / self.focal[0], u.y / self.focal[1], 1.0);
        self.rot.inverse() * d
    }

    /// δ (mm from the sheet's centre plane through `q0`) and the point of the ball seen `s` px
    /// along the normal.
    fn at(&self, s: f64, c: &Point3<f64>, r: f64) -> Option<(f64, Point3<f64>)> {
        let q = front_hit(&self.origin, &self.ray(s), c, r)?;
        Some((self.sheet.dot(&(q - self.q0)), q))
    }

    /// S₁ = ds/dδ at the centre line, px per mm.
    fn s1(&self, c: &Point3<f64>, r: f64) -> Option<f64> {
        let h = 0.25;
        let (a, _) = self.at(h, c, r)?;
        let (b, _) = self.at(-h, c, r)?;
        let d = a - b;
        (d.abs() > 1e-12).then(|| 2.0 * h / d)
    }

    /// The radial error (mm) of the point triangulated from the centroid of the profile a sheet
    /// of variance `sigma2` (mm²) draws across the ball here.
    fn radial_bias(&self, s1: f64, sigma2: f64, c: &Point3<f64>, r: f64) -> Option<f64> {
        let span = 5.0 * s1.abs() * sigma2.sqrt();
        let projector = self.origin - self.sheet * self.sheet.dot(&(self.origin - self.q0));
        const STEPS: i32 = 60;
        let (mut m0, mut m1) = (0.0, 0.0);
        for k in -STEPS..=STEPS {
            let s = span * f64::from(k) / f64::from(STEPS);
            let Some((delta, q)) = self.at(s, c, r) else {
                continue;
            };
            let n = (q - c) / r;
            let to_projector = (projector - q).try_normalize(1e-12)?;
            let i = (-0.5 * delta * delta / sigma2).exp() * n.dot(&to_projector).max(0.0);
            m0 += i;
            m1 += i * s;
        }
        if !(m0 > 0.0) {
            return None;
        }
        let ray = self.ray(m1 / m0);
        let denom = self.sheet.dot(&ray);
        if denom.abs() < 1e-12 {
            return None;
        }
        let t = self.sheet.dot(&(self.q0 - self.origin)) / denom;
        let p = self.origin + ray * t;
        Some((p - c).norm() - r)
    }
}

/// The first intersection (t > 0) of the ray `o + t·dir` with the ball.
fn front_hit(o: &Point3<f64>, dir: &Vector3<f64>, c: &Point3<f64>, r: f64) -> Option<Point3<f64>> {
    let d = dir.try_normalize(1e-12)?;
    let oc = o - c;
    let b = oc.dot(&d);
    let disc = b * b - (oc.norm_squared() - r * r);
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t > 0.0).then(|| o + d * t)
}

/// σ² of the sheet from the spreads of the points `kept` on the ball (c, r), with the local
/// views; `None` with too few profiles or a fit that finds no thickness.
fn measure(
    points: &[Point3<f64>],
    seen: &[Seen],
    kept: &[usize],
    c: &Point3<f64>,
    r: f64,
) -> Option<(SheetThickness, Vec<Viewed>)> {
    let views: Vec<Viewed> = kept
        .iter()
        .filter_map(|&k| {
            let g = seen.get(k)?;
            if !(g.spread_px2 > 0.0) {
                return None;
            }
            let l = Local::new(points.get(k)?, g, c, r)?;
            let s1 = l.s1(c, r)?;
            Some((k, l, s1))
        })
        .collect();
    if views.len() < MIN_PROFILES {
        return None;
    }
    // spread = A·S₁² + B, by least squares, then once more without the points beyond 3 robust
    // sigmas (a profile widened by a neighbour's light, or a noisy one).
    let mut use_all: Vec<bool> = vec![true; views.len()];
    let mut line = None;
    for _ in 0..2 {
        let (mut n, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for ((k, _, s1), &u) in views.iter().zip(&use_all) {
            if !u {
                continue;
            }
            let (x, y) = (s1 * s1, seen[*k].spread_px2);
            n += 1.0;
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
        }
        let det = n * sxx - sx * sx;
        if !(det > 1e-12 * n * sxx) || n < MIN_PROFILES as f64 {
            return None;
        }
        let a = (n * sxy - sx * sy) / det;
        let b = (sy - a * sx) / n;
        let res: Vec<f64> = views
            .iter()
            .map(|(k, _, s1)| seen[*k].spread_px2 - a * s1 * s1 - b)
            .collect();
        let used: Vec<f64> = res
            .iter()
            .zip(&use_all)
            .filter(|(_, u)| **u)
            .map(|(r, _)| *r)
            .collect();
        let sigma = robocal_core::solve::robust_sigma(&used);
        let s2 = used.iter().map(|r| r * r).sum::<f64>() / (n - 2.0).max(1.0);
        let sd_a = (s2 * n / det).sqrt();
        line = Some((a, sd_a, b));
        use_all = res
            .iter()
            .map(|r| r.abs() <= 3.0 * sigma.max(1e-12))
            .collect();
    }
    let (a, sd_a, b) = line?;
    // A thickness the widths tell apart from their noise, or none.
    (a > 3.0 * sd_a).then_some((
        SheetThickness {
            sigma2_mm2: a,
            sigma2_sd_mm2: sd_a,
            blur2_px2: b.max(0.0),
        },
        views,
    ))
}

/// The points `kept` of `points` moved out along the ball's normal by the bias the model gives
/// each on the ball (c, r), all points (the others as they are), and the thickness; `None`
/// when the scan cannot measure it (no spreads, too few profiles, no thickness found).
pub(super) fn moved(
    points: &[Point3<f64>],
    seen: &[Seen],
    kept: &[usize],
    c: &Point3<f64>,
    r: f64,
) -> Option<(Vec<Point3<f64>>, SheetThickness)> {
    let (thickness, views) = measure(points, seen, kept, c, r)?;
    let mut out = points.to_vec();
    let mut n_moved = 0usize;
    for (k, l, s1) in &views {
        let Some(b) = l.radial_bias(*s1, thickness.sigma2_mm2, c, r) else {
            continue;
        };
        let p = points[*k];
        let Some(n) = (p - c).try_normalize(1e-12) else {
            continue;
        };
        out[*k] = p - n * b;
        n_moved += 1;
    }
    (n_moved >= MIN_PROFILES).then_some((out, thickness))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    /// A camera looking at the ball from 300 mm, 150 mm off the sheet (x = 0), its rotation
    /// base → camera.
    fn camera() -> (Point3<f64>, UnitQuaternion<f64>) {
        let origin = Point3::new(-150.0, 0.0, 300.0);
        let z = (Point3::new(0.0, 0.0, 19.05) - origin).normalize();
        let x = Vector3::y().cross(&z).normalize();
        let y = z.cross(&x);
        let rot = UnitQuaternion::from_matrix(&nalgebra::Matrix3::from_rows(&[
            x.transpose(),
            y.transpose(),
            z.transpose(),
        ]));
        (origin, rot)
    }

    /// Stripe points of sheets x = −8 … 8 mm on the ball the camera sees, each seen with a
    /// spread `spread(S₁)`.
    fn scan(r: f64, spread: impl Fn(f64, usize) -> f64) -> (Vec<Point3<f64>>, Vec<Seen>) {
        let (origin, rot) = camera();
        let c = Point3::origin();
        let (mut points, mut seen) = (Vec::new(), Vec::new());
        for x in [-8.0, -4.0, 0.0, 4.0, 8.0] {
            let rho = (r * r - x * x).sqrt();
            for k in 0..60 {
                let a = (f64::from(k) / 59.0 - 0.5) * 2.4;
                let p = Point3::new(x, rho * a.sin(), rho * a.cos());
                let mut g = Seen {
                    camera_mm: origin,
                    sheet_normal: Vector3::x(),
                    rot_cam_base: rot,
                    focal_px: [1800.0, 1800.0],
                    spread_px2: f64::NAN,
                };
                let Some(s1) = Local::new(&p, &g, &c, r).and_then(|l| l.s1(&c, r)) else {
                    continue;
                };
                g.spread_px2 = spread(s1, points.len());
                points.push(p);
                seen.push(g);
            }
        }
        (points, seen)
    }

    /// The width line recovers σ² and the blur exactly from exact spreads, within its own
    /// standard deviation from noisy ones, and refuses spreads that do not tell σ from the blur.
    #[test]
    fn the_width_line_measures_the_sheet_s() {
        let (c, r) = (Point3::origin(), 19.05);
        let (sigma2, blur2) = (0.0625, 1.1);
        let (points, seen) = scan(r, |s1, _| sigma2 * s1 * s1 + blur2);
        let kept: Vec<usize> = (0..points.len()).collect();
        assert!(kept.len() > 200, "{} points in view", kept.len());
        let (t, _) = measure(&points, &seen, &kept, &c, r).expect("measured");
        // Exact data: the normal equations' round-off only.
        assert!((t.sigma2_mm2 - sigma2).abs() < 1e-9, "{t:?}");
        assert!((t.blur2_px2 - blur2).abs() < 1e-9, "{t:?}");
        // Noise of 0.3 px² on every spread (a profile's variance from a noisy image): σ²
        // within 4 of its reported sds.
        // Deterministic noise, uniform with sd 0.3 px².
        let noise: Vec<f64> = (0..points.len() as u64)
            .map(|k| {
                let u = (k.wrapping_mul(2_654_435_761) % 10_007) as f64 / 10_007.0 - 0.5;
                0.3 * 12f64.sqrt() * u
            })
            .collect();
        let (points, seen) = scan(r, |s1, k| sigma2 * s1 * s1 + blur2 + noise[k]);
        let (t, _) = measure(&points, &seen, &kept, &c, r).expect("measured");
        assert!(
            (t.sigma2_mm2 - sigma2).abs() < 4.0 * t.sigma2_sd_mm2,
            "{t:?}"
        );
        assert!(t.sigma2_sd_mm2 < 0.2 * sigma2, "{t:?}");
        // Spreads that do not grow with S₁ (the blur alone, and noise): no thickness.
        let (points, seen) = scan(r, |_, k| 2.0 + noise[k]);
        assert!(measure(&points, &seen, &kept, &c, r).is_none());
    }

    /// A camera 300 mm from a ball of radius 19.05 mm looking at it, the sheet through the
    /// ball's centre (x = 0) and the camera 150 mm off it: the numerical centroid agrees with
    /// the second-order expansion on the centre line, −σ²·(3·S₂ + S₁·ℓ)-worth of radius.
    #[test]
    fn the_centre_line_bias_is_the_expansion_s() {
        let (c, r) = (Point3::origin(), 19.05);
        let (origin, rot) = camera();
        let q0 = Point3::new(0.0, 0.0, r);
        let seen = Seen {
            camera_mm: origin,
            sheet_normal: Vector3::x(),
            rot_cam_base: rot,
            focal_px: [1800.0, 1800.0],
            spread_px2: 1.0,
        };
        let l = Local::new(&q0, &seen, &c, r).expect("in view");
        let s1 = l.s1(&c, r).expect("s1");
        let sigma2 = 0.25f64 * 0.25;
        let b = l.radial_bias(s1, sigma2, &c, r).expect("bias");
        // The expansion at this point (sheet through the centre, so ℓ = 0): 3·S₂·σ² px off the
        // centre line, evaluated independently by finite differences along the image normal
        // (S₂ from δ(s)), then through the plane.
        let h = 0.2;
        let (dp, _) = l.at(h, &c, r).unwrap();
        let (dm, _) = l.at(-h, &c, r).unwrap();
        // δ(s) = s/S₁ − (S₂/S₁³)·s² to second order, so S₂ = −S₁³·(δ(h) + δ(−h))/(2h²).
        let s2 = -s1.powi(3) * (dp + dm) / (2.0 * h * h);
        let s_bar = 3.0 * s2 * sigma2;
        let ray = l.ray(s_bar);
        let t = l.sheet.dot(&(l.q0 - l.origin)) / l.sheet.dot(&ray);
        let expected = (l.origin + ray * t - c).norm() - r;
        // The two agree to the expansion's next order (σ⁴/R³ terms, ~1e-7 mm here) and the
        // integral's step (121 samples over ±5σ): 2e-5 mm, against a bias of 5e-3 mm.
        assert!(b < -3e-3 && b > -8e-3, "{b}");
        assert!((b - expected).abs() < 2e-5, "{b} vs {expected}");
    }
}
