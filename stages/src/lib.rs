//! robocal's calibration stages, the vocabulary of values that flow between them, the plugin
//! interface and the registry.
//!
//! Conventions (frames, units, pixel origin) are robocal-core's, stated once in its crate docs
//! ([`robocal_core`]).
//!
//! # Layout
//!
//! - [`vocab`]: every value that flows between stages (views, camera, poses, stripes, laser
//!   plane, hand–eye, calibration, point cloud, scan) and the port types that name them. It
//!   depends on the core alone.
//! - [`stage`]: the plugin interface: [`stage::Stage`], typed input and output ports,
//!   [`stage::KindInfo`].
//! - One file (or folder) per stage, each importing the core and the vocabulary, never another
//!   stage: [`decode`], [`circles`], [`stripe`], [`intrinsics`], [`extrinsics`],
//!   [`laser_plane`], [`handeye`], [`joint_refine`], [`cloud`], [`crop`], [`sphere_fit`],
//!   [`external`] (a user's command over Arrow IPC).
//! - [`registry`]: every stage kind, one line each.
//!
//! The graph that wires the stages, and the runner that executes it on a session, are the
//! pipeline's (`robocal`): `robocal calibrate` and `robocal run` both use them.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must fail a check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Numerical loops index several parallel arrays by the same index; iterators would hide that.
#![allow(clippy::needless_range_loop)]

pub mod error;
pub mod registry;
pub mod stage;
pub mod vocab;

pub mod circles;
pub mod cloud;
pub mod crop;
pub mod decode;
pub mod external;
pub mod extrinsics;
pub mod handeye;
pub mod intrinsics;
pub mod joint_refine;
pub mod laser_plane;
pub mod sphere_fit;
pub mod stripe;

pub use error::{Error, Result};
