//! `robocal demo`: the main job on an embedded default. Until the pipeline exists this
//! simulates the demo archive (a week of the `paper` cell, configs/scenarios/demo.yaml) when it
//! is absent, checks every session in it with the strict reader, and calibrates each (sessions
//! in parallel), one line per night: focal length, X translation, laser-plane d and the
//! reference sphere's size error PS.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use rayon::prelude::*;
use robocal_datasets::scenario::Scenario;
use robocal_stages::calibrate::{Params, calibrate};
use robocal_stages::session::Session;

/// The demo scenario, compiled in so the command works from any directory.
const DEMO_SCENARIO: &str = include_str!("../../../configs/scenarios/demo.yaml");

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the demo archive lives (simulated there when absent).
    #[arg(long, default_value = "demo")]
    pub archive: PathBuf,
}

/// Every directory under `root` holding a session.yaml, sorted.
pub fn find_sessions(root: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let entries =
            std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))?;
        for e in entries {
            let path = e
                .with_context(|| format!("reading {}", dir.display()))?
                .path();
            let hidden = path
                .file_name()
                .is_none_or(|n| n.to_string_lossy().starts_with('.'));
            if hidden {
                continue; // hidden: temporary directories of an interrupted simulation
            }
            if path.is_dir() {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n == "session.yaml") {
                out.push(dir.clone());
            }
        }
    }
    out.sort();
    Ok(out)
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let scenario = Scenario::parse(Path::new("configs/scenarios/demo.yaml"), DEMO_SCENARIO)?;
    let existing = if a.archive.exists() {
        find_sessions(&a.archive)?
    } else {
        vec![]
    };
    if existing.len() < scenario.file.nights {
        println!(
            "simulating the demo archive ({} nights of the `{}` cell) into {} …",
            scenario.file.nights,
            scenario.file.preset,
            a.archive.display()
        );
        scenario.write_archive(&a.archive)?;
    }
    let sessions = find_sessions(&a.archive)?;
    // Read and calibrate in parallel; print in archive order.
    let results: Vec<Result<String, String>> = sessions
        .par_iter()
        .map(|dir| {
            let s = Session::read(dir).map_err(|e| e.to_string())?;
            let cal =
                calibrate(&s, &Params::default()).map_err(|e| format!("{}: {e}", dir.display()))?;
            let r = &cal.refined;
            let x = r.hand_eye.map(|x| x.translation.vector);
            let ps = match &cal.scan {
                Some(Ok(scan)) => scan
                    .sphere
                    .ps_mm
                    .map_or("no certificate".into(), |p| format!("PS {p:+.4} mm")),
                Some(Err(e)) => format!("no sphere: {e}"),
                None => "no scan".into(),
            };
            Ok(format!(
                "{}  {}  {} poses  fu {:.3} px  X t [{}] mm  plane d {} mm  {}",
                s.meta.recorded_at.utc_date(),
                s.meta.session_id,
                cal.poses.iter().filter(|p| p.rejected.is_none()).count(),
                r.camera.intrinsics.fu,
                x.map_or("–".into(), |t| format!(
                    "{:.3}, {:.3}, {:.3}",
                    t.x, t.y, t.z
                )),
                r.plane.map_or("–".into(), |(_, d)| format!("{d:.4}")),
                ps
            ))
        })
        .collect();
    let mut bad = 0;
    for r in &results {
        match r {
            Ok(line) => println!("{line}"),
            Err(e) => {
                bad += 1;
                eprintln!("{e}");
            }
        }
    }
    println!(
        "{} sessions in {}, {} could not be read or calibrated",
        sessions.len(),
        a.archive.display(),
        bad
    );
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
