//! `robocal explain CONFIG [--dot]`: the resolved stage graph, as text or Graphviz DOT.

use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration (YAML).
    pub config: PathBuf,
    /// Print Graphviz DOT (`robocal explain c.yaml --dot | dot -Tsvg > dag.svg`).
    #[arg(long)]
    pub dot: bool,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let Some((_, plan)) = super::validate::load_and_plan(&a.config) else {
        return Ok(ExitCode::from(super::validate::EXIT_INVALID));
    };
    if a.dot {
        print!("{}", crate::dag::dot(&plan));
    } else {
        print!("{}", crate::dag::explain(&plan));
    }
    Ok(ExitCode::SUCCESS)
}
