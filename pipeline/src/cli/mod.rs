//! Command-line interface: one module per subcommand.

mod calibrate;
mod check;
mod demo;
pub mod drift;
mod evaluate;
mod explain;
mod run;
pub mod schema;
mod simulate;
mod validate;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// robocal — calibrates a robot-mounted laser-stripe sensor from recorded sessions.
#[derive(Debug, Parser)]
#[command(name = "robocal", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Simulate sessions (robocal-session/1 with truth.yaml): one from a preset, or a
    /// multi-night archive from a scenario.
    Simulate(simulate::Args),
    /// Simulate the demo archive (configs/scenarios/demo.yaml) into ./demo if it is absent, run
    /// the nightly pipeline over it into ./out, and say where the tables are.
    Demo(demo::Args),
    /// Calibrate one session: camera, X, Z, laser plane and the reference sphere.
    Calibrate(calibrate::Args),
    /// Simulate sessions of a preset, calibrate and score them against their truth and the
    /// Cramér–Rao bound.
    Evaluate(evaluate::Args),
    /// Check session directories against robocal-session/1 and report every problem.
    Check(check::Args),
    /// Run a pipeline configuration over its archive and write the tables.
    Run(run::Args),
    /// Check a pipeline configuration: every error at once, file:line:column (exit 78 if invalid).
    Validate(validate::Args),
    /// Print a configuration's resolved stage graph (text, or Graphviz with --dot).
    Explain(explain::Args),
    /// Analyse the tables for drift: baseline, steps, trends, tolerances; `drift` and `alerts`
    /// tables and plots (runs the `robocal-drift` binary).
    Drift(drift::Args),
    /// Print the JSON Schema of pipeline configurations (for editor completion), or the tables'
    /// column reference.
    Schema(schema::Args),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Check(a) => check::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Evaluate(a) => evaluate::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Run(a) => run::run(a),
        Command::Validate(a) => validate::run(a),
        Command::Explain(a) => explain::run(a),
        Command::Schema(a) => schema::run(a),
        Command::Drift(a) => drift::run(a),
    }
}
