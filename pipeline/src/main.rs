//! `robocal`: the command-line tool, a thin layer over the library crates
//! (`robocal-stages`: geometry and the session reader; `robocal-datasets`: the simulator).

use std::process::ExitCode;

use clap::Parser;
use robocal::cli;

fn main() -> ExitCode {
    // Before anything allocates: image buffers are reused, not faulted in afresh per image.
    robocal::memory::keep_freed_memory();
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("robocal: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
