//! Stage `circles`: the circle grid in a board image, labelled and measured.
//!
//! 1. **Blobs.** An adaptive threshold (the local mean over a window of 1/8 of the image,
//!    from an integral image) splits circles from the board; connected components (8-neighbour)
//!    whose second moments describe a filled ellipse are kept. Clutter — text, texture, the
//!    scene around the board — mostly fails that test, and what passes is sorted out by the grid.
//! 2. **Grid.** From a seed blob, its nearest neighbours (kiddo k-d tree) give two lattice
//!    steps; the lattice grows cell by cell, each step predicted from the neighbour's own step,
//!    so it follows perspective. A seed whose lattice is exactly `rows × cols` wins.
//! 3. **Labels.** The lattice is oriented as the image (images are never mirrored), which leaves
//!    four rotations; the markers (larger circles, found by their area relative to the local
//!    scale of the lattice homography) pick the one that matches session.yaml. None or several
//!    matching rotations reject the view, with the reason. Without markers (robocal-session/2)
//!    the lattice's extent labels the grid (every outer row and column must show), and of
//!    the rotations that fit its shape the one with
//!    circle (0, 0) nearest the image's top-left is taken: a robot session's `handeye`
//!    resolves the grid's symmetry per view from the robot.
//! 4. **Centroids.** The gravity method of the paper: the centroid of the blob's contrast
//!    `1 − I/b(u, v)` over the blob's ellipse dilated by the blur margin, with the background
//!    `b` a plane fitted to a ring around it, so an illumination gradient does not pull it.
//!    The perspective bias of centroids is removed later, by the solvers
//!    ([`robocal_core::centroid_bias`]), which know the pose.

use std::collections::HashMap;

use nalgebra::{Matrix2, Vector2};

use robocal_core::decode::Gray;
use robocal_core::observation::ViewObs;
use robocal_core::session::{MIN_POSES, Target};

use crate::stage::{Ctx, Stage};
use crate::vocab::views::reasons;
use crate::vocab::{Dropped, Images, PoseResult, Views, add_warnings};

mod blobs;
mod centroid;
mod lattice;
mod local;
use blobs::{blobs, ink};
use centroid::{Level, blur_sigma, gravity_centroid};
use lattice::{find_lattice, label};

/// Parameters of `circles`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "CirclesParams")]
pub struct Params {
    /// Minimum blob area, pixels.
    pub min_area_px: usize,
    /// Contrast a pixel needs to belong to a circle, as a fraction of the image's grey range.
    pub threshold: f64,
    /// How far beyond a blob's edge the centroid window reaches (the blur), pixels.
    pub window_margin_px: f64,
    /// Seeds tried before the view is given up.
    pub max_seeds: usize,
    /// A circle whose centre lies further from the quadratic of its neighbours' than this many
    /// times the view's robust sigma of such distances (something stands in front of it) ...
    pub max_local_sigmas: f64,
    /// ... and further than this, px, is left out.
    pub local_floor_px: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            min_area_px: 12,
            threshold: 0.2,
            window_margin_px: 3.0,
            max_local_sigmas: 6.0,
            local_floor_px: 0.05,
            max_seeds: 200,
        }
    }
}

/// One labelled circle.
#[derive(Debug, Clone, PartialEq)]
pub struct Circle {
    pub row: u32,
    pub col: u32,
    /// Gravity centroid, pixels (not yet corrected for perspective bias).
    pub pixel: Vector2<f64>,
    pub area_px: f64,
}

/// A blob: a candidate circle.
#[derive(Debug, Clone)]
struct Blob {
    centroid: Vector2<f64>,
    area: f64,
    /// Second central moments (pixels²).
    cov: Matrix2<f64>,
    /// Touches the image border: usable to label the grid, never measured.
    clipped: bool,
}

