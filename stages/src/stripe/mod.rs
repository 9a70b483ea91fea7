//! Stage `stripe`: sub-pixel centres of the laser stripe.
//!
//! The stripe is measured across itself: along image rows when it runs closer to vertical,
//! along columns otherwise (a centre found along any transversal of a straight, symmetric
//! profile lies on its centre line). Each profile's centre is the centroid of the laser's
//! light over a window of ±3 profile widths around its peak, re-centred once.
//!
//! - **Calibration poses** have a board image at the same pose. The stripe image's ambient
//!   light may be dimmer than the board image's, so the laser's light is `S − k·B` with the
//!   ratio `k` fitted (robustly) away from the stripe — never assumed to be 1. Windows that
//!   touch a circle's edge in the board image are dropped: there the print's reflectance
//!   changes across the profile and would pull its centre.
//! - **Scan frames** have no such companion: each profile's background is the straight line
//!   through the window's two ends, and the scan direction is the one along which the stripe
//!   moves with depth, given by the laser plane. Where the stripe bends round the sphere, rows
//!   cross it obliquely and their centroids are biased; that bias is predicted from the
//!   neighbouring profiles and removed (`correct_obliquity`).
//!
//! Pixel coordinates as everywhere: centre of the top-left pixel at (0, 0).

use std::collections::BTreeMap;

use nalgebra::{Vector2, Vector3};

use robocal_core::decode::Gray;
use robocal_core::session::Target;

use crate::stage::{Ctx, Stage};
use crate::vocab::{Calibration, Dropped, Images, StripeCentres, Views, add_warnings};

mod board;
mod obliquity;
mod profile;
pub use board::Mask;
use profile::{measure, orientation};

/// Parameters of `stripe`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "StripeParams")]
pub struct Params {
    /// A profile is measured when its peak exceeds this fraction of the stripe's typical peak.
    pub min_peak: f64,
    /// ... and this many times the noise of the laser image.
    pub min_snr: f64,
    /// Half-width of the centroid window in profile widths (sigma).
    pub window_sigmas: f64,
    /// Correct centres measured obliquely across a curved or shaded stripe (see
    /// `correct_obliquity`).
    pub oblique_correction: bool,
    /// Profiles crossing the stripe more obliquely than this (degrees from its normal) are
    /// dropped when the correction is on: beyond it the first-order model does not hold.
    pub max_obliquity_deg: f64,
    /// On the board, only light within this many pitches of a circle detected in the pose is
    /// the stripe (half a pitch tiles the grid): past the board's edge, or where something
    /// hides the board, it falls on what stands there, at another depth.
    pub board_margin_pitches: f64,
    /// A board stripe's centres farther than this (pixels, or 5 robust sigmas of their
    /// scatter if that is more) from the one smooth line through most of them are left out.
    pub line_tolerance_px: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            min_peak: 0.25,
            min_snr: 5.0,
            window_sigmas: 3.0,
            oblique_correction: true,
            max_obliquity_deg: 50.0,
            board_margin_pitches: 0.5,
            line_tolerance_px: 2.0,
        }
    }
}

/// Stripe centres of one image.
#[derive(Debug, Clone, Default)]
pub struct Centres {
    pub pixels: Vec<Vector2<f64>>,
    /// Each centre's profile variance across the stripe (px²): the sheet's thickness as the
    /// camera sees it, with the optics' blur and the pixel's width.
    pub spread_px2: Vec<f64>,
    /// Profiles measured along rows (true) or columns.
    pub along_rows: bool,
    /// Estimated profile width (Gaussian sigma), pixels.
    pub width_px: f64,
}

/// A grey level of a [`Plane`]: the decoded image's own `f32` (scan frames, read as they are)
/// or `f64` (the board's stripe image less its ambient light). Every computation is in `f64`
/// but the ridge search's response, `c − (l + r)/2`, which is in the level's own type: twice
/// the lanes per vector for `f32`, and exact there for the integer grey levels every decoder
/// but the colour ones gives (below 2²⁴; a luma of RGB is rounded to f32's 1e-7 already).
trait Level:
    Copy
    + Default
    + Into<f64>
    + PartialOrd
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
{
    const HALF: Self;
    const LOWEST: Self;
}
impl Level for f32 {
    const HALF: Self = 0.5;
    const LOWEST: Self = f32::MIN;
}
impl Level for f64 {
    const HALF: Self = 0.5;
    const LOWEST: Self = f64::MIN;
}

