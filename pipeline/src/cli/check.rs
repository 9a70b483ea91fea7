//! `robocal check SESSION_DIR…`: read sessions with the strict reader and report every
//! problem, `file:line:column: message`. Exit 0 if all are valid, 1 otherwise.

use std::path::PathBuf;
use std::process::ExitCode;

use robocal_core::session::Session;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Session directories (each holds a session.yaml).
    #[arg(required = true)]
    pub sessions: Vec<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut bad = 0;
    for dir in &args.sessions {
        match Session::read(dir) {
            Ok(s) => {
                let scan = s.scan.as_ref().map_or(0, Vec::len);
                println!(
                    "{}: ok — {} ({}), {} poses, {} scan frames, recorded {}",
                    dir.display(),
                    s.meta.session_id,
                    s.meta.station,
                    s.poses.len(),
                    scan,
                    s.meta.recorded_at
                );
            }
            Err(e) => {
                bad += 1;
                eprintln!("{e}");
            }
        }
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
