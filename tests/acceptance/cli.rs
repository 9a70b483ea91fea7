//! The commands of README, run as a user runs them.

use std::process::ExitCode;

use robocal_core::session::Session;

use crate::robocal;

#[test]
fn simulate_a_preset_then_check_it() {
    let out = tempfile::tempdir().expect("tmp");
    let o = out.path().to_str().expect("utf-8 path");
    let code = robocal(&[
        "simulate",
        "--preset",
        "paper",
        "--seed",
        "1",
        "--out",
        o,
        "--poses",
        "4",
        "--scan-frames",
        "3",
    ]);
    assert_eq!(code, ExitCode::SUCCESS);
    let dir = out.path().join("2026-12-01").join("cell-1-2026-12-01T0200");
    assert!(
        dir.join("truth.yaml").is_file(),
        "session at OUT/YYYY-MM-DD/<session_id>/"
    );
    assert_eq!(
        robocal(&["check", dir.to_str().expect("utf-8")]),
        ExitCode::SUCCESS
    );
    // No temporary directory is left beside it.
    let leftovers: Vec<_> = std::fs::read_dir(out.path().join("2026-12-01"))
        .expect("day dir")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

#[test]
fn check_fails_on_a_broken_session() {
    let out = tempfile::tempdir().expect("tmp");
    let o = out.path().to_str().expect("utf-8 path");
    assert_eq!(
        robocal(&[
            "simulate",
            "--preset",
            "wide",
            "--out",
            o,
            "--poses",
            "3",
            "--scan-frames",
            "0",
            "--variant",
            "bench"
        ]),
        ExitCode::SUCCESS
    );
    let dir = out.path().join("2026-12-01").join("cell-1-2026-12-01T0200");
    let yaml = std::fs::read_to_string(dir.join("session.yaml")).expect("read");
    std::fs::write(
        dir.join("session.yaml"),
        yaml.replace("polarity: light_on_dark", "polarity: light-on-dark"),
    )
    .expect("write");
    assert_eq!(
        robocal(&["check", dir.to_str().expect("utf-8")]),
        ExitCode::from(1)
    );
    let Err(e) = Session::read(&dir) else {
        panic!("must fail")
    };
    assert!(e.to_string().ends_with(
        "session.yaml:17:13: `target.polarity` must be `dark_on_light` or `light_on_dark`, found `light-on-dark`"
    ), "{e}");
}

#[test]
fn simulate_a_scenario_archive() {
    let out = tempfile::tempdir().expect("tmp");
    let scenario = out.path().join("two-nights.yaml");
    std::fs::write(
        &scenario,
        "preset: paper\nstation: cell-7\nsensor: ls-3\nstart: 2026-11-30T23:30:00-01:00\nnights: 2\nposes: 3\nscan_frames: 0\n\
         drift:\n  - {param: focal_rel, value: [1.0e-4], profile: step, night: 1}\n",
    )
    .expect("write");
    let o = out.path().join("archive");
    let code = robocal(&[
        "simulate",
        "--scenario",
        scenario.to_str().expect("utf-8"),
        "--out",
        o.to_str().expect("utf-8"),
    ]);
    assert_eq!(code, ExitCode::SUCCESS);
    // 23:30 at −01:00 is 00:30 UTC the next day: the UTC date names the folder.
    for (date, id) in [
        ("2026-12-01", "cell-7-2026-12-01T0030"),
        ("2026-12-02", "cell-7-2026-12-02T0030"),
    ] {
        let s = Session::read(&o.join(date).join(id)).expect("scenario sessions read");
        assert_eq!(s.meta.station, "cell-7");
    }
}