/// A float image for the profiles.
struct Plane<'a, P: Level> {
    w: usize,
    h: usize,
    data: &'a [P],
}

impl<P: Level> Plane<'_, P> {
    /// Line `line`'s pixel `k` as `f64` (along a row, or down a column), the orientation
    /// decided once: the pixel is `data[start + k·step]`.
    fn line_reader(&self, along_rows: bool, line: usize) -> impl Fn(usize) -> f64 + '_ {
        let (start, step) = if along_rows {
            (line * self.w, 1)
        } else {
            (line, self.w)
        };
        move |k| self.data[start + k * step].into()
    }
    fn lines(&self, along_rows: bool) -> (usize, usize) {
        if along_rows {
            (self.h, self.w)
        } else {
            (self.w, self.h)
        }
    }
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    percentile_in(&mut v, p)
}

/// [`percentile`] of values in a buffer the caller keeps (which is left reordered).
fn percentile_in(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    robocal_core::solve::order_statistic(v, rank(v.len(), p)).unwrap_or(0.0)
}

/// The rank (0-based) [`percentile`] takes for fraction `p` of `len ≥ 1` values.
fn rank(len: usize, p: f64) -> usize {
    ((len - 1) as f64 * p).round() as usize
}

/// Stripe centres of a calibration pose, from its stripe image and its board image, where
/// `mask` says the image sees the board (from the circles detected there) and on one line.
/// `Err` says why no stripe could be measured.
pub fn extract_on_board(
    stripe: &Gray,
    board: &Gray,
    mask: Option<&Mask>,
    params: &Params,
) -> std::result::Result<Centres, String> {
    let (w, h) = (stripe.width, stripe.height);
    if (board.width, board.height) != (w, h) {
        return Err("the stripe and board images differ in size".into());
    }
    // Ambient ratio k: the median of S/B over well-lit pixels (the stripe is a small part).
    let k = ambient_ratio(stripe, board)
        .ok_or("the board image is dark: the ambient light cannot be removed")?;
    let laser: Vec<f64> = stripe
        .data
        .iter()
        .zip(&board.data)
        .map(|(s, b)| f64::from(*s) - k * f64::from(*b))
        .collect();
    // Edges of the print: large board-image gradients.
    let range = {
        let sample: Vec<f64> = board
            .data
            .iter()
            .step_by(5)
            .map(|&v| f64::from(v))
            .collect();
        percentile(sample.clone(), 0.99) - percentile(sample, 0.01)
    };
    // An edge stands out from the board image's noise too: the central differences of noise
    // alone exceed 6 sigmas (gx² + gy² is σ²·χ²₂ with σ² twice the pixels') at 1e-4 of the
    // pixels.
    let board_noise = profile::noise(&Plane {
        w,
        h,
        data: &board.data,
    });
    let stripe_noise = profile::noise(&Plane {
        w,
        h,
        data: &stripe.data,
    });
    board::same_board(
        &stripe.data,
        &board.data,
        w,
        k,
        (stripe_noise, board_noise),
        mask,
    )?;
    let limit = (2.0 * 0.04 * range).max(6.1 * board_noise);
    let edges = PrintEdges {
        board: &board.data,
        w,
        h,
        limit2: limit * limit,
    };
    let plane = Plane { w, h, data: &laser };
    let along_rows =
        orientation(&plane, mask).ok_or("no laser stripe on the board (laser off?)")?;
    let mut centres = measure(
        &plane,
        along_rows,
        params,
        Some(&edges),
        None,
        mask,
        Some(&board.data),
    )?;
    if mask.is_some() {
        centres.pixels = board::on_one_line(&centres.pixels, along_rows, params.line_tolerance_px)?;
        // The board's centres are kept by line, not by profile: no spread goes with them.
        centres.spread_px2.clear();
    }
    Ok(centres)
}

