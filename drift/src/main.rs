//! `robocal-drift CONFIG [--out DIR]`: the drift analysis, as its own binary because it links
//! Polars (`robocal drift` runs it). Exit 0 when analysed (alerts or not; `--fail-on-alert`
//! makes alerts exit 1), 2 when it could not run, 78 when the config is invalid.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

/// Trends, steps and tolerance crossings of the nightly calibrations, with plots.
#[derive(Debug, Parser)]
#[command(name = "robocal drift", version, about)]
struct Args {
    /// The pipeline configuration (YAML); its `drift:` section, and its `out:` unless --out.
    config: PathBuf,
    /// The output root holding the tables, instead of the config's `out`.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write the tables only, no plots.
    #[arg(long)]
    no_plots: bool,
    /// Exit 1 when there is any alert (for a scheduler that mails on failure).
    #[arg(long)]
    fail_on_alert: bool,
}

fn main() -> ExitCode {
    let a = Args::parse();
    let loaded = match robocal::config::load(&a.config) {
        Ok(l) => l,
        Err(d) => {
            eprintln!("{d}");
            return ExitCode::from(78);
        }
    };
    match robocal_drift::run(&loaded, a.out.as_deref(), !a.no_plots) {
        Ok(o) => {
            print!("{}", robocal_drift::report::summary(&o.analyses));
            println!(
                "tables: {0}/drift/drift.parquet, {0}/alerts/alerts.parquet; plots: {1}",
                o.out.display(),
                if a.no_plots {
                    "none (--no-plots)".to_string()
                } else {
                    format!("{}/plots/", o.out.display())
                }
            );
            if a.fail_on_alert && o.alert_count() > 0 {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            }
        }
        Err(e) => {
            eprintln!("robocal drift: error: {e}");
            ExitCode::from(2)
        }
    }
}
