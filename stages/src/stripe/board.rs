//! Light that lies on the board's surface, and nothing else: the board's outline in a pose's
//! image, predicted from the circles detected there, and the stripe's centres held to one line.
//!
//! Past the board's edge the laser falls on whatever stands there (the table, a fixture, the
//! sphere), at another depth: those centres are not on the board's plane, and one of them
//! averaged into the plane's fit moves it by the depth they are off. They are left out, not
//! weighed down.

use std::collections::HashSet;

use nalgebra::{Matrix3, Vector2};

use robocal_core::observation::ViewObs;
use robocal_core::session::Target;
use robocal_core::solve::homography::{apply, homography};

/// Where a pose's image shows the board: around each circle detected and measured there, the
/// square of the board a pitch wide (grown by `margin` pitches about the circle, half a pitch
/// tiling the board), found by taking a pixel back to the board's plane through the inverse of
/// the circles' homography. A cell whose circle was hidden (an occluder, a fixture) or left out
/// is not board the camera sees: light there lies on what stands in front of it.
#[derive(Debug, Clone)]
pub struct Mask {
    /// Image → board plane (mm).
    image_to_board: Matrix3<f64>,
    pitch_mm: f64,
    margin: f64,
    cells: HashSet<(i64, i64)>,
}

impl Mask {
    /// The mask of a view; `None` when it has too few circles for a homography.
    pub fn of_view(view: &ViewObs, target: &Target, margin_pitches: f64) -> Option<Self> {
        let h = homography(&view.world_mm, &view.pixel)?;
        let image_to_board = h.try_inverse()?;
        let pitch = target.pitch_mm;
        let cells = view
            .world_mm
            .iter()
            .map(|w| ((w.x / pitch).round() as i64, (w.y / pitch).round() as i64))
            .collect();
        Some(Self {
            image_to_board,
            pitch_mm: pitch,
            margin: margin_pitches,
            cells,
        })
    }

    /// Whether the pixel (x, y) sees the board.
    pub fn holds(&self, p: Vector2<f64>) -> bool {
        let q = apply(&self.image_to_board, p) / self.pitch_mm;
        if !(q.x.is_finite() && q.y.is_finite()) {
            return false;
        }
        let (c, r) = (q.x.round(), q.y.round());
        (q.x - c).abs() <= self.margin
            && (q.y - r).abs() <= self.margin
            && self.cells.contains(&(c as i64, r as i64))
    }
}

/// Whether a stripe image shows the board where its pose's board image does: their ambient
/// light must correlate (sampled every third pixel of every third row, where `mask` holds,
/// the laser's pixels — brighter than `k·B` by six sigmas of the stripe image's noise — left
/// out). A stripe image of another pose shows the board elsewhere, and its circles do not
/// meet these. The correlation the noise leaves, `k·σ_B / √(k²σ_B² + σ_S² + k²σ_Bn²)`, is
/// what is expected; below 0.8 (the room dark while the laser is on) nothing can be told, and
/// the test passes. `Err` when the correlation is under 0.7 of it. Measured: 0.91–1.0 of it
/// for a stripe image of its own pose (0.91 with the room's light dimmed and falling off
/// the other way), 0.41 for one of a neighbouring pose.
pub(super) fn same_board(
    stripe: &[f32],
    board: &[f32],
    w: usize,
    k: f64,
    (noise_s, noise_b): (f64, f64),
    mask: Option<&Mask>,
) -> std::result::Result<(), String> {
    let (mut n, mut ms, mut mb, mut css, mut cbb, mut csb) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let h = stripe.len() / w.max(1);
    for v in (0..h).step_by(3) {
        for u in (0..w).step_by(3) {
            if mask.is_some_and(|m| !m.holds(Vector2::new(u as f64, v as f64))) {
                continue;
            }
            let i = v * w + u;
            let (s, b) = (f64::from(stripe[i]), f64::from(board[i]));
            if s - k * b > 6.0 * noise_s {
                continue;
            }
            // Welford's running means and co-moments.
            n += 1.0;
            let (ds, db) = (s - ms, b - mb);
            ms += ds / n;
            mb += db / n;
            css += ds * (s - ms);
            cbb += db * (b - mb);
            csb += ds * (b - mb);
        }
    }
    if n < 200.0 || !(cbb > 0.0 && css > 0.0) {
        return Ok(());
    }
    let var_b = cbb / n;
    let expected =
        k * var_b.sqrt() / (k * k * var_b + noise_s * noise_s + k * k * noise_b * noise_b).sqrt();
    if !(expected >= 0.8) {
        return Ok(());
    }
    let rho = csb / (css * cbb).sqrt();
    if rho < 0.7 * expected {
        return Err(format!(
            "the stripe image does not show the board where its board image does (their ambient light correlates {rho:.2}, {expected:.2} expected): is it another pose's stripe image?"
        ));
    }
    Ok(())
}

