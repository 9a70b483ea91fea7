//! `robocal`: the command-line tool, a thin layer over the library crates
//! (`robocal-stages`: geometry and the session reader; `robocal-datasets`: the simulator).

use std::process::ExitCode;

use clap::Parser;
use robocal::cli;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("robocal: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
