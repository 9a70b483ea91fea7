//! `robocal run` over simulated archives: every table, read back with Polars; incremental
//! reruns; SIGKILL and rerun; broken sessions; shards. The archive is simulated once and
//! shared; a test that changes an archive works on its own copy.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::sync::OnceLock;
use std::time::Duration;

use polars::prelude::*;
use robocal::config;
use robocal::dag;
use robocal::run::{self, Options};
use robocal_acceptance::{copy_dir, repo_root, tree};
use robocal_datasets::scenario::Scenario;

use crate::run_in_process;

/// The night count of the shared archive.
const NIGHTS: usize = 30;

/// A 30-night archive of one station: 5 poses and 10 scan frames a night, so that the whole
/// archive simulates in about a minute (the pipeline does not care how many).
pub fn archive() -> &'static Path {
    static ARCHIVE: OnceLock<PathBuf> = OnceLock::new();
    ARCHIVE.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tmp").keep();
        let scenario = dir.join("thirty.yaml");
        std::fs::write(
            &scenario,
            format!(
                "preset: paper\nstation: cell-9\nsensor: ls-2\nstart: 2026-10-01T01:30:00Z\nnights: {NIGHTS}\nseed: 90\nposes: 5\nscan_frames: 10\npixel_sigma: 1.5\nencoder_sigma_deg: 0.0\n"
            ),
        )
        .expect("write scenario");
        let out = dir.join("archive");
        Scenario::read(&scenario)
            .expect("scenario")
            .write_archive(&out)
            .expect("simulate");
        out
    })
}

pub fn nightly() -> PathBuf {
    repo_root().join("configs/nightly.yaml")
}

/// nightly.yaml without the drift analysis after the run (for the runs a test kills: an
/// orphaned analysis would outlive its killed parent).
pub fn nightly_without_drift(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(nightly()).expect("nightly.yaml");
    assert!(
        text.contains("after_run: true"),
        "nightly.yaml runs drift after the run"
    );
    let f = dir.join("nightly-no-drift.yaml");
    std::fs::write(&f, text.replace("after_run: true", "after_run: false")).expect("write");
    f
}

pub fn frame(out: &Path, table: &str) -> DataFrame {
    let dir = out.join(table);
    LazyFrame::scan_parquet(
        PlRefPath::new(dir.to_str().expect("utf-8")),
        ScanArgsParquet::default(),
    )
    .and_then(LazyFrame::collect)
    .unwrap_or_else(|e| panic!("polars reads {}: {e}", dir.display()))
}

/// The table files (runs excepted: each run adds its own), with their bytes.
fn table_files(out: &Path) -> BTreeMap<String, Vec<u8>> {
    tree(out)
        .into_iter()
        .filter(|(k, _)| k.ends_with(".parquet") && !k.starts_with("runs/"))
        .collect()
}

pub fn summary(archive: &Path, out: &Path, opts: Options) -> run::Summary {
    let loaded = config::load(&nightly()).expect("nightly.yaml loads");
    let plan = dag::plan(&loaded).expect("nightly.yaml plans");
    run::run(
        &loaded,
        &plan,
        &Options {
            archive: Some(archive.to_path_buf()),
            out: Some(out.to_path_buf()),
            ..opts
        },
    )
    .expect("the run proceeds")
}