/// The stripe's centres that lie on one smooth line: the quadratic `across = a + b·t + c·t²`
/// of the position along the stripe `t` (the profile's line), started from the best of a
/// spread of two-point lines by the median residual, then fitted by least squares to the
/// centres within `tolerance_px` (or 5 robust sigmas of their scatter, if wider) and
/// re-trimmed. A second, weaker line (a reflection), a glint or light that escaped the
/// outline lies off it. `Err` when fewer than half the centres lie on one line.
pub(super) fn on_one_line(
    pixels: &[Vector2<f64>],
    along_rows: bool,
    tolerance_px: f64,
) -> std::result::Result<Vec<Vector2<f64>>, String> {
    let n = pixels.len();
    if n < 10 {
        return Ok(pixels.to_vec());
    }
    // (t, across): rows profiles give x across at line y.
    let pts: Vec<(f64, f64)> = pixels
        .iter()
        .map(|p| if along_rows { (p.y, p.x) } else { (p.x, p.y) })
        .collect();
    // The lower median: with half the centres on another line, the scale is still this one's.
    let median_abs = |res: &mut Vec<f64>| -> f64 {
        robocal_core::solve::sort_total(res);
        res[(res.len() - 1) / 2]
    };
    // The start: lines through pairs spread over the stripe, by their median residual.
    let mut best = (f64::INFINITY, [0.0; 3]);
    let half = n / 2;
    for i in (0..half).step_by((half / 32).max(1)) {
        let ((t0, c0), (t1, c1)) = (pts[i], pts[i + half]);
        if (t1 - t0).abs() < 1e-9 {
            continue;
        }
        let b = (c1 - c0) / (t1 - t0);
        let coef = [c0 - b * t0, b, 0.0];
        let mut res: Vec<f64> = pts
            .iter()
            .map(|&(t, c)| (c - eval(&coef, t)).abs())
            .collect();
        let m = median_abs(&mut res);
        if m < best.0 {
            best = (m, coef);
        }
    }
    let mut coef = best.1;
    let mut keep = vec![true; n];
    for _ in 0..4 {
        let mut res: Vec<f64> = pts
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(&(t, c), _)| (c - eval(&coef, t)).abs())
            .collect();
        if res.len() < 3 {
            break;
        }
        let sigma = 1.4826 * median_abs(&mut res);
        let limit = tolerance_px.max(5.0 * sigma);
        for (k, &(t, c)) in keep.iter_mut().zip(&pts) {
            *k = (c - eval(&coef, t)).abs() <= limit;
        }
        match fit_quadratic(&pts, &keep) {
            Some(q) => coef = q,
            None => break,
        }
    }
    let kept: Vec<Vector2<f64>> = pixels
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect();
    if 2 * kept.len() <= n {
        return Err(format!(
            "the stripe's {n} centres do not lie on one line (the most on one are {}): reflections, or light off the board?",
            kept.len()
        ));
    }
    Ok(kept)
}

fn eval(c: &[f64; 3], t: f64) -> f64 {
    c[0] + c[1] * t + c[2] * t * t
}

