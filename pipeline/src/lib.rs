//! The `robocal` command line: subcommands over the library crates. `main.rs` only parses
//! arguments and maps errors to exit codes; everything else is here so that tests drive the
//! same code in-process.

pub mod cli;
pub mod evaluate;
pub mod report;