/// Detects and labels the grid. `Err` carries the reason the view is rejected.
pub fn detect(
    image: &Gray,
    target: &Target,
    params: &Params,
) -> std::result::Result<Vec<Circle>, String> {
    if image.width < 8 || image.height < 8 || image.data.len() != image.width * image.height {
        return Err(format!(
            "a {} × {} image cannot hold a grid",
            image.width, image.height
        ));
    }
    let ink = ink(image, target.polarity);
    let blobs = blobs(&ink, image.width, image.height, params);
    let n_grid = (target.rows * target.cols) as usize;
    if blobs.len() < n_grid.div_ceil(2) {
        return Err(format!(
            "found {} circle-like blobs, fewer than half the {} × {} grid",
            blobs.len(),
            target.rows,
            target.cols
        ));
    }
    let lattice = find_lattice(&blobs, target, params)?;
    let labelled = label(&blobs, &lattice, target)?;
    let level = Level {
        polarity: target.polarity,
        max: f64::from(image.max_level),
    };
    let margin = window_margin(&ink, image, &blobs, &labelled, level, params);
    // A circle cut by the image border, or too close to it for its window, labels the grid
    // but is not measured. Near the border, the configured margin where the blur's is too wide.
    let measured: Vec<(u32, u32, usize, Vector2<f64>)> = labelled
        .iter()
        .filter(|(_, _, b)| !blobs[*b].clipped)
        .filter_map(|&(row, col, b)| {
            let at = |m| gravity_centroid(&ink, image.width, image.height, &blobs[b], level, m);
            at(margin)
                .or_else(|| {
                    (margin > params.window_margin_px)
                        .then(|| at(params.window_margin_px))
                        .flatten()
                })
                .map(|p| (row, col, b, p))
        })
        .collect();
    // A circle something stands in front of moves off its neighbours' grid: it labels the grid
    // but is not measured.
    let centres: Vec<(u32, u32, Vector2<f64>)> =
        measured.iter().map(|&(r, c, _, p)| (r, c, p)).collect();
    let off = local::inconsistent(&centres, params.max_local_sigmas, params.local_floor_px);
    let mut out: Vec<Circle> = measured
        .iter()
        .zip(&off)
        .filter(|(_, off)| !**off)
        .map(|(&(row, col, b, pixel), _)| Circle {
            row,
            col,
            pixel,
            area_px: blobs[b].area,
        })
        .collect();
    out.sort_by_key(|c| (c.row, c.col));
    if out.len() < 4 {
        return Err(format!(
            "only {} circles of the grid can be measured (away from the image border, with nothing in front of them)",
            out.len()
        ));
    }
    Ok(out)
}

/// The centroid window's margin beyond a blob's edge: the configured one, widened to 4 sigmas
/// of the optics' blur where the blur the circles show (their median) would have the
/// configured margin cut off more than a trace of an edge's light (4 sigmas above 1.5 times
/// the margin); never into the neighbours' windows.
fn window_margin(
    ink: &[f64],
    image: &Gray,
    blobs: &[Blob],
    labelled: &[(u32, u32, usize)],
    level: Level,
    params: &Params,
) -> f64 {
    let m = params.window_margin_px;
    let at: HashMap<(u32, u32), usize> = labelled.iter().map(|&(r, c, b)| ((r, c), b)).collect();
    let mut spacing: Vec<f64> = labelled
        .iter()
        .filter_map(|&(r, c, b)| {
            let next = at.get(&(r, c + 1)).or_else(|| at.get(&(r + 1, c)))?;
            Some((blobs[*next].centroid - blobs[b].centroid).norm())
        })
        .collect();
    let mut areas: Vec<f64> = labelled.iter().map(|&(_, _, b)| blobs[b].area).collect();
    if spacing.is_empty() || areas.is_empty() {
        return m;
    }
    robocal_core::solve::sort_total(&mut spacing);
    robocal_core::solve::sort_total(&mut areas);
    let diameter = 2.0 * (areas[areas.len() / 2] / std::f64::consts::PI).sqrt();
    let gap = spacing[spacing.len() / 2] - diameter;
    let wide = (0.35 * gap).clamp(m, 25.0);
    let mut sigma: Vec<f64> = labelled
        .iter()
        .filter(|(_, _, b)| !blobs[*b].clipped)
        .take(24)
        .filter_map(|&(_, _, b)| blur_sigma(ink, image.width, image.height, &blobs[b], level, wide))
        .collect();
    if sigma.is_empty() {
        return m;
    }
    robocal_core::solve::sort_total(&mut sigma);
    let needed = 4.0 * sigma[sigma.len() / 2];
    if needed > 1.5 * m {
        needed.min(0.5 * gap - 3.0).max(m)
    } else {
        m
    }
}

