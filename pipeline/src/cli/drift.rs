//! `robocal drift CONFIG [--out DIR]`: the drift analysis of the tables (docs/drift.md).
//!
//! The analysis links Polars, whose optimised build is long, so it is its own binary,
//! `robocal-drift` (crate `drift/`), and `robocal` runs it: `ROBOCAL_DRIFT_BIN` if set, else
//! `robocal-drift` beside this executable, else on `PATH`. `robocal run` runs it the same way
//! after a whole-archive run when the config's `drift.after_run` is set.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, ExitStatus};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The pipeline configuration (YAML): its `drift:` section, and its `out:` unless --out.
    pub config: PathBuf,
    /// The output root holding the tables, instead of the config's `out`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the tables only, no plots.
    #[arg(long)]
    pub no_plots: bool,
    /// Exit 1 when there is any alert.
    #[arg(long)]
    pub fail_on_alert: bool,
}

/// The name of the analysis binary.
pub const BINARY: &str = "robocal-drift";

static OVERRIDE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();

/// Makes this process use `path` as the analysis binary (tests that run `robocal` in-process
/// with their own build of it). The first call wins.
pub fn set_binary(path: PathBuf) {
    let _ = OVERRIDE.set(path);
}

/// Where the analysis binary is, if anywhere.
pub fn binary() -> Option<PathBuf> {
    if let Some(p) = OVERRIDE.get() {
        return Some(p.clone());
    }
    if let Some(p) = std::env::var_os("ROBOCAL_DRIFT_BIN") {
        return Some(PathBuf::from(p));
    }
    let beside = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(|d| d.join(BINARY)))
        .filter(|p| p.is_file());
    beside.or_else(|| {
        std::env::split_paths(&std::env::var_os("PATH")?)
            .map(|d| d.join(BINARY))
            .find(|p| p.is_file())
    })
}

/// Why there is no analysis binary, and how to get one.
pub fn missing() -> String {
    format!(
        "`robocal drift` needs the `{BINARY}` binary (the analysis links Polars, so it is built \
         apart): `cargo build --release -p robocal-drift` puts it beside `robocal` in \
         target/release, `cargo install --path drift` on PATH, or set ROBOCAL_DRIFT_BIN"
    )
}

/// Runs the analysis binary; `None` when there is none.
pub fn spawn(
    config: &Path,
    out: Option<&Path>,
    no_plots: bool,
    fail_on_alert: bool,
) -> anyhow::Result<Option<ExitStatus>> {
    let Some(bin) = binary() else {
        return Ok(None);
    };
    let mut args: Vec<OsString> = vec![config.into()];
    if let Some(o) = out {
        args.push("--out".into());
        args.push(o.into());
    }
    if no_plots {
        args.push("--no-plots".into());
    }
    if fail_on_alert {
        args.push("--fail-on-alert".into());
    }
    let status = Command::new(&bin)
        .args(&args)
        .status()
        .map_err(|e| anyhow::anyhow!("{}: cannot run: {e}", bin.display()))?;
    Ok(Some(status))
}

fn code(status: ExitStatus) -> ExitCode {
    match status.code() {
        Some(c) => ExitCode::from(u8::try_from(c).unwrap_or(2)),
        None => ExitCode::from(2),
    }
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    match spawn(&a.config, a.out.as_deref(), a.no_plots, a.fail_on_alert)? {
        Some(status) => Ok(code(status)),
        None => {
            eprintln!("robocal: error: {}", missing());
            Ok(ExitCode::from(2))
        }
    }
}