fn col_f64(df: &DataFrame, name: &str) -> Vec<f64> {
    df.column(name)
        .and_then(|c| c.f64().map(|a| a.into_no_null_iter().collect()))
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn nightly_over_thirty_nights_then_incremental_reruns() {
    let work = tempfile::tempdir().expect("tmp");
    let arch = work.path().join("archive");
    copy_dir(archive(), &arch);
    let before = tree(&arch);
    let out = work.path().join("out");
    assert_eq!(
        run_in_process(&nightly(), &arch, &out, &[]),
        ExitCode::SUCCESS
    );
    let cal = frame(&out, "calibrations");
    assert_eq!(cal.height(), NIGHTS);
    let status: Vec<String> = cal
        .column("status")
        .and_then(|c| {
            c.str()
                .map(|s| s.iter().map(|x| x.unwrap_or("").to_string()).collect())
        })
        .expect("status");
    assert!(status.iter().all(|s| *s == "ok"), "{status:?}");
    // The hive partition is a date column, one per night.
    let dates = cal.column("date").expect("date partition");
    assert!(
        matches!(dates.dtype(), DataType::Date),
        "{:?}",
        dates.dtype()
    );
    assert_eq!(dates.n_unique().expect("unique"), NIGHTS);
    // Every night carries its uncertainty: the focal length's, a fraction of a pixel.
    for s in col_f64(&cal, "fu_px_sd") {
        assert!(s > 0.0 && s < 1.0, "fu sd {s}");
    }
    let poses = frame(&out, "poses");
    assert_eq!(poses.height(), NIGHTS * 5);
    let spheres = frame(&out, "spheres");
    assert_eq!(spheres.height(), NIGHTS);
    // Each night's diameter against the certificate (44.8614 mm): within 0.05 mm, about
    // 10 standard deviations of a 10-frame scan (the tolerance is for a gross error only).
    for (d, r) in col_f64(&spheres, "diameter_mm")
        .iter()
        .zip(col_f64(&spheres, "reference_diameter_mm"))
    {
        assert!((d - r).abs() < 0.05, "diameter {d} against {r}");
    }
    let runs = frame(&out, "runs");
    assert_eq!(runs.height(), 1);
    assert!(
        !out.join("failures").exists(),
        "no failures on a good archive"
    );
    // The run ended with the drift analysis (nightly.yaml's `drift.after_run`). Nothing drifts
    // in this archive (only pixel noise differs from night to night): no alert at all.
    let drift = frame(&out, "drift");
    let parameters = crate::estimated_parameters();
    assert_eq!(
        drift.height(),
        NIGHTS * parameters,
        "a row per night and parameter"
    );
    let alerts = frame(&out, "alerts");
    assert_eq!(
        alerts.height(),
        0,
        "noise only, yet alerts: {:?}",
        crate::drift::strings(&alerts, "detail")
    );
    assert!(out.join("plots/cell-9/dashboard.png").is_file());

    // A rerun with nothing new processes nothing and changes no table file.
    let tables = table_files(&out);
    let s = summary(&arch, &out, Options::default());
    assert_eq!((s.processed, s.skipped, s.failed), (0, NIGHTS, 0));
    assert_eq!(
        table_files(&out),
        tables,
        "a rerun leaves every table file as it was"
    );
    assert_eq!(frame(&out, "runs").height(), 2, "one runs row per run");

    // One more night: exactly that one is processed.
    let extra = work.path().join("extra.yaml");
    std::fs::write(
        &extra,
        "preset: paper\nstation: cell-9\nsensor: ls-2\nstart: 2026-10-31T01:30:00Z\nnights: 1\nseed: 91\nposes: 5\nscan_frames: 10\n",
    )
    .expect("write");
    Scenario::read(&extra)
        .expect("scenario")
        .write_archive(&arch)
        .expect("simulate");
    let s = summary(&arch, &out, Options::default());
    assert_eq!((s.processed, s.skipped, s.failed), (1, NIGHTS, 0));
    let after = table_files(&out);
    assert_eq!(
        after.len(),
        tables.len() + 3,
        "one more file in each of three tables"
    );
    for (k, v) in &tables {
        assert_eq!(after.get(k), Some(v), "{k} unchanged");
    }
    assert_eq!(frame(&out, "calibrations").height(), NIGHTS + 1);
    // The archive is only ever read (the added night aside).
    let now = tree(&arch);
    for (k, v) in &before {
        assert_eq!(now.get(k), Some(v), "archive file {k}");
    }
    // --force reprocesses, and replaces rather than duplicates.
    let s = summary(
        &arch,
        &out,
        Options {
            force: true,
            sessions: Some("cell-9-2026-10-0*".into()),
            ..Options::default()
        },
    );
    assert_eq!(s.processed, 9);
    assert_eq!(frame(&out, "calibrations").height(), NIGHTS + 1);
}

#[test]
fn shards_cover_every_session_exactly_once() {
    let out = tempfile::tempdir().expect("tmp");
    let all: Vec<String> = summary(
        archive(),
        out.path(),
        Options {
            dry_run: true,
            ..Options::default()
        },
    )
    .sessions
    .into_iter()
    .map(|(id, _)| id)
    .collect();
    assert_eq!(all.len(), NIGHTS);
    for n in [2u64, 3, 7] {
        let mut seen: Vec<String> = Vec::new();
        for k in 0..n {
            let s = summary(
                archive(),
                out.path(),
                Options {
                    dry_run: true,
                    shard: Some(run::discover::Shard { index: k, count: n }),
                    ..Options::default()
                },
            );
            seen.extend(s.sessions.into_iter().map(|(id, _)| id));
        }
        seen.sort();
        let mut want = all.clone();
        want.sort();
        assert_eq!(seen, want, "{n} shards");
    }
    // Two real shards side by side into one output write disjoint files, all the sessions.
    let few = "cell-9-2026-10-1?T*";
    let shard = |k: &str| {
        run_in_process(
            &nightly(),
            archive(),
            out.path(),
            &["--sessions", few, "--shard", k],
        )
    };
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| shard("0/2"));
        let b = s.spawn(|| shard("1/2"));
        (a.join().expect("shard 0"), b.join().expect("shard 1"))
    });
    assert_eq!((a, b), (ExitCode::SUCCESS, ExitCode::SUCCESS));
    let cal = frame(out.path(), "calibrations");
    assert_eq!(cal.height(), 10, "sessions 10 to 19, once each");
    assert_eq!(
        frame(out.path(), "runs").height(),
        2,
        "one runs row per shard"
    );
}

