//! `robocal evaluate --preset NAME --seeds N`: simulate N sessions of a preset (seeds
//! `first-seed…`), calibrate each, score it against its truth, and print for every parameter
//! the mean and RMS error, the Cramér–Rao bound of the joint model at the detector's measured
//! noise, RMS error / bound, and how honest the reported standard deviations are (mean
//! normalised squared error; 1 is honest).
//!
//! `robocal evaluate --matrix`: the robustness matrix instead ([`crate::robustness`]): the
//! presets (`--presets`), each plain, with each variation (`--variations`) and with issue 29's
//! combination, over the seeds; a Markdown table of every parameter's RMS error / bound, the
//! worst |error| / reported sd, and the poses left out or the refusal. Exit 1 when any session
//! gave an answer outside 4 of its reported sds.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use robocal_core::session::Session;
use robocal_core::session::truth::Truth;
use robocal_datasets::preset::Cell;
use robocal_datasets::simulate::{Options, write_session};

use crate::calibrate::{Overrides, plan, run as calibrate};
use crate::evaluate::{Score, score};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A built-in cell: paper or wide.
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// Number of simulated sessions.
    #[arg(long, default_value_t = 10)]
    pub seeds: u64,
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
    /// Calibration poses per session.
    #[arg(long, default_value_t = 8)]
    pub poses: usize,
    /// Keep the simulated sessions here (default: a temporary directory, removed after).
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// The robustness matrix: every variation × the seeds, for `--presets`.
    #[arg(long)]
    pub matrix: bool,
    /// The matrix's presets, comma-separated.
    #[arg(long, default_value = "paper,wide", value_delimiter = ',')]
    pub presets: Vec<String>,
    /// The matrix's variations, comma-separated (default: every one).
    #[arg(long, value_delimiter = ',')]
    pub variations: Vec<String>,
    /// Scan frames per session of the matrix.
    #[arg(long, default_value_t = 20)]
    pub scan_frames: usize,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if a.matrix {
        return matrix(&a);
    }
    let cell = Cell::preset(&a.preset)?;
    let tmp = tempfile::tempdir()?;
    let root = a.keep.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    let (_, plan) = plan(None, &Overrides::default()).map_err(anyhow::Error::msg)?;
    let mut scores: Vec<Score> = Vec::new();
    for seed in a.first_seed..a.first_seed + a.seeds {
        let mut opts = Options::new(seed);
        opts.poses = a.poses;
        opts.station = format!("{}-seed{seed}", a.preset);
        let dir = write_session(&cell, &opts, &root)
            .with_context(|| format!("simulating seed {seed}"))?;
        let session = Session::read(&dir)?;
        let cal = calibrate(&plan, &session)
            .map_err(|f| anyhow::anyhow!("seed {seed}: {}: {}", f.stage, f.error))?;
        let truth = Truth::read(&dir.join("truth.yaml"))?;
        let scan = cal.scan.as_ref().and_then(|s| s.as_deref().ok());
        let s = score(&cal.calibration, scan, &truth, &session.meta.target)
            .map_err(anyhow::Error::msg)?;
        eprintln!(
            "seed {seed}: circle noise {:.4} px, stripe noise {:.4} px, scan noise {:.4} mm; {}",
            s.circle_noise_px,
            s.stripe_noise_px.unwrap_or(f64::NAN),
            s.scan_noise_mm.unwrap_or(f64::NAN),
            s.figures
                .iter()
                .map(|f| format!("{} {:.3e}", f.name, f.error))
                .collect::<Vec<_>>()
                .join(", ")
        );
        scores.push(s);
    }
    print_table(&a.preset, &scores);
    Ok(ExitCode::SUCCESS)
}

/// `--matrix`: the table on stdout; exit 1 when any case gives a wrong answer.
fn matrix(a: &Args) -> anyhow::Result<ExitCode> {
    use crate::robustness::{Size, cases, markdown, run};
    use robocal_datasets::variation::{VARIATIONS, Variation};
    let variations = if a.variations.is_empty() {
        VARIATIONS.to_vec()
    } else {
        a.variations
            .iter()
            .map(|v| Variation::parse(v))
            .collect::<Result<_, _>>()?
    };
    for p in &a.presets {
        Cell::preset(p)?;
    }
    let tmp = tempfile::tempdir()?;
    let root = a.keep.clone().unwrap_or_else(|| tmp.path().to_path_buf());
    let (_, plan) = plan(None, &Overrides::default()).map_err(anyhow::Error::msg)?;
    let size = Size {
        seeds: a.seeds,
        first_seed: a.first_seed,
        poses: a.poses,
        scan_frames: a.scan_frames,
    };
    let all = cases(&a.presets, &variations);
    eprintln!(
        "{} cases × {} seeds, {} poses and {} scan frames a session",
        all.len(),
        a.seeds,
        a.poses,
        a.scan_frames
    );
    let rows = run(&all, size, &plan, &root, a.keep.is_some());
    print!("{}", markdown(&rows));
    let honest = rows.iter().all(|r| r.summary().honest());
    Ok(if honest {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn print_table(preset: &str, scores: &[Score]) {
    let n = scores.len();
    println!(
        "preset {preset}, {n} seeds; detector noise: circles {:.4} px, stripes {:.4} px, scan {:.4} mm (RMS, against the truth)",
        mean(scores.iter().map(|s| s.circle_noise_px)),
        mean(scores.iter().filter_map(|s| s.stripe_noise_px)),
        mean(scores.iter().filter_map(|s| s.scan_noise_mm)),
    );
    println!("| parameter | unit | mean error | RMS error | bound | RMS / bound | reported sd |");
    println!("|---|---|---|---|---|---|---|");
    let Some(first) = scores.first() else { return };
    for (i, f) in first.figures.iter().enumerate() {
        let errs: Vec<f64> = scores
            .iter()
            .filter_map(|s| s.figures.get(i))
            .map(|g| g.error)
            .collect();
        let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        let bound = mean(
            scores
                .iter()
                .filter_map(|s| s.figures.get(i))
                .map(|g| g.bound),
        );
        let rep = mean(
            scores
                .iter()
                .filter_map(|s| s.figures.get(i))
                .filter_map(|g| g.reported),
        );
        println!(
            "| {} | {} | {:.3e} | {:.3e} | {:.3e} | {:.2} | {:.3e} |",
            f.name,
            f.unit,
            mean(errs.iter().copied()),
            rms,
            bound,
            rms / bound,
            rep
        );
    }
    println!(
        "mean normalised squared error with the reported covariance: X {:.2}, laser plane {:.2} (1 is honest)",
        mean(scores.iter().filter_map(|s| s.nse_hand_eye)),
        mean(scores.iter().filter_map(|s| s.nse_plane)),
    );
}
