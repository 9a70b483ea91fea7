//! `robocal validate CONFIG`: every error of a configuration at once, each at
//! file:line:column; warnings apart. Exit 78 (EX_CONFIG) when it is invalid.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::config::{self, Loaded};
use crate::dag::{self, Plan};

/// `EX_CONFIG` of sysexits.h: the configuration is invalid.
pub const EXIT_INVALID: u8 = 78;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration (YAML).
    pub config: PathBuf,
}

/// Loads and plans a config, printing its errors and warnings to stderr; `None` when invalid.
pub fn load_and_plan(file: &Path) -> Option<(Loaded, Plan)> {
    let loaded = match config::load(file) {
        Ok(l) => l,
        Err(d) => {
            for line in d.lines() {
                eprintln!("error: {line}");
            }
            return None;
        }
    };
    match dag::plan(&loaded) {
        Ok(plan) => {
            for w in &plan.warnings {
                eprintln!("warning: {w}");
            }
            Some((loaded, plan))
        }
        Err(invalid) => {
            for line in invalid.errors.lines() {
                eprintln!("error: {line}");
            }
            for w in &invalid.warnings {
                eprintln!("warning: {w}");
            }
            None
        }
    }
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    match load_and_plan(&a.config) {
        Some((_, plan)) => {
            println!(
                "{}: valid ({} nodes, {} tables, {} warnings)",
                a.config.display(),
                plan.nodes.len(),
                plan.tables.len() + 2,
                plan.warnings.len()
            );
            Ok(ExitCode::SUCCESS)
        }
        None => Ok(ExitCode::from(EXIT_INVALID)),
    }
}
