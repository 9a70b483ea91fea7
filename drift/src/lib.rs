//! `robocal drift`: how each station's calibration moves from night to night.
//!
//! The pipeline's `calibrations` and `spheres` tables are read with Polars ([`tables::read`]),
//! one series per station, sensor and parameter (the parameters and their units:
//! `robocal::tables::parameters`). For each series ([`analyse`]):
//!
//! - a **baseline**: the median of the first nights, or a pinned session;
//! - each night's **deviation** from it (from zero for the size error and the derived
//!   distances and angles), in the parameter's unit and in multiples of the night's own
//!   standard deviation;
//! - **steps** and a **trend** ([`detect`]), and **tolerance** crossings from the config.
//!
//! It writes two tables under the output root, each one Parquet file replaced whole on every
//! analysis: `drift/drift.parquet` (a row per session and parameter) and
//! `alerts/alerts.parquet` (a row per event); plots go to `plots/` ([`plot`]).
//! docs/drift.md describes the columns, the detectors and the plots.
//!
//! Times are UTC; a series' `t` is in days since the station and sensor's first night.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod analyse;
pub mod detect;
pub mod error;
pub mod plot;
pub mod report;
pub mod tables;

use std::path::{Path, PathBuf};

use robocal::config::Loaded;
use robocal::config::drift::Drift;

pub use analyse::{Alert, Analysis, Kind};
pub use error::{Error, Result};

/// What an analysis did.
#[derive(Debug)]
pub struct Outcome {
    pub out: PathBuf,
    pub analyses: Vec<Analysis>,
    /// The files written: the two tables, then the plots.
    pub written: Vec<PathBuf>,
}

impl Outcome {
    pub fn alert_count(&self) -> usize {
        self.analyses.iter().map(|a| a.alerts().count()).sum()
    }
}

/// Analyses the tables under `out` (the config's output root unless given) with the config's
/// `drift:` section (the defaults if it has none), and writes the tables and plots.
pub fn run(loaded: &Loaded, out: Option<&Path>, plots: bool) -> Result<Outcome> {
    let out = out.map_or_else(|| loaded.out_dir(), Path::to_path_buf);
    let cfg = loaded.config.drift.clone().unwrap_or_default();
    run_with(&out, &cfg, plots && cfg.plots)
}

/// [`run`] with the section given.
pub fn run_with(out: &Path, cfg: &Drift, plots: bool) -> Result<Outcome> {
    let groups = tables::read(out)?;
    let analyses: Vec<Analysis> = groups
        .into_iter()
        .map(|g| analyse::analyse(g, cfg))
        .collect();
    let mut written = report::write_tables(out, &analyses)?;
    if plots {
        written.extend(plot::draw_all(&out.join("plots"), &analyses)?);
    }
    Ok(Outcome {
        out: out.to_path_buf(),
        analyses,
        written,
    })
}
