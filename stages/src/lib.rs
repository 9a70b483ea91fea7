//! robocal's geometry core, the session reader and (later) the calibration stages.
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
//!
//! The contract for recorded sessions is `../shared/SESSION_FORMAT.md` (robocal-session/1);
//! [`session`] implements it.
//!
//! # Layout
//!
//! - [`geometry`]: rigid transforms, rotation vectors, quaternions.
//! - [`camera`]: the pinhole + Brown–Conrady camera model of the session format, its exact inverse.
//! - [`kinematics`]: the standard Denavit–Hartenberg chain, forward and numerical inverse kinematics.
//! - [`session`]: reading (and writing) `robocal-session/1` sessions and simulator `truth.yaml`.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must fail a check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// Numerical loops index several parallel arrays by the same index; iterators would hide that.
#![allow(clippy::needless_range_loop)]

pub mod calibrate;
pub mod camera;
pub mod centroid_bias;
pub mod circles;
pub mod cloud;
mod cpu;
pub mod decode;
pub mod error;
pub mod external;
pub mod extrinsics;
pub mod flow;
pub mod geometry;
pub mod handeye;
pub mod intrinsics;
pub mod joint_refine;
pub mod kinematics;
pub mod kinematics_fit;
pub mod laser_plane;
pub mod registry;
pub mod session;
pub mod solve;
pub mod sphere_fit;
pub mod stage;
pub mod stripe;

pub use error::{Diagnostic, Diagnostics, Error, Result};
