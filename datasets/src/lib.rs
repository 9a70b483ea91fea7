//! robocal's simulator: sessions in robocal-session/1 with their `truth.yaml`.
//!
//! Every accuracy claim robocal makes is measured on these sessions, so the renderer is
//! physically faithful rather than convenient: pixels are integrated over their area through
//! the exact inverse of the distortion model, the optics blur, the light falls off across the
//! image, the laser sheet has a thickness and speckle, the sphere shadows the table, and the
//! robot's joint readings carry encoder noise and θ0 errors.
//!
//! Conventions are those of `robocal_core` (frames, units, pixel origin); see its crate docs.
//!
//! - [`preset`]: the cells we simulate (`paper`, `wide`).
//! - [`scene`]: camera poses for calibration views and the scan sweep, and joint readings by IK.
//! - [`render`]: board, stripe and scan images.
//! - [`simulate`]: one session, written to disk atomically with its truth.
//! - [`scenario`]: multi-night archives with drift, from YAML under `configs/scenarios/`.
//! - [`variation`]: what real cells vary in (light-on-dark boards, dim ambient light, a stripe
//!   running off the board, JPEG, blur, noise, sizes, occlusion, steep views), applied to a
//!   preset.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod preset;
pub mod render;
pub mod rng;
pub mod scenario;
pub mod scene;
pub mod simulate;
pub mod variation;

use std::path::PathBuf;

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Core(#[from] robocal_core::Error),
    #[error("{0}")]
    Preset(String),
    #[error("cannot place the camera: {0}")]
    Geometry(String),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: cannot encode the image: {source}", path.display())]
    Image {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("{0}")]
    Scenario(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
