//! `robocal drift` on a simulated season with known drifts (configs/scenarios/
//! tilt-and-knock.yaml): the alerts name what was put in, on the night it was put in, and
//! nothing else. (The noise-only case is the 30-night archive of `pipeline.rs`, whose run ends
//! with the analysis: no alert.)

use std::path::Path;
use std::process::Command;

use polars::prelude::*;
use robocal_acceptance::repo_root;
use robocal_datasets::scenario::Scenario;

use crate::{drift_binary, run_in_process};

pub fn strings(df: &DataFrame, name: &str) -> Vec<String> {
    df.column(name)
        .and_then(|c| {
            c.str()
                .map(|s| s.iter().map(|x| x.unwrap_or("").to_string()).collect())
        })
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn table(path: &Path) -> DataFrame {
    LazyFrame::scan_parquet(
        PlRefPath::new(path.to_str().expect("utf-8")),
        ScanArgsParquet::default(),
    )
    .and_then(LazyFrame::collect)
    .unwrap_or_else(|e| panic!("polars reads {}: {e}", path.display()))
}

/// (parameter, kind, date) of every alert.
fn alerts(out: &Path) -> Vec<(String, String, String)> {
    let df = table(&out.join("alerts/alerts.parquet"));
    let dates: Vec<String> = df
        .column("date")
        .and_then(|c| c.cast(&DataType::String))
        .map(|c| {
            c.str()
                .map(|s| s.iter().map(|x| x.unwrap_or("").to_string()).collect())
                .unwrap_or_default()
        })
        .expect("date");
    strings(&df, "parameter")
        .into_iter()
        .zip(strings(&df, "kind"))
        .zip(dates)
        .map(|((p, k), d)| (p, k, d))
        .collect()
}

#[test]
fn a_knock_and_a_tilt_are_named_and_stable_parameters_stay_quiet() {
    // The shipped scenario: the laser plane tilts 0.001° a night, and the sensor is knocked
    // 0.3 mm along the flange x axis on night 15 (2026-11-16). The test simulates 10 scan
    // frames a night instead of 60 (a sixth of the simulation time; the sphere is still
    // measured every night, only less precisely), every other setting as shipped.
    let mut scenario = Scenario::read(&repo_root().join("configs/scenarios/tilt-and-knock.yaml"))
        .expect("the shipped scenario reads");
    scenario.file.scan_frames = 10;
    let work = tempfile::tempdir().expect("tmp");
    let archive = work.path().join("archive");
    scenario.write_archive(&archive).expect("simulate");
    let out = work.path().join("out");
    let config = repo_root().join("configs/nightly.yaml");
    // The run ends with the analysis (drift.after_run in nightly.yaml).
    assert_eq!(
        run_in_process(&config, &archive, &out, &[]),
        std::process::ExitCode::SUCCESS
    );
    let got = alerts(&out);
    let has = |p: &str, k: &str| got.iter().any(|(pp, kk, _)| pp == p && kk == k);

    // The knock: a step in X's x translation, and in X's distance from its baseline, on its
    // exact night; X's distance is out of tolerance (0.05 mm) from that night on.
    for p in ["x_tx_mm", "x_translation_distance_mm"] {
        let steps: Vec<&String> = got
            .iter()
            .filter(|(pp, k, _)| pp == p && k == "step")
            .map(|(_, _, d)| d)
            .collect();
        assert_eq!(steps, vec!["2026-11-16"], "{p}: {got:?}");
    }
    assert!(
        got.contains(&(
            "x_translation_distance_mm".into(),
            "tolerance".into(),
            "2026-11-16".into()
        )),
        "{got:?}"
    );
    // The tilt: 0.029° by the last night, so a trend in the plane's normal and a tolerance
    // alert (0.02°) on its angle from the baseline.
    assert!(
        has("plane_normal_angle_deg", "trend")
            || has("plane_nx", "trend")
            || has("plane_nz", "trend"),
        "{got:?}"
    );
    assert!(has("plane_normal_angle_deg", "tolerance"), "{got:?}");
    // Nothing else steps: not the camera, not Z, not the plane (its drift is a trend).
    for (p, k, d) in &got {
        if k == "step" {
            assert!(p.starts_with("x_t"), "a step in {p} on {d}: {got:?}");
        }
        assert!(
            !(p.starts_with("fu") || p.starts_with("fv") || p.starts_with("z_")),
            "a {k} alert on the stable {p} ({d}): {got:?}"
        );
    }

    // The drift table: a row per night and parameter, deviations in sd units.
    let drift = table(&out.join("drift/drift.parquet"));
    let n = crate::estimated_parameters();
    assert_eq!(drift.height(), 30 * n);
    let x = drift
        .clone()
        .lazy()
        .filter(col("parameter").eq(lit("x_tx_mm")))
        .sort(["recorded_at"], SortMultipleOptions::default())
        .collect()
        .expect("x_tx_mm rows");
    let dev: Vec<f64> = x
        .column("deviation")
        .and_then(|c| c.f64().map(|a| a.into_no_null_iter().collect()))
        .expect("deviation");
    // The deviation after the knock is the knock, to 0.01 mm (some fifteen of the night's
    // standard deviations of about 0.0007 mm: the night-to-night noise).
    assert!((dev[20] - 0.3).abs() < 0.01, "{dev:?}");
    assert!(dev[3].abs() < 0.01, "{dev:?}");
    let z: Vec<f64> = x
        .column("deviation_sd")
        .and_then(|c| c.f64().map(|a| a.into_no_null_iter().collect()))
        .expect("deviation_sd");
    assert!(z[20] > 50.0, "the knock in sd units: {z:?}");

    // Plots: a PNG and an SVG per parameter, and the station's dashboard.
    let plots = out.join("plots/cell-2");
    for f in [
        "dashboard.png",
        "ls-07/x_tx_mm.png",
        "ls-07/plane_normal_angle_deg.png",
    ] {
        let img = image::open(plots.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(img.width() >= 800, "{f}");
    }
    let svg = std::fs::read_to_string(plots.join("dashboard.svg")).expect("svg");
    assert!(
        svg.starts_with("<svg") && svg.contains("x_tx_mm"),
        "the SVG names its panels"
    );

    // `robocal drift` again, as a process (the command a user types), with its summary.
    let o = Command::new(env!("CARGO_BIN_EXE_robocal-under-test"))
        .env("ROBOCAL_DRIFT_BIN", drift_binary())
        .args(["drift", config.to_str().expect("utf-8"), "--out"])
        .arg(&out)
        .args(["--no-plots", "--fail-on-alert"])
        .output()
        .expect("robocal drift");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(1),
        "alerts with --fail-on-alert: {stdout}"
    );
    assert!(
        stdout.contains("cell-2 / ls-07: 30 nights") && stdout.contains("ALERT step      x_tx_mm"),
        "{stdout}"
    );
    assert_eq!(alerts(&out), got, "the same analysis twice");
}

#[test]
fn drift_without_tables_or_binary_says_why() {
    let work = tempfile::tempdir().expect("tmp");
    let config = repo_root().join("configs/nightly.yaml");
    let o = Command::new(drift_binary())
        .arg(&config)
        .arg("--out")
        .arg(work.path())
        .output()
        .expect("robocal-drift");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!(
            "{}/calibrations: no calibrations table here",
            work.path().display()
        )),
        "{err}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_robocal-under-test"))
        .env("ROBOCAL_DRIFT_BIN", work.path().join("nothing-here"))
        .arg("drift")
        .arg(&config)
        .output()
        .expect("robocal drift");
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("nothing-here: cannot run"), "{err}");
}
