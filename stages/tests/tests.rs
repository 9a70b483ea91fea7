//! Integration tests of robocal-stages: one binary, a module per topic.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod rct;
mod session_reader;
mod solvers;
mod zhang;
