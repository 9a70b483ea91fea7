//! Integration tests of the simulator: one binary, a module per topic.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod geometry;
mod sessions;
mod variations;
