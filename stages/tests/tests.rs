//! Integration tests of robocal-stages: one binary, a module per topic.

mod rct;
mod session_reader;
mod solvers;
mod zhang;
