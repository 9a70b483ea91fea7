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
//!    matching rotations reject the view, with the reason.
//! 4. **Centroids.** The gravity method of the paper: the centroid of the blob's contrast
//!    `1 − I/b(u, v)` over the blob's ellipse dilated by the blur margin, with the background
//!    `b` a plane fitted to a ring around it, so an illumination gradient does not pull it.
//!    The perspective bias of centroids is removed later, by the solvers
//!    ([`robocal_core::centroid_bias`]), which know the pose.

use nalgebra::{Matrix2, Vector2};

use robocal_core::decode::Gray;
use robocal_core::observation::ViewObs;
use robocal_core::session::{MIN_POSES, Target};

use crate::stage::{Ctx, Stage};
use crate::vocab::{Images, PoseResult, Views, add_warnings};

mod blobs;
mod centroid;
mod lattice;
use blobs::{blobs, ink};
use centroid::{Level, gravity_centroid};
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
}

impl Default for Params {
    fn default() -> Self {
        Self {
            min_area_px: 12,
            threshold: 0.2,
            window_margin_px: 3.0,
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
    if blobs.len() < (target.rows * target.cols) as usize {
        return Err(format!(
            "found {} circle-like blobs, fewer than the {} × {} grid",
            blobs.len(),
            target.rows,
            target.cols
        ));
    }
    let lattice = find_lattice(&blobs, target, params)?;
    let labelled = label(&blobs, &lattice, target)?;
    let mut out = Vec::with_capacity(labelled.len());
    let level = Level {
        polarity: target.polarity,
        max: f64::from(image.max_level),
    };
    for (row, col, b) in labelled {
        // A circle cut by the image border, or too close to it for its window, labels the
        // grid but is not measured.
        if blobs[b].clipped {
            continue;
        }
        let Some(pixel) =
            gravity_centroid(&ink, image.width, image.height, &blobs[b], level, params)
        else {
            continue;
        };
        out.push(Circle {
            row,
            col,
            pixel,
            area_px: blobs[b].area,
        });
    }
    out.sort_by_key(|c| (c.row, c.col));
    if out.len() < 4 {
        return Err(format!(
            "only {} circles of the grid can be measured away from the image border",
            out.len()
        ));
    }
    Ok(out)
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
/// A view whose grid cannot be identified is kept with its reason; fewer than
/// [`MIN_POSES`] identified views is an error naming every reason.
pub fn detect_views(images: &Images, target: &Target, params: &Params) -> crate::Result<Views> {
    use rayon::prelude::*;
    type PerImage = (usize, std::result::Result<Vec<Circle>, String>, Vec<String>);
    let detected: Vec<PerImage> = images
        .paths
        .items
        .par_iter()
        .map(|(index, path)| {
            let img = images.read(*index, path)?;
            Ok((*index, detect(&img.image, target, params), img.warnings))
        })
        .collect::<crate::Result<_>>()?;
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
        let reasons: Vec<String> = out
            .poses
            .iter()
            .filter_map(|p| p.rejected.as_ref().map(|r| format!("pose {}: {r}", p.pose)))
            .collect();
        return Err(crate::Error::Degenerate {
            stage: Circles::KIND,
            reason: format!(
                "the board was identified in {} of {} views; a calibration needs at least {} ({})",
                out.views.len(),
                out.poses.len(),
                MIN_POSES,
                reasons.join("; ")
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
