//! `robocal run CONFIG`: the nightly pipeline over the archive. Exit 0 when every session
//! succeeded (or was unchanged), 1 when some failed, 2 when the run could not proceed, 3 when
//! the sessions succeeded but the drift analysis after them failed, 78 when the config is
//! invalid. With `drift.after_run` in the config, a whole-archive run ends with
//! `robocal drift` over the tables it wrote (a shard's run does not: run it once all are done).

use std::path::PathBuf;
use std::process::ExitCode;

use crate::run::discover::Shard;
use crate::run::{self, Options, Outcome};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration (YAML).
    pub config: PathBuf,
    /// The archive, instead of the config's `archive`.
    #[arg(long)]
    pub archive: Option<PathBuf>,
    /// The output root, instead of the config's `out`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Reprocess every selected session, changed or not.
    #[arg(long)]
    pub force: bool,
    /// Only sessions whose session_id or archive path matches this glob (`*`, `?`).
    #[arg(long, value_name = "GLOB")]
    pub sessions: Option<String>,
    /// List what would be processed or skipped; write nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Take shard K of N (K from 0): the sessions whose hashed session_id falls in it.
    /// Without it, SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT or
    /// JOB_COMPLETION_INDEX/ROBOCAL_SHARDS choose the shard.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Wait for another run's lock on the output instead of refusing.
    #[arg(long)]
    pub wait: bool,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
    let Some((loaded, plan)) = super::validate::load_and_plan(&a.config) else {
        return Ok(ExitCode::from(super::validate::EXIT_INVALID));
    };
    let shard = match &a.shard {
        Some(s) => Some(Shard::parse(s).map_err(|e| anyhow::anyhow!("--shard {e}"))?),
        None => Shard::from_env(&|k| std::env::var(k).ok()).map_err(|e| anyhow::anyhow!(e))?,
    };
    let opts = Options {
        archive: a.archive,
        out: a.out,
        force: a.force,
        sessions: a.sessions,
        dry_run: a.dry_run,
        shard,
        wait: a.wait,
        progress: true,
    };
    let s = match run::run(&loaded, &plan, &opts) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("robocal: error: {e}");
            return Ok(ExitCode::from(2));
        }
    };
    if a.dry_run {
        for (id, o) in &s.sessions {
            let what = if *o == Outcome::Skipped {
                "skip (unchanged)"
            } else {
                "process"
            };
            println!("{what:16} {id}");
        }
        println!(
            "{} sessions in {}, {} selected{}",
            s.seen,
            s.archive.display(),
            s.selected,
            shard.map(|k| format!(" (shard {k})")).unwrap_or_default()
        );
        return Ok(ExitCode::SUCCESS);
    }
    for (id, o) in &s.sessions {
        if let Outcome::Failed(n) = o {
            println!("failed  {id} ({n} failures rows)");
        }
    }
    println!(
        "robocal run {}: {} sessions seen, {} selected{}: {} processed, {} skipped (unchanged), {} failed, in {:.1} s",
        s.run_id,
        s.seen,
        s.selected,
        shard.map(|k| format!(" (shard {k})")).unwrap_or_default(),
        s.processed,
        s.skipped,
        s.failed,
        s.seconds
    );
    let mut stages: Vec<(&String, &f64)> = s.stage_seconds.iter().collect();
    stages.sort_by(|a, b| b.1.total_cmp(a.1));
    if !stages.is_empty() {
        let top: Vec<String> = stages
            .iter()
            .map(|(k, v)| format!("{k} {v:.1} s"))
            .collect();
        println!("time per stage (summed over sessions): {}", top.join(", "));
    }
    println!(
        "tables: {}/{{calibrations,poses,spheres,failures,runs}}",
        s.out.display()
    );
    let code = if s.failed > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    };
    if shard.is_none() && loaded.config.drift.as_ref().is_some_and(|d| d.after_run) {
        let drift_ok = match super::drift::spawn(&a.config, Some(&s.out), false, false) {
            Ok(Some(status)) if status.success() => true,
            Ok(Some(status)) => {
                eprintln!("robocal: error: the drift analysis after the run failed ({status})");
                false
            }
            Ok(None) => {
                eprintln!(
                    "robocal: error: the config asks for drift analysis after the run: {}",
                    super::drift::missing()
                );
                false
            }
            Err(e) => {
                eprintln!("robocal: error: {e:#}");
                false
            }
        };
        if !drift_ok && s.failed == 0 {
            return Ok(ExitCode::from(3));
        }
    }
    Ok(code)
}
