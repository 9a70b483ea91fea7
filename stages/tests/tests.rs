//! Integration tests of robocal-stages: one binary, a module per topic.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod crop;
mod docs;
mod rct;
mod solvers;
mod zhang;
