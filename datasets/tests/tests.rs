//! Integration tests of the simulator: one binary, a module per topic.

mod geometry;
mod sessions;