/// The process under test (built from pipeline/src/main.rs).
fn binary() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_robocal-under-test"))
}

#[test]
fn sigkill_at_any_moment_then_rerun_gives_the_uninterrupted_tables() {
    let few = "cell-9-2026-10-2?T*";
    let configs = tempfile::tempdir().expect("tmp");
    let config = nightly_without_drift(configs.path());
    let reference = tempfile::tempdir().expect("tmp");
    assert_eq!(
        run_in_process(&config, archive(), reference.path(), &["--sessions", few]),
        ExitCode::SUCCESS
    );
    let want = table_files(reference.path());
    assert_eq!(want.len(), 30, "ten sessions, three tables");
    let out = tempfile::tempdir().expect("tmp");
    let args = |c: &mut Command| {
        c.arg("run")
            .arg(&config)
            .arg("--archive")
            .arg(archive())
            .arg("--out")
            .arg(out.path())
            .arg("--sessions")
            .arg(few)
            .env("RAYON_NUM_THREADS", "2");
    };
    // Killed at moments spread over a run (about 4 s here in a debug build), each run
    // picking up what the one before left.
    for ms in [150u64, 700, 1300, 400, 2100, 900, 3000] {
        let mut c = Command::new(binary());
        args(&mut c);
        let mut child = c
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("spawn");
        std::thread::sleep(Duration::from_millis(ms));
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
        // Whatever is visible is whole: every .parquet file Polars can read.
        for table in ["calibrations", "poses", "spheres"] {
            if tree(&out.path().join(table))
                .keys()
                .any(|k| k.ends_with(".parquet"))
            {
                frame(out.path(), table);
            }
        }
    }
    let mut c = Command::new(binary());
    args(&mut c);
    let status = c.output().expect("final run");
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    assert_eq!(
        table_files(out.path()),
        want,
        "the same files, byte for byte, as the uninterrupted run"
    );
    // No temporaries are left behind either.
    assert!(
        tree(out.path()).keys().all(|k| !k.contains(".tmp-")),
        "temporaries swept"
    );
}

/// configs/nightly.yaml with an external node between `cloud` and `sphere`.
fn with_external(dir: &Path, command: &[&str]) -> PathBuf {
    let text = std::fs::read_to_string(nightly()).expect("nightly.yaml");
    let list = command
        .iter()
        .map(|c| format!("\"{c}\""))
        .collect::<Vec<_>>()
        .join(", ");
    let text = text.replace(
        "  - id: sphere\n    kind: sphere_fit\n    inputs: {points: cloud.points, calibration: refine.calibration}\n",
        &format!(
            "  - id: filter\n    kind: external\n    inputs: {{points: cloud.points}}\n    params: {{command: [{list}], timeout_s: 60}}\n  - id: sphere\n    kind: sphere_fit\n    inputs: {{points: filter.points, calibration: refine.calibration}}\n"
        ),
    );
    assert!(
        text.contains("kind: external"),
        "nightly.yaml's sphere node moved"
    );
    let path = dir.join("external.yaml");
    std::fs::write(&path, text).expect("write config");
    path
}

