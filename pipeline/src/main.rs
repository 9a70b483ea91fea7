//! `robocal`: the command-line tool. A thin layer over the library crates:
//! `robocal-stages` (geometry, session reader) and `robocal-datasets` (simulator).

mod cli;

use std::process::ExitCode;

use clap::Parser;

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
