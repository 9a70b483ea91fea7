//! Integration tests of robocal-stages: one binary, a module per topic.

mod session_reader;
mod zhang;