crate::inputs! {
    /// Input of `circles`: the session's board images.
    pub struct Inputs<'a> {
        pub image: &'a Images,
    }
}

crate::outputs! {
    /// Output of `circles`: the identified views, and every pose's outcome.
    pub struct Outputs {
        pub views: Views,
    }
}

/// Stage `circles`.
pub struct Circles;

impl Stage for Circles {
    const KIND: &'static str = "circles";
    const SUMMARY: &'static str = "circle grid detection, marker labelling and gravity centroids, over a session's board images";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(ctx: &Ctx<'_>, params: &Params, i: Inputs<'_>) -> crate::Result<Outputs> {
        Ok(Outputs {
            views: detect_views(i.image, &ctx.session.meta.target, params)?,
        })
    }
}

/// Detects the board in every image of the set, in parallel, each image decoded and dropped.
/// A view whose image cannot be decoded or whose grid cannot be identified is kept with its
/// reason; fewer than [`MIN_POSES`] identified views is an error naming every reason.
pub fn detect_views(images: &Images, target: &Target, params: &Params) -> crate::Result<Views> {
    use rayon::prelude::*;
    type PerImage = (
        usize,
        std::result::Result<Vec<Circle>, Dropped>,
        Vec<String>,
    );
    let detected: Vec<PerImage> = images
        .paths
        .items
        .par_iter()
        .map(|(index, path)| match images.read(*index, path) {
            Ok(img) => (
                *index,
                detect(&img.image, target, params).map_err(|r| Dropped::new(Circles::KIND, r)),
                img.warnings,
            ),
            Err(e) => (*index, Err(Dropped::error(Circles::KIND, &e)), Vec::new()),
        })
        .collect();
    let mut out = Views {
        views: Vec::new(),
        poses: Vec::new(),
        warnings: Vec::new(),
    };
    for (pose, circles, warnings) in detected {
        add_warnings(&mut out.warnings, warnings);
        let mut r = PoseResult::new(pose);
        match circles {
            Ok(c) => {
                r.circles = c.len();
                out.views.push(view_obs(pose, &c, target));
            }
            Err(reason) => r.rejected = Some(reason),
        }
        out.poses.push(r);
    }
    if out.views.len() < MIN_POSES {
        return Err(crate::Error::Degenerate {
            stage: Circles::KIND,
            reason: format!(
                "the board was identified in {} of {} views; a calibration needs at least {} ({})",
                out.views.len(),
                out.poses.len(),
                MIN_POSES,
                reasons(
                    out.poses
                        .iter()
                        .filter_map(|p| Some((p.pose, p.rejected.as_ref()?)))
                )
            ),
        });
    }
    Ok(out)
}

/// A view's observations: each circle's board position (mm), centroid and radius.
fn view_obs(pose: usize, circles: &[Circle], target: &Target) -> ViewObs {
    ViewObs {
        pose,
        world_mm: circles
            .iter()
            .map(|c| {
                Vector2::new(
                    f64::from(c.col) * target.pitch_mm,
                    f64::from(c.row) * target.pitch_mm,
                )
            })
            .collect(),
        pixel: circles.iter().map(|c| c.pixel).collect(),
        radius_mm: circles
            .iter()
            .map(|c| target.circle_diameter_mm(c.row, c.col) / 2.0)
            .collect(),
    }
}

#[cfg(test)]
mod tests;