#[test]
fn an_external_stage_filters_the_cloud_over_arrow_ipc() {
    let work = tempfile::tempdir().expect("tmp");
    let one = ["--sessions", "cell-9-2026-10-05T*"];
    let plain = work.path().join("plain");
    assert_eq!(
        run_in_process(&nightly(), archive(), &plain, &one),
        ExitCode::SUCCESS
    );
    let base = frame(&plain, "spheres");
    let centre_z = col_f64(&base, "center_z_mm")[0];
    let total = |df: &DataFrame| {
        let c = |n: &str| {
            df.column(n)
                .and_then(|c| c.i64().map(|a| a.get(0)))
                .expect(n)
        };
        c("points_used").unwrap_or(0) + c("points_rejected").unwrap_or(0)
    };
    let script = env!("CARGO_BIN_EXE_clip-below-table");
    // Keeping every point: the same sphere as without the stage, to the last bit.
    let all = work.path().join("all");
    let cfg = with_external(work.path(), &[script, "-1e9"]);
    assert_eq!(
        run_in_process(&cfg, archive(), &all, &one),
        ExitCode::SUCCESS
    );
    let same = frame(&all, "spheres");
    assert_eq!(col_f64(&same, "diameter_mm"), col_f64(&base, "diameter_mm"));
    assert_eq!(total(&same), total(&base));
    // Keeping the points above the sphere's centre: fewer points, the same ball within
    // 0.05 mm (a cap of the sphere determines it less well, not differently).
    let cap = work.path().join("cap");
    let cfg = with_external(work.path(), &[script, &format!("{centre_z}")]);
    assert_eq!(
        run_in_process(&cfg, archive(), &cap, &one),
        ExitCode::SUCCESS
    );
    let clipped = frame(&cap, "spheres");
    assert!(
        total(&clipped) < total(&base),
        "{} < {}",
        total(&clipped),
        total(&base)
    );
    let d = col_f64(&clipped, "diameter_mm")[0];
    let r = col_f64(&clipped, "reference_diameter_mm")[0];
    assert!((d - r).abs() < 0.05, "{d} against {r}");
    // A command that fails: a failures row naming it with its stderr; the calibration stands.
    let bad = work.path().join("bad");
    let cfg = with_external(work.path(), &["sh", "-c", "echo no luck >&2; exit 3"]);
    assert_eq!(
        run_in_process(&cfg, archive(), &bad, &one),
        ExitCode::from(1)
    );
    let f = frame(&bad, "failures");
    let msg = f
        .column("error")
        .and_then(|c| c.str().map(|s| s.get(0).unwrap_or("").to_string()))
        .expect("error");
    assert!(
        msg.contains("exited with") && msg.contains("no luck"),
        "{msg}"
    );
    let cal = frame(&bad, "calibrations");
    let status = cal
        .column("status")
        .and_then(|c| c.str().map(|s| s.get(0).unwrap_or("").to_string()))
        .expect("status");
    assert_eq!(status, "partial");
}

#[test]
fn a_bench_session_runs_through_either_config_and_a_held_lock_refuses_a_second_run() {
    use robocal_datasets::preset::Cell;
    use robocal_datasets::simulate::{Options as Sim, Variant, write_session};
    let work = tempfile::tempdir().expect("tmp");
    let arch = work.path().join("bench");
    let mut opts = Sim::new(41);
    opts.scan_frames = 0;
    opts.poses = 5;
    opts.variant = Variant::Bench;
    write_session(&Cell::preset("paper").expect("preset"), &opts, &arch).expect("simulates");
    for config in ["nightly.yaml", "bench.yaml"] {
        let out = work.path().join(config);
        let cfg = repo_root().join("configs").join(config);
        assert_eq!(
            run_in_process(&cfg, &arch, &out, &[]),
            ExitCode::SUCCESS,
            "{config}"
        );
        let cal = frame(&out, "calibrations");
        assert_eq!(cal.height(), 1, "{config}");
        // No robot: no X (a null, not a number), a laser plane from the stripes.
        let x = cal.column("x_tx_mm").expect("x_tx_mm");
        assert_eq!(x.null_count(), 1, "{config}: X is null");
        assert_eq!(col_f64(&cal, "plane_d_mm").len(), 1, "{config}: a plane");
        assert!(
            !out.join("spheres").exists(),
            "{config}: no scan, no sphere"
        );
    }
    // While another run holds the output, a run is refused (exit 2) and writes nothing.
    let out = work.path().join("locked");
    let held = run::lock::acquire(&out, None, false).expect("lock");
    assert_eq!(
        run_in_process(&nightly(), &arch, &out, &["--force"]),
        ExitCode::from(2)
    );
    assert!(!out.join("calibrations").exists());
    drop(held);
    assert_eq!(
        run_in_process(&nightly(), &arch, &out, &[]),
        ExitCode::SUCCESS
    );
    // An output inside the archive is refused: the archive is never written.
    let inside = arch.join("tables");
    assert_eq!(
        run_in_process(&nightly(), &arch, &inside, &[]),
        ExitCode::from(2)
    );
    assert!(!inside.exists());
}
