//! robocal's core: the conventions, the geometry and models of the cell, image decoding, the
//! session reader, and the solvers. Everything the stages share lives here; the stages
//! (`robocal-stages`) and the simulator (`robocal-datasets`) build on it, and a change to a stage
//! does not rebuild it.
//!
//! # Conventions (stated once, used everywhere)
//!
//! - **Units.** Lengths in millimetres (`_mm`), angles in radians in code (`_rad`); degrees
//!   (`_deg`) only where a file stores them. Pixels are `_px`. Every number is `f64`.
//! - **Pixels.** `(u, v)` = (column, row); the centre of the top-left pixel is `(0.0, 0.0)`, so a
//!   feature spanning pixels 10 and 11 of a row has `u = 10.5`.
//! - **Frames.** `W` board (world): origin at the centre of circle (0, 0), x toward increasing
//!   column, y toward increasing row, z into the board (away from the camera). `C` camera (= sensor):
//!   z along the optical axis toward the scene, x toward increasing u, y toward increasing v.
//!   `H` flange (hand), `B` robot base.
//! - **Transforms.** A rigid transform is named by the frames it maps between, target first:
//!   `pose_cam_world` is T_C←W and maps a point given in W to C (`p_c = pose_cam_world * p_w`).
//!   Rotations likewise: `rot_cam_world`. The calibration unknowns are `A_i = T_C←W`
//!   (per-pose extrinsics), `X = T_H←C` (hand–eye) and `Z = T_B←W` (robot–world), with
//!   `Z = T_i · X · A_i` for every pose, `T_i = T_B←H` from the robot.
//! - **Rotation vectors** (axis × angle, Rodrigues) are in radians, as in the session format.
//! - **Laser plane** `n·p_c + d = 0` in the camera frame, `|n| = 1`, `d < 0` in front of the
//!   camera ([`geometry::Plane`]).
//!
//! The contract for recorded sessions is docs/session-format.md (robocal-session/1);
//! [`session`] implements it.
//!
//! # Layout
//!
//! - [`geometry`]: rigid transforms, rotation vectors, quaternions, planes.
//! - [`camera`]: the pinhole + Brown–Conrady camera model of the session format, its exact
//!   inverse; [`centroid_bias`]: the perspective bias of a circle's centroid.
//! - [`kinematics`]: the standard Denavit–Hartenberg chain, forward and numerical inverse kinematics.
//! - [`point_model`]: a scan point from its pixel through the calibration, with its derivatives.
//! - [`observation`]: what the detectors measured, as the solvers take it.
//! - [`decode`]: image files to grey-level rasters; [`cpu`]: hot loops built for AVX2 too.
//! - [`dual`]: dual numbers, for derivatives exact to rounding.
//! - [`session`]: reading (and writing) `robocal-session/1` sessions and simulator `truth.yaml`.
//! - [`solve`]: Levenberg–Marquardt, homographies, parameter layouts, one view's
//!   pose, the joint problem and its bound, the pose-space θ0 fit.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must fail a check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Numerical loops index several parallel arrays by the same index; iterators would hide that.
#![allow(clippy::needless_range_loop)]

pub mod camera;
pub mod centroid_bias;
pub mod cpu;
pub mod decode;
pub mod dual;
pub mod error;
pub mod geometry;
pub mod kinematics;
pub mod observation;
pub mod point_model;
pub mod session;
pub mod solve;

pub use error::{Diagnostic, Diagnostics, Error, Result};