/// The ambient ratio of a stripe image to its board image: the median of `S/B` over every
/// third pixel where the board is lit (`B` above a tenth of its full level); `None` for fewer
/// than 100 such pixels.
///
/// 8-bit images (every level a whole number to 255, checked first) have at most
/// 256² distinct pairs `(S, B)`: the pairs are counted, their ratios sorted, and the counts'
/// running sum passes the median's rank at the answer. Each ratio is computed as the
/// selection computes it, so the result is the selection's to the bit, without moving
/// 150 000 values several times.
fn ambient_ratio(stripe: &Gray, board: &Gray) -> Option<f64> {
    let lit = |b: f32| b > 0.1 * board.max_level;
    let samples = || stripe.data.iter().zip(&board.data).step_by(3);
    let ratio = |s: f32, b: f32| f64::from(s) / f64::from(b);
    let counted = board.max_level <= 255.0
        && stripe.max_level <= 255.0
        && bytes(&board.data)
        && bytes(&stripe.data);
    if !counted {
        let ratios: Vec<f64> = samples()
            .filter(|(_, b)| lit(**b))
            .map(|(s, b)| ratio(*s, *b))
            .collect();
        return (ratios.len() >= 100).then(|| percentile(ratios, 0.5));
    }
    let mut counts = vec![0u32; 256 * 256];
    let mut n = 0usize;
    for (&s, &b) in samples() {
        if lit(b) {
            counts[(byte_of(s) << 8 | byte_of(b)) & 0xffff] += 1;
            n += 1;
        }
    }
    if n < 100 {
        return None;
    }
    let median_rank = rank(n, 0.5);
    let mut pairs: Vec<(f64, u32)> = counts
        .iter()
        .enumerate()
        .filter(|(_, c)| **c > 0)
        .map(|(i, &c)| (ratio((i / 256) as f32, (i % 256) as f32), c))
        .collect();
    pairs.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let mut below = 0usize;
    pairs.into_iter().find_map(|(r, c)| {
        below += c as usize;
        (below > median_rank).then_some(r)
    })
}

/// A level `x` read through `x + 2²³`, whose low mantissa bits are `x` itself when `x` is a
/// whole number below 2²³ (a float-to-integer conversion is a dozen instructions of range
/// checks).
const BYTE_SHIFT: f32 = 8_388_608.0;

/// Whether every level is a whole number from +0 to 255: one pass that vectorises (each
/// level's round trip through `x + 2²³` and its range or'ed together). A fraction, −0, a NaN,
/// a negative number or one above 255 fails it.
fn bytes(levels: &[f32]) -> bool {
    let shift = BYTE_SHIFT.to_bits();
    let bad = levels.iter().fold(0u32, |acc, &x| {
        let y = x + BYTE_SHIFT;
        acc | ((y - BYTE_SHIFT).to_bits() ^ x.to_bits()) | (y.to_bits().wrapping_sub(shift) & !0xff)
    });
    bad == 0
}

/// The level of a [`bytes`] image as an index.
fn byte_of(x: f32) -> usize {
    ((x + BYTE_SHIFT)
        .to_bits()
        .wrapping_sub(BYTE_SHIFT.to_bits())
        & 0xff) as usize
}

/// The print's edges in a board image: pixels whose |∇B| (central differences, /2) exceeds a
/// limit, compared squared; none on the image's outermost rows and columns. Tested where a
/// profile's window lies (a few thousand pixels an image), not mapped over the whole image.
struct PrintEdges<'a> {
    board: &'a [f32],
    w: usize,
    h: usize,
    /// The squared limit of the central differences' `gx² + gy²`.
    limit2: f64,
}

impl PrintEdges<'_> {
    /// Whether the pixel at `index` (row-major) is on an edge.
    fn at(&self, index: usize) -> bool {
        let (v, u) = (index / self.w, index % self.w);
        if v == 0 || v + 1 >= self.h || u == 0 || u + 1 >= self.w {
            return false;
        }
        let b = |i: usize| f64::from(self.board[i]);
        let gx = b(index + 1) - b(index - 1);
        let gy = b(index + self.w) - b(index - self.w);
        gx * gx + gy * gy > self.limit2
    }
}

/// Stripe centres of a scan frame; `shift_dir` is the image direction along which the stripe
/// moves with depth (from the laser plane; see [`scan_direction`]).
pub fn extract_scan(
    image: &Gray,
    along_rows: bool,
    params: &Params,
) -> std::result::Result<Centres, String> {
    let plane = Plane {
        w: image.width,
        h: image.height,
        data: &image.data,
    };
    measure(&plane, along_rows, params, None, Some(()), None, None)
}

/// Whether scan profiles run along rows: true when the laser plane's depth-shift direction
/// in the image, `(n_x·fu, n_y·fv)`, is closer to horizontal.
pub fn scan_direction(normal_cam: &Vector3<f64>, fu: f64, fv: f64) -> bool {
    (normal_cam.x * fu).abs() >= (normal_cam.y * fv).abs()
}

