//! End-to-end acceptance tests: one binary, a module per topic.

mod architecture;
mod calibration;
mod cli;
mod configs;
mod drift;
mod faults;
mod kinematics;
mod markerless;
mod pipeline;
mod real_data;
mod robustness;
mod stages;
mod storage;

use std::process::ExitCode;

use clap::Parser;

/// Runs `robocal ARGS…` in-process, as the binary would, and returns its exit code.
pub fn robocal(args: &[&str]) -> ExitCode {
    robocal::cli::drift::set_binary(drift_binary());
    let cli =
        robocal::cli::Cli::try_parse_from(std::iter::once("robocal").chain(args.iter().copied()))
            .unwrap_or_else(|e| panic!("bad arguments {args:?}: {e}"));
    robocal::cli::run(cli).unwrap_or_else(|e| panic!("robocal {args:?} failed: {e:#}"))
}

/// The drift analysis binary under test (built from drift/src/main.rs): what `robocal drift`
/// and `robocal run`'s after-run step execute.
pub fn drift_binary() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_robocal-drift-under-test"))
}

/// `robocal run CONFIG --archive ARCHIVE --out OUT EXTRA…`, in-process.
pub fn run_in_process(
    config: &std::path::Path,
    archive: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> ExitCode {
    let mut args = vec![
        "run",
        config.to_str().expect("utf-8"),
        "--archive",
        archive.to_str().expect("utf-8"),
        "--out",
        out.to_str().expect("utf-8"),
    ];
    args.extend_from_slice(extra);
    robocal(&args)
}

/// The parameters a nightly run without `kinematics: theta0` gives values for: every one but
/// the θ0 corrections, which stay null (and a parameter without values has no drift rows).
pub fn estimated_parameters() -> usize {
    robocal::tables::parameters::PARAMETERS
        .iter()
        .filter(|p| !p.name.starts_with("theta0_"))
        .count()
}
