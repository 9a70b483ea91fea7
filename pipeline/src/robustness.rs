//! The robustness matrix: sessions the presets never make, calibrated as the nightly graph
//! calibrates and scored against their truth.
//!
//! Each case is a preset with one variation of the simulator
//! ([`robocal_datasets::variation`]: a light-on-dark board, dim ambient light, the stripe off
//! the board, JPEG, blur, noise, sizes, an occluder, steep views, …), or none, or the
//! combination the wide cell of issue 29 was recorded with (light-on-dark, dim ambient, the
//! stripe off the board). Every case runs over a few seeds. A session either calibrates —
//! then every parameter's error is compared with its Cramér–Rao bound (over the seeds: RMS
//! error / bound) and with the standard deviation the calibration reports (per seed: |error| /
//! sd) — or is refused, with the stage and its reason. What must never happen is an answer
//! outside 4 of its own reported sds: a wrong answer that passed every gate.

use std::path::Path;

use rayon::prelude::*;
use robocal_core::session::Session;
use robocal_core::session::truth::Truth;
use robocal_datasets::preset::Cell;
use robocal_datasets::simulate::{Options, write_session};
use robocal_datasets::variation::{Variation, apply_all};

use crate::calibrate::run as calibrate;
use crate::dag::Plan;
use crate::evaluate::{Score, score};

/// A preset and the variations applied to it.
#[derive(Debug, Clone)]
pub struct Case {
    pub preset: String,
    pub variations: Vec<Variation>,
}

impl Case {
    /// `none`, a variation's name, or names joined by `+`.
    pub fn label(&self) -> String {
        if self.variations.is_empty() {
            "none".into()
        } else {
            self.variations
                .iter()
                .map(|v| v.name())
                .collect::<Vec<_>>()
                .join("+")
        }
    }
}

/// The sessions of issue 29's wide cell: bright circles on a dark plate, stripe images with the
/// room's lights dimmed, the stripe running past the board onto the table.
pub const ISSUE_29: &[Variation] = &[
    Variation::LightOnDark,
    Variation::DimAmbient,
    Variation::OffBoard,
];

/// Every case for `presets`: the preset itself, each of `variations`, and [`ISSUE_29`].
pub fn cases(presets: &[String], variations: &[Variation]) -> Vec<Case> {
    presets
        .iter()
        .flat_map(|p| {
            let one = |v: &[Variation]| Case {
                preset: p.clone(),
                variations: v.to_vec(),
            };
            std::iter::once(one(&[]))
                .chain(variations.iter().map(move |v| one(std::slice::from_ref(v))))
                .chain(std::iter::once(one(ISSUE_29)))
        })
        .collect()
}

/// The sessions' size.
#[derive(Debug, Clone, Copy)]
pub struct Size {
    pub seeds: u64,
    pub first_seed: u64,
    pub poses: usize,
    pub scan_frames: usize,
}

/// What one session gave.
#[derive(Debug, Clone)]
pub enum Outcome {
    Calibrated {
        score: Box<Score>,
        /// Poses left out, and poses whose stripe was left out.
        views_dropped: usize,
        stripes_dropped: usize,
    },
    Refused {
        stage: String,
        reason: String,
    },
}

/// One session of a case: simulated under `root`, calibrated by `plan`, scored. `Err` when the
/// simulator or the scoring cannot run (a fault of the matrix, not of the calibration).
pub fn session(
    case: &Case,
    seed: u64,
    size: Size,
    plan: &Plan,
    root: &Path,
) -> Result<Outcome, String> {
    let mut cell = Cell::preset(&case.preset).map_err(|e| e.to_string())?;
    let mut opts = Options::new(seed);
    opts.poses = size.poses;
    opts.scan_frames = size.scan_frames;
    opts.station = format!(
        "{}-{}-seed{seed}",
        case.preset,
        case.label().replace('+', "_")
    );
    apply_all(&case.variations, &mut cell, &mut opts);
    let dir = write_session(&cell, &opts, root).map_err(|e| format!("simulating: {e}"))?;
    let session = Session::read(&dir).map_err(|e| e.to_string())?;
    let cal = match calibrate(plan, &session) {
        Ok(c) => c,
        Err(f) => {
            return Ok(Outcome::Refused {
                stage: f.stage,
                reason: f.error,
            });
        }
    };
    let truth = Truth::read(&dir.join("truth.yaml")).map_err(|e| e.to_string())?;
    let scan = cal.scan.as_ref().and_then(|s| s.as_deref().ok());
    let s = score(&cal.calibration, scan, &truth, &session.meta.target)?;
    let poses = &cal.calibration.poses;
    Ok(Outcome::Calibrated {
        score: Box::new(s),
        views_dropped: poses.iter().filter(|p| p.rejected.is_some()).count(),
        stripes_dropped: poses.iter().filter(|p| p.stripe_problem.is_some()).count(),
    })
}

