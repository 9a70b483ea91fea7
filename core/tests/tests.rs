//! Integration tests of robocal-core: one binary, a module per topic.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod session_reader;
