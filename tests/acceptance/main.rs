//! End-to-end acceptance tests: one binary, a module per topic.

mod calibration;
mod cli;
mod configs;
mod pipeline;
mod shared_data;

use std::process::ExitCode;

use clap::Parser;

/// Runs `robocal ARGS…` in-process, as the binary would, and returns its exit code.
pub fn robocal(args: &[&str]) -> ExitCode {
    let cli =
        robocal::cli::Cli::try_parse_from(std::iter::once("robocal").chain(args.iter().copied()))
            .unwrap_or_else(|e| panic!("bad arguments {args:?}: {e}"));
    robocal::cli::run(cli).unwrap_or_else(|e| panic!("robocal {args:?} failed: {e:#}"))
}
