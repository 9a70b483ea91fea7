//! `robocal demo`: the main job on an embedded default. Simulates the demo archive (a week of
//! the `paper` cell, configs/scenarios/demo.yaml) when it is absent, runs the nightly pipeline
//! (configs/nightly.yaml, compiled in) over it, and shows where the tables are and how to
//! query them.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use robocal_datasets::scenario::Scenario;

use crate::run::{self, Options};

/// The demo scenario and the nightly config, compiled in so the command works anywhere.
const DEMO_SCENARIO: &str = include_str!("../../../configs/scenarios/demo.yaml");
const NIGHTLY: &str = include_str!("../../../configs/nightly.yaml");

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the demo archive lives (simulated there when absent).
    #[arg(long, default_value = "demo")]
    pub archive: PathBuf,
    /// Where the tables go.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let scenario = Scenario::parse(Path::new("configs/scenarios/demo.yaml"), DEMO_SCENARIO)?;
    let existing = if a.archive.exists() {
        run::discover::sessions(&a.archive)?.len()
    } else {
        0
    };
    if existing < scenario.file.nights {
        println!(
            "simulating the demo archive ({} nights of the `{}` cell) into {} …",
            scenario.file.nights,
            scenario.file.preset,
            a.archive.display()
        );
        scenario.write_archive(&a.archive)?;
    }
    let file = Path::new("configs/nightly.yaml");
    let loaded = crate::config::load_text(file, NIGHTLY, &|_| None)
        .map_err(|d| anyhow::anyhow!("the embedded nightly config: {d}"))?;
    let plan = crate::dag::plan(&loaded)
        .map_err(|i| anyhow::anyhow!("the embedded nightly config: {}", i.errors))?;
    println!(
        "running configs/nightly.yaml over {} into {} …",
        a.archive.display(),
        a.out.display()
    );
    let s = run::run(
        &loaded,
        &plan,
        &Options {
            archive: Some(a.archive.clone()),
            out: Some(a.out.clone()),
            progress: true,
            ..Options::default()
        },
    )?;
    println!(
        "{} sessions: {} processed, {} unchanged since the last run, {} failed ({:.1} s)",
        s.seen, s.processed, s.skipped, s.failed, s.seconds
    );
    let out = a.out.display();
    println!("tables (hive-partitioned Parquet, docs/tables.md):");
    for t in crate::tables::TABLES {
        println!("  {out}/{}/date=YYYY-MM-DD/part-*.parquet", t.name);
    }
    println!("the focal length and the sphere's size error, night by night:");
    println!(
        "  duckdb -c \"SELECT c.date, c.fu_px, c.fu_px_sd, s.ps_mm FROM '{out}/calibrations/**/*.parquet' c JOIN '{out}/spheres/**/*.parquet' s USING (session_id) ORDER BY c.recorded_at\""
    );
    println!(
        "  python3 -c \"import polars as pl; print(pl.read_parquet('{out}/calibrations/').select('date', 'fu_px', 'fu_px_sd', 'x_tx_mm', 'plane_d_mm').sort('date'))\""
    );
    println!("drift over the nights: baseline, steps, trends, tolerances, plots (docs/drift.md):");
    let config = Path::new("configs/nightly.yaml");
    match (super::drift::binary(), config.is_file()) {
        (Some(_), true) => {
            super::drift::spawn(config, Some(&a.out), false, false)?;
        }
        _ => println!(
            "  cargo run --release -p robocal-drift -- configs/nightly.yaml --out {out}   (then see {out}/plots/)"
        ),
    }
    Ok(if s.failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