/// Least-squares `a + b·t + c·t²` through the kept points (t centred for conditioning).
fn fit_quadratic(pts: &[(f64, f64)], keep: &[bool]) -> Option<[f64; 3]> {
    let sel: Vec<(f64, f64)> = pts
        .iter()
        .zip(keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect();
    if sel.len() < 3 {
        return None;
    }
    let t0 = sel.iter().map(|p| p.0).sum::<f64>() / sel.len() as f64;
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for &(t, c) in &sel {
        let x = t - t0;
        let row = nalgebra::Vector3::new(1.0, x, x * x);
        ata += row * row.transpose();
        atb += row * c;
    }
    let q = ata.try_inverse()? * atb;
    // Back to t: a + b(t − t0) + c(t − t0)².
    Some([
        q[0] - q[1] * t0 + q[2] * t0 * t0,
        q[1] - 2.0 * q[2] * t0,
        q[2],
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A board image, 240 × 200: dark circles of radius 6 px at a pitch of 20 px on a plate
    /// of level 200, shifted by `dx` px; 2 levels of pseudo-noise.
    fn board(dx: f64, seed: u32) -> Vec<f32> {
        (0..240u32 * 200)
            .map(|i| {
                let (u, v) = (f64::from(i % 240) - dx, f64::from(i / 240));
                let (cu, cv) = ((u / 20.0).round() * 20.0, (v / 20.0).round() * 20.0);
                let ink = (u - cu).hypot(v - cv) < 6.0;
                let n = ((i.wrapping_mul(2_654_435_761) ^ seed) % 5) as f32 - 2.0;
                if ink { 40.0 + n } else { 200.0 + n }
            })
            .collect()
    }

    #[test]
    fn a_stripe_image_of_another_pose_does_not_show_this_board() {
        let b = board(0.0, 1);
        // The stripe image: the same board at 40% of the light, and a stripe down column 100.
        let stripe = |behind: &[f32]| -> Vec<f32> {
            behind
                .iter()
                .enumerate()
                .map(|(i, &x)| {
                    0.4 * x
                        + if (i % 240).abs_diff(100) < 3 {
                            150.0
                        } else {
                            0.0
                        }
                })
                .collect()
        };
        let noise = (1.2, 1.2);
        assert_eq!(
            same_board(&stripe(&board(0.0, 7)), &b, 240, 0.4, noise, None),
            Ok(())
        );
        // The board seen 7 px to the side: the circles do not meet.
        let e = same_board(&stripe(&board(7.0, 7)), &b, 240, 0.4, noise, None)
            .expect_err("another pose's");
        assert!(e.contains("another pose's"), "{e}");
        // The room dark: only the stripe and noise, nothing to tell.
        let dark: Vec<f32> = stripe(&vec![0.0; 240 * 200]);
        assert_eq!(same_board(&dark, &b, 240, 0.004, noise, None), Ok(()));
    }

    #[test]
    fn the_mask_holds_the_cells_whose_circles_were_seen() {
        // A 3 × 4 grid of 10 mm seen at 2 px/mm from 100 px in, the circle of row 1,
        // column 2 hidden.
        let target = Target {
            rows: 3,
            cols: 4,
            pitch_mm: 10.0,
            diameter_mm: 4.0,
            markers: None,
            polarity: robocal_core::session::Polarity::DarkOnLight,
        };
        let mut view = ViewObs::default();
        for r in 0..3 {
            for c in 0..4 {
                if (r, c) == (1, 2) {
                    continue;
                }
                let w = Vector2::new(f64::from(c) * 10.0, f64::from(r) * 10.0);
                view.world_mm.push(w);
                view.pixel.push(Vector2::new(100.0, 100.0) + w * 2.0);
            }
        }
        let mask = Mask::of_view(&view, &target, 0.5).expect("a homography");
        let px = |x_mm: f64, y_mm: f64| Vector2::new(100.0 + 2.0 * x_mm, 100.0 + 2.0 * y_mm);
        assert!(mask.holds(px(0.0, 0.0)) && mask.holds(px(34.0, 24.0)));
        assert!(!mask.holds(px(20.0, 10.0)), "the hidden circle's cell");
        assert!(
            !mask.holds(px(-6.0, 0.0)) && !mask.holds(px(10.0, 26.0)),
            "off the grid"
        );
    }

    #[test]
    fn a_second_weaker_line_and_glints_are_left_off_the_stripe() {
        // The stripe along rows: x = 100 + 0.2·y + 2e-4·y² (a bend as distortion gives it),
        // 0.1 px of scatter; a fifth of the profiles on a reflection 40 px to the right, and
        // three glints.
        let mut pts = Vec::new();
        for y in 0..300 {
            let yf = f64::from(y);
            let main = 100.0 + 0.2 * yf + 2e-4 * yf * yf + 0.1 * ((yf * 1.7).sin());
            let x = if y % 5 == 0 { main + 40.0 } else { main };
            pts.push(Vector2::new(x, yf));
        }
        pts[7].x += 300.0;
        pts[111].x -= 80.0;
        pts[222].x += 12.0;
        let kept = on_one_line(&pts, true, 1.5).expect("one line");
        assert_eq!(
            kept.len(),
            300 - 60 - 3,
            "the reflection and the glints left out"
        );
        assert!(kept.iter().all(|p| {
            let y = p.y;
            (p.x - (100.0 + 0.2 * y + 2e-4 * y * y)).abs() < 0.2
        }));
        // Two lines of equal weight: no line holds half, so none is taken for the stripe.
        let split: Vec<Vector2<f64>> = (0..200)
            .map(|y| {
                let yf = f64::from(y);
                Vector2::new(if y % 2 == 0 { 50.0 } else { 90.0 } + 0.01 * yf, yf)
            })
            .collect();
        let e = on_one_line(&split, true, 1.5).expect_err("two lines");
        assert!(e.contains("do not lie on one line"), "{e}");
    }
}