/// A case over its seeds.
#[derive(Debug, Clone)]
pub struct Row {
    pub case: Case,
    pub outcomes: Vec<Result<Outcome, String>>,
}

/// Every case × seed, in parallel, each session simulated in its own directory under `root`
/// (removed once scored, unless `keep`).
pub fn run(cases: &[Case], size: Size, plan: &Plan, root: &Path, keep: bool) -> Vec<Row> {
    let jobs: Vec<(usize, u64)> = (0..cases.len())
        .flat_map(|c| (size.first_seed..size.first_seed + size.seeds).map(move |s| (c, s)))
        .collect();
    let done: Vec<(usize, Result<Outcome, String>)> = jobs
        .par_iter()
        .map(|&(c, seed)| {
            let dir = root.join(format!("{c}-{seed}"));
            let out = session(&cases[c], seed, size, plan, &dir);
            if !keep {
                let _ = std::fs::remove_dir_all(&dir);
            }
            (c, out)
        })
        .collect();
    cases
        .iter()
        .enumerate()
        .map(|(c, case)| Row {
            case: case.clone(),
            outcomes: done
                .iter()
                .filter(|(k, _)| *k == c)
                .map(|(_, o)| o.clone())
                .collect(),
        })
        .collect()
}

/// A row's figures over its calibrated seeds.
#[derive(Debug, Clone)]
pub struct Summary {
    pub calibrated: usize,
    pub refused: usize,
    /// Per figure (name, RMS error / mean bound).
    pub ratios: Vec<(&'static str, f64)>,
    /// The largest |error| / reported sd over the seeds and figures, and which figure.
    pub worst_sd: Option<(&'static str, f64)>,
    pub views_dropped: usize,
    pub stripes_dropped: usize,
    /// The first refusal, `stage: reason`.
    pub refusal: Option<String>,
    /// The first session the matrix itself could not run.
    pub fault: Option<String>,
}

/// An answer further than this many of its own reported sds from the truth is wrong.
pub const MAX_SDS: f64 = 4.0;

/// The bound a calibration should come within, RMS error over it.
pub const MAX_RATIO: f64 = 1.5;

impl Row {
    pub fn summary(&self) -> Summary {
        let scores: Vec<&Score> = self
            .outcomes
            .iter()
            .filter_map(|o| match o {
                Ok(Outcome::Calibrated { score, .. }) => Some(score.as_ref()),
                _ => None,
            })
            .collect();
        let mut ratios = Vec::new();
        if let Some(first) = scores.first() {
            for (i, f) in first.figures.iter().enumerate() {
                let figs: Vec<_> = scores.iter().filter_map(|s| s.figures.get(i)).collect();
                let rms = (figs.iter().map(|g| g.error * g.error).sum::<f64>() / figs.len() as f64)
                    .sqrt();
                let bound = figs.iter().map(|g| g.bound).sum::<f64>() / figs.len() as f64;
                ratios.push((f.name, rms / bound));
            }
        }
        let worst_sd = scores
            .iter()
            .flat_map(|s| s.figures.iter())
            .filter_map(|f| Some((f.name, f.error / f.reported?)))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let (mut views, mut stripes) = (0, 0);
        for o in &self.outcomes {
            if let Ok(Outcome::Calibrated {
                views_dropped,
                stripes_dropped,
                ..
            }) = o
            {
                views += views_dropped;
                stripes += stripes_dropped;
            }
        }
        Summary {
            calibrated: scores.len(),
            refused: self
                .outcomes
                .iter()
                .filter(|o| matches!(o, Ok(Outcome::Refused { .. })))
                .count(),
            ratios,
            worst_sd,
            views_dropped: views,
            stripes_dropped: stripes,
            refusal: self.outcomes.iter().find_map(|o| match o {
                Ok(Outcome::Refused { stage, reason }) => Some(format!("{stage}: {reason}")),
                _ => None,
            }),
            fault: self.outcomes.iter().find_map(|o| o.as_ref().err().cloned()),
        }
    }
}

impl Summary {
    /// No answer outside [`MAX_SDS`] of its reported sd, and the matrix ran every session.
    pub fn honest(&self) -> bool {
        self.fault.is_none() && self.worst_sd.is_none_or(|(_, r)| r <= MAX_SDS)
    }

    /// Calibrated within [`MAX_RATIO`] of the bound on every figure (or refused throughout).
    pub fn at_bound(&self) -> bool {
        self.ratios.iter().all(|(_, r)| *r <= MAX_RATIO)
    }
}

/// The figures' short names, for the table's columns.
fn short(name: &str) -> &str {
    match name {
        "fu (relative)" => "fu",
        "fv (relative)" => "fv",
        "principal point" => "pp",
        "X rotation" => "X rot",
        "X translation" => "X t",
        "Z rotation" => "Z rot",
        "Z translation" => "Z t",
        "laser-plane normal" => "n",
        "laser-plane d" => "d",
        "sphere diameter" => "⌀",
        "sphere centre" => "centre",
        other => other,
    }
}

/// The matrix as a Markdown table: per case, the sessions calibrated and refused, RMS error /
/// bound of every figure, the worst |error| / reported sd, the poses and stripes left out, and
/// the verdict.
pub fn markdown(rows: &[Row]) -> String {
    let summaries: Vec<Summary> = rows.iter().map(Row::summary).collect();
    let names: Vec<&'static str> = summaries
        .iter()
        .max_by_key(|s| s.ratios.len())
        .map(|s| s.ratios.iter().map(|(n, _)| *n).collect())
        .unwrap_or_default();
    let mut out = String::new();
    out.push_str("| preset | variation | calibrated | refused |");
    for n in &names {
        out.push_str(&format!(" {} |", short(n)));
    }
    out.push_str(" worst \\|e\\|/sd | left out (views, stripes) | verdict |\n|---|---|---|---|");
    out.push_str(&"---|".repeat(names.len()));
    out.push_str("---|---|---|\n");
    for (row, s) in rows.iter().zip(&summaries) {
        out.push_str(&format!(
            "| {} | {} | {} | {} |",
            row.case.preset,
            row.case.label(),
            s.calibrated,
            s.refused
        ));
        for n in &names {
            match s.ratios.iter().find(|(m, _)| m == n) {
                Some((_, r)) => out.push_str(&format!(" {r:.2} |")),
                None => out.push_str(" – |"),
            }
        }
        let worst = s
            .worst_sd
            .map_or("–".into(), |(n, r)| format!("{r:.1} ({})", short(n)));
        let verdict = match (s.honest(), s.at_bound(), s.calibrated) {
            (false, _, _) => match &s.fault {
                Some(f) => format!("**matrix fault**: {f}"),
                None => "**wrong answer**".into(),
            },
            (true, _, 0) => "refused".into(),
            (true, true, _) => "at bound".into(),
            (true, false, _) => format!("above {MAX_RATIO}× bound"),
        };
        out.push_str(&format!(
            " {worst} | {}, {} | {verdict} |\n",
            s.views_dropped, s.stripes_dropped
        ));
    }
    let refusals: Vec<String> = rows
        .iter()
        .zip(&summaries)
        .filter_map(|(r, s)| {
            let why = s.refusal.as_ref()?;
            let short: String = why.chars().take(240).collect();
            Some(format!("- {} {}: {short}", r.case.preset, r.case.label()))
        })
        .collect();
    if !refusals.is_empty() {
        out.push_str("\nRefusals (the first of each case):\n\n");
        out.push_str(&refusals.join("\n"));
        out.push('\n');
    }
    out
}