crate::inputs! {
    /// Input of `stripe`: laser images and, for calibration poses, the board images at the same
    /// poses; for scan frames, the calibration (its laser plane gives the profiles' direction).
    pub struct Inputs<'a> {
        pub stripe: &'a Images,
        pub board: Option<&'a Images>,
        /// The circles of the board images: the board's outline in each pose.
        pub views: Option<&'a Views>,
        pub calibration: Option<&'a Calibration>,
    }
}

crate::outputs! {
    /// Output of `stripe`: the centres of each image, or why none were measured.
    pub struct Outputs {
        pub centres: StripeCentres,
    }
}

/// Stage `stripe`.
pub struct Stripe;

impl Stage for Stripe {
    const KIND: &'static str = "stripe";
    const SUMMARY: &'static str = "sub-pixel laser stripe centres across the stripe, per image: on the board (with its board image for the background) or on the scan (direction and obliquity from the calibration)";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(ctx: &Ctx<'_>, params: &Params, i: Inputs<'_>) -> crate::Result<Outputs> {
        let masks = i.views.map(|v| masks(v, &ctx.session.meta.target, params));
        Ok(Outputs {
            centres: measure_images(i.stripe, i.board, masks.as_ref(), i.calibration, params),
        })
    }
}

/// Where each identified view's image sees the board, by pose.
pub fn masks(views: &Views, target: &Target, params: &Params) -> BTreeMap<usize, Mask> {
    views
        .views
        .iter()
        .filter_map(|v| {
            Some((
                v.pose,
                Mask::of_view(v, target, params.board_margin_pitches)?,
            ))
        })
        .collect()
}

/// The stripe centres of every image of `stripe`, in parallel, each image decoded and dropped.
/// With `board`, each stripe image is measured against the board image of its pose; without,
/// as a scan frame, profiles along rows or columns as the calibration's laser plane dictates
/// (along rows without one). An image that cannot be decoded, or whose stripe cannot be
/// measured, has its reason in place of centres.
pub fn measure_images(
    stripe: &Images,
    board: Option<&Images>,
    masks: Option<&BTreeMap<usize, Mask>>,
    calibration: Option<&Calibration>,
    params: &Params,
) -> StripeCentres {
    use rayon::prelude::*;
    let along_rows = calibration
        .and_then(|c| {
            let k = &c.refined.camera.intrinsics;
            c.refined
                .plane
                .as_ref()
                .map(|p| scan_direction(&p.plane.normal, k.fu, k.fv))
        })
        .unwrap_or(true);
    type PerImage = (
        usize,
        std::result::Result<(Vec<Vector2<f64>>, Vec<f64>), Dropped>,
        Vec<String>,
    );
    let dropped = |reason: String| Dropped::new(Stripe::KIND, reason);
    let per_image: Vec<PerImage> = stripe
        .paths
        .items
        .par_iter()
        .map(|(index, path)| {
            // An image that cannot be decoded loses its pose's (or frame's) stripe, not the
            // session.
            let mut warnings = Vec::new();
            let mut read = |images: &Images, path: &std::path::Path| {
                images
                    .read(*index, path)
                    .map(|img| {
                        warnings.extend(img.warnings);
                        img.image
                    })
                    .map_err(|e| Dropped::error(Stripe::KIND, &e))
            };
            let centres = read(stripe, path).and_then(|img| match board {
                Some(b) => {
                    let Some((_, board_path)) = b.paths.items.iter().find(|(i, _)| i == index)
                    else {
                        return Err(dropped(format!("pose {index} has no board image")));
                    };
                    let board_img = read(b, board_path)?;
                    let mask = match masks.map(|m| m.get(index)) {
                        // The board was not found in this pose: there is no stripe on it.
                        Some(None) => {
                            return Err(dropped(
                                "the board was not identified in this pose".into(),
                            ));
                        }
                        Some(Some(mask)) => Some(mask),
                        None => None,
                    };
                    extract_on_board(&img, &board_img, mask, params)
                        .map(|c| (c.pixels, c.spread_px2))
                        .map_err(dropped)
                }
                None => extract_scan(&img, along_rows, params)
                    .map(|c| (c.pixels, c.spread_px2))
                    .map_err(dropped),
            });
            (*index, centres, warnings)
        })
        .collect();
    let mut out = StripeCentres::default();
    for (index, centres, warnings) in per_image {
        add_warnings(&mut out.warnings, warnings);
        let centres = centres.map(|(pixels, spread)| {
            if !spread.is_empty() {
                out.spread_px2.insert(index, spread);
            }
            pixels
        });
        out.by_index.insert(index, centres);
    }
    out
}

#[cfg(test)]
mod tests;
