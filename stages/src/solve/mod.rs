//! Numerical tools shared by the stages: the least-squares solver, homographies, and the
//! parameter layouts the solvers use for cameras and rigid transforms.

pub mod homography;
pub mod lm;
pub mod params;
