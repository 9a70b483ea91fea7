//! Benchmarks of robocal on simulated `paper` sessions (8 poses × board and stripe image,
//! 60 scan frames, 768 × 576 px, 8-bit PNG), with criterion.
//!
//! - `stage/*`: each stage alone, on inputs prepared once (images decoded beforehand, so a
//!   stage's figure is its own work).
//! - `session/decode_floor`: every image of the session decoded once, the cost no pipeline can
//!   avoid; `session/calibrate`: the session read and calibrated in-process (what `robocal
//!   calibrate` does); `session/pipeline`: the nightly graph over a one-session archive, tables
//!   written (what `robocal run` does per session). Measured in the same run, so their ratio
//!   holds on the same machine state.
//! - `archive/run_8`: `robocal run` over 8 sessions, in parallel on RAYON_NUM_THREADS.
//! - `growth/{scan_frames,poses,pixels}/N`: `session/calibrate` as one of them varies.
//! - `inflate/{fdeflate,zlib_rs,miniz_oxide}`: the session's compressed image data (every PNG's
//!   IDAT stream) inflated by the inflater the PNG decoder uses (fdeflate) and by the two other
//!   pure-Rust ones, each into a buffer of its own and none checking the Adler-32 (the decoder
//!   does not): whether another inflater would lower the decode floor.
//!
//! ```sh
//! cargo bench -p robocal --bench pipeline                          # everything (~15 min)
//! RAYON_NUM_THREADS=1 cargo bench -p robocal --bench pipeline -- 'stage|session'   # one core
//! python3 pipeline/benches/report.py                               # table + docs/images/performance-growth.svg
//! ```
//!
//! The simulated sessions are written once per bench run into a temporary directory, each when
//! the first benchmark that reads it is selected to run.

// A bench panics on a broken setup: that is its error report.
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use criterion::{BenchmarkId, Criterion, SamplingMode, criterion_group};
use robocal_core::decode::{self, Gray};
use robocal_core::session::{Session, Timestamp};
use robocal_datasets::preset::Cell;
use robocal_datasets::simulate::{Options, write_session};
use robocal_stages::vocab::{
    CameraEstimate, HandEye, ImagePaths, LaserPlane, PointCloud, PortType, Poses, RobotPoses,
    Source, StripeCentres, Views,
};
use robocal_stages::{
    circles, cloud, extrinsics, handeye, intrinsics, joint_refine, laser_plane, sphere_fit, stripe,
};

/// The bench's scratch directory (kept for the process's life).
fn scratch() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().expect("a temporary directory"))
        .path()
}

/// Simulates one session of `cell` with `opts` under `scratch()/name/`, once.
fn simulate(name: &str, cell: &Cell, opts: &Options) -> PathBuf {
    let root = scratch().join(name);
    if let Some(existing) = find_session(&root) {
        return existing;
    }
    write_session(cell, opts, &root).expect("simulating a session")
}

/// The session directory under an archive root holding exactly one.
fn find_session(root: &Path) -> Option<PathBuf> {
    let day = std::fs::read_dir(root).ok()?.next()?.ok()?.path();
    Some(std::fs::read_dir(day).ok()?.next()?.ok()?.path())
}

fn paper() -> Cell {
    Cell::preset("paper").expect("the paper preset")
}

/// The reference session: `paper`, seed 1, the simulator's defaults.
fn paper_session() -> &'static PathBuf {
    static S: OnceLock<PathBuf> = OnceLock::new();
    S.get_or_init(|| simulate("paper", &paper(), &Options::new(1)))
}

fn decode_all(session: &Session, paths: &ImagePaths) -> Vec<Gray> {
    paths
        .items
        .iter()
        .map(|(_, p)| {
            decode::decode(
                p,
                session.meta.width,
                session.meta.height,
                &decode::Params::default(),
            )
            .expect("decoding")
            .image
        })
        .collect()
}

/// Every input a stage needs, computed once from the reference session by the nightly graph
/// (each node's output, by its id in configs/nightly.yaml).
struct Prepared {
    session: Session,
    source: Source,
    board: Vec<Gray>,
    stripe: Vec<Gray>,
    scan: Vec<Gray>,
    views: Views,
    stripes: StripeCentres,
    camera: CameraEstimate,
    own: Poses,
    plane: LaserPlane,
    robot: RobotPoses,
    hand_eye: HandEye,
    calibration: robocal_stages::vocab::Calibration,
    scan_centres: StripeCentres,
    cloud: PointCloud,
}

fn prepared() -> &'static Prepared {
    static P: OnceLock<Prepared> = OnceLock::new();
    P.get_or_init(|| {
        let session = Session::read(paper_session()).expect("reading the session");
        let (_, plan) = default_plan();
        let out = robocal::exec::execute(plan, &session);
        assert!(out.failures.is_empty(), "{:?}", out.failures);
        fn get<T: PortType + Clone>(
            out: &robocal::exec::Outcome,
            plan: &robocal::dag::Plan,
            id: &str,
            port: &str,
        ) -> T {
            out.output(plan, id, port)
                .and_then(T::from_value)
                .unwrap_or_else(|| panic!("configs/nightly.yaml's {id}.{port}"))
                .clone()
        }
        let source = Source::of(&session);
        let stripe_paths = source.stripe_images.clone().expect("stripe images");
        let scan_paths = source.scan_images.clone().expect("scan images");
        Prepared {
            board: decode_all(&session, &source.board_images),
            stripe: decode_all(&session, &stripe_paths),
            scan: decode_all(&session, &scan_paths),
            views: get(&out, plan, "detect", "views"),
            stripes: get(&out, plan, "stripes", "centres"),
            camera: get(&out, plan, "intrinsics", "camera"),
            own: get(&out, plan, "extrinsics", "poses"),
            plane: get(&out, plan, "plane", "plane"),
            robot: source.robot.clone().expect("a robot"),
            hand_eye: get(&out, plan, "handeye", "hand_eye"),
            calibration: get(&out, plan, "refine", "calibration"),
            scan_centres: get(&out, plan, "scan_stripes", "centres"),
            cloud: get(&out, plan, "cloud", "points"),
            session,
            source,
        }
    })
}

/// Each stage's default params.
#[derive(Default)]
struct Params {
    circles: circles::Params,
    stripe: stripe::Params,
    intrinsics: intrinsics::Params,
    laser_plane: laser_plane::Params,
    handeye: handeye::Params,
    joint_refine: joint_refine::Params,
    sphere_fit: sphere_fit::Params,
}

fn stages(c: &mut Criterion) {
    let p = prepared();
    let params = Params::default();
    let mut g = c.benchmark_group("stage");
    // One run per sample: these take milliseconds to seconds, and linear sampling would
    // run each n(n+1)/2 times.
    g.sampling_mode(SamplingMode::Flat);
    g.sample_size(10);
    let all_paths = all_image_paths(&p.source);
    g.bench_function("decode", |b| {
        b.iter(|| {
            for paths in &all_paths {
                std::hint::black_box(decode_all(&p.session, paths));
            }
        })
    });
    let target = &p.session.meta.target;
    g.bench_function("circles", |b| {
        b.iter(|| {
            for img in &p.board {
                std::hint::black_box(circles::detect(img, target, &params.circles).ok());
            }
        })
    });
    g.bench_function("stripe_board", |b| {
        b.iter(|| {
            for (s, bd) in p.stripe.iter().zip(&p.board) {
                std::hint::black_box(stripe::extract_on_board(s, bd, None, &params.stripe).ok());
            }
        })
    });
    let along_rows = {
        let k = &p.calibration.refined.camera.intrinsics;
        let plane = p.calibration.refined.plane.as_ref().expect("a plane");
        stripe::scan_direction(&plane.plane.normal, k.fu, k.fv)
    };
    g.bench_function("stripe_scan", |b| {
        b.iter(|| {
            for s in &p.scan {
                std::hint::black_box(stripe::extract_scan(s, along_rows, &params.stripe).ok());
            }
        })
    });
    g.bench_function("intrinsics", |b| {
        b.iter(|| intrinsics::estimate(&p.views.views, &params.intrinsics).expect("intrinsics"))
    });
    g.bench_function("extrinsics", |b| {
        b.iter(|| extrinsics::own_poses(&p.camera, &p.views.views).expect("extrinsics"))
    });
    let stripes_for_views = p.stripes.for_views(&p.views.views);
    let view_ids: Vec<usize> = p.views.views.iter().map(|v| v.pose).collect();
    g.bench_function("laser_plane", |b| {
        b.iter(|| {
            laser_plane::fit(
                &p.camera.camera,
                &p.own.0,
                &stripes_for_views,
                &view_ids,
                &params.laser_plane,
            )
            .expect("plane")
        })
    });
    let robot = p
        .robot
        .for_views(&p.views.views, "handeye")
        .expect("robot poses");
    g.bench_function("handeye", |b| {
        b.iter(|| {
            handeye::solve(
                &p.camera.camera,
                p.camera.rms_px,
                &p.views.views,
                &robot,
                &p.own.0,
                handeye::board_centre(target),
                &params.handeye,
            )
            .expect("handeye")
        })
    });
    g.bench_function("joint_refine", |b| {
        b.iter(|| {
            joint_refine::calibration(
                &p.session.meta.session_id,
                &joint_refine::Inputs {
                    views: &p.views,
                    camera: &p.camera,
                    poses: &p.own,
                    stripes: Some(&p.stripes),
                    plane: Some(&p.plane),
                    robot: Some(&p.robot),
                    hand_eye: Some(&p.hand_eye),
                },
                &params.joint_refine,
            )
            .expect("joint_refine")
        })
    });
    let scan_robot = p.source.scan_robot.as_ref().expect("scan poses");
    g.bench_function("cloud", |b| {
        b.iter(|| cloud::points(&p.scan_centres, &p.calibration, scan_robot).expect("cloud"))
    });
    let certified = p.session.meta.reference.as_ref().map(|r| r.diameter_mm);
    g.bench_function("sphere_fit", |b| {
        b.iter(|| {
            sphere_fit::scan(
                &p.cloud,
                Some(&p.calibration),
                certified,
                &params.sphere_fit,
            )
            .expect("sphere")
        })
    });
    g.finish();
}

/// The embedded nightly graph, planned (what `robocal calibrate` runs).
fn default_plan() -> &'static (robocal::config::Loaded, robocal::dag::Plan) {
    static N: OnceLock<(robocal::config::Loaded, robocal::dag::Plan)> = OnceLock::new();
    N.get_or_init(|| {
        robocal::calibrate::plan(None, &robocal::calibrate::Overrides::default())
            .expect("the embedded graph plans")
    })
}

/// `robocal calibrate`'s work on one session: read it, run the graph.
fn calibrate_session(dir: &Path) -> robocal::calibrate::Calibrated {
    let session = Session::read(dir).expect("reading the session");
    robocal::calibrate::run(&default_plan().1, &session).expect("calibrating")
}

/// The shipped nightly graph, loaded and planned.
fn nightly() -> &'static (robocal::config::Loaded, robocal::dag::Plan) {
    static N: OnceLock<(robocal::config::Loaded, robocal::dag::Plan)> = OnceLock::new();
    N.get_or_init(|| {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/nightly.yaml");
        let loaded = robocal::config::load(&file).expect("configs/nightly.yaml loads");
        let plan = robocal::dag::plan(&loaded).expect("configs/nightly.yaml plans");
        (loaded, plan)
    })
}

/// `robocal run --force` of the nightly graph over `archive` into a fresh output.
fn run_archive(archive: &Path) -> robocal::run::Summary {
    let (loaded, plan) = nightly();
    let out = tempfile::tempdir_in(scratch()).expect("an output directory");
    let s = robocal::run::run(
        loaded,
        plan,
        &robocal::run::Options {
            archive: Some(archive.to_path_buf()),
            out: Some(out.path().to_path_buf()),
            force: true,
            ..Default::default()
        },
    )
    .expect("the run");
    assert_eq!(s.failed, 0, "every session calibrates");
    s
}

/// Every image of a session: the board's, the stripe's and the scan's.
fn all_image_paths(source: &Source) -> Vec<ImagePaths> {
    [
        Some(source.board_images.clone()),
        source.stripe_images.clone(),
        source.scan_images.clone(),
    ]
    .into_iter()
    .flatten()
    .collect()
}

fn session(c: &mut Criterion) {
    let dir = paper_session();
    let session = Session::read(dir).expect("reading the session");
    let all_paths = all_image_paths(&Source::of(&session));
    let archive = dir
        .parent()
        .and_then(Path::parent)
        .expect("the session's archive root");
    let mut g = c.benchmark_group("session");
    g.sampling_mode(SamplingMode::Flat);
    g.sample_size(10);
    g.bench_function("decode_floor", |b| {
        b.iter(|| {
            for paths in &all_paths {
                std::hint::black_box(decode_all(&session, paths));
            }
        })
    });
    g.bench_function("calibrate", |b| b.iter(|| calibrate_session(dir)));
    g.bench_function("pipeline", |b| b.iter(|| run_archive(archive)));
    g.finish();
}

/// 8 nights of `paper` (seeds 1–8), one a day.
fn archive_8() -> &'static PathBuf {
    static A: OnceLock<PathBuf> = OnceLock::new();
    A.get_or_init(|| {
        let root = scratch().join("archive-8");
        let cell = paper();
        for k in 0..8u64 {
            let mut o = Options::new(k + 1);
            o.recorded_at = Timestamp::from_unix(1_796_090_400 + 86_400 * k as i64);
            write_session(&cell, &o, &root).expect("simulating a night");
        }
        root
    })
}

fn archive(c: &mut Criterion) {
    let mut g = c.benchmark_group("archive");
    g.sampling_mode(SamplingMode::Flat);
    g.sample_size(10);
    // Simulated where the benchmark runs: criterion calls the closure only for benchmarks
    // the command line selects, and a run of `session/…` alone does not wait for 8 nights.
    g.bench_function("run_8", |b| {
        let root = archive_8();
        b.iter(|| run_archive(root))
    });
    g.finish();
}

/// `paper` at `scale` times the pixels per side (focal length, principal point, blur scaled
/// with it: the same optics on a finer sensor).
fn scaled_cell(scale: f64) -> Cell {
    paper().scaled(scale)
}

/// The sessions are simulated inside each benchmark's closure, which criterion calls only for
/// the benchmarks the command line selects (and [`simulate`] writes each once).
fn growth(c: &mut Criterion) {
    let mut g = c.benchmark_group("growth");
    g.sampling_mode(SamplingMode::Flat);
    g.sample_size(10);
    for frames in [15usize, 30, 60, 120] {
        let mut o = Options::new(1);
        o.scan_frames = frames;
        g.bench_function(BenchmarkId::new("scan_frames", frames), |b| {
            let dir = simulate(&format!("frames-{frames}"), &paper(), &o);
            b.iter(|| calibrate_session(&dir))
        });
    }
    for poses in [6usize, 12, 24] {
        let mut o = Options::new(1);
        o.poses = poses;
        g.bench_function(BenchmarkId::new("poses", poses), |b| {
            let dir = simulate(&format!("poses-{poses}"), &paper(), &o);
            b.iter(|| calibrate_session(&dir))
        });
    }
    for scale in [0.5f64, 1.0, 1.5, 2.0] {
        let cell = scaled_cell(scale);
        let pixels = u64::from(cell.width) * u64::from(cell.height);
        g.bench_function(BenchmarkId::new("pixels", pixels), |b| {
            let dir = simulate(&format!("pixels-{pixels}"), &cell, &Options::new(1));
            b.iter(|| calibrate_session(&dir))
        });
    }
    g.finish();
}

/// A PNG file's zlib stream (its IDAT chunks joined) and the size it inflates to (one filter
/// byte a row, then the row's bytes: 8-bit grey, not interlaced, as the simulator writes).
fn idat_stream(path: &Path) -> (Vec<u8>, usize) {
    let png = std::fs::read(path).expect("reading a PNG");
    let be32 =
        |at: usize| u32::from_be_bytes(png[at..at + 4].try_into().expect("4 bytes")) as usize;
    let (mut at, mut stream, mut raw_len) = (8, Vec::new(), 0);
    while at + 8 <= png.len() {
        let (len, kind) = (be32(at), &png[at + 4..at + 8]);
        if kind == b"IHDR" {
            assert_eq!(&png[at + 16..at + 18], &[8, 0], "8-bit grey");
            raw_len = (be32(at + 8) + 1) * be32(at + 12);
        }
        if kind == b"IDAT" {
            stream.extend_from_slice(&png[at + 8..at + 8 + len]);
        }
        at += 12 + len;
    }
    (stream, raw_len)
}

fn inflate(c: &mut Criterion) {
    let session = Session::read(paper_session()).expect("reading the session");
    let streams: Vec<(Vec<u8>, usize)> = all_image_paths(&Source::of(&session))
        .into_iter()
        .flat_map(|paths| paths.items)
        .map(|(_, path)| idat_stream(&path))
        .collect();
    let mut out = vec![0u8; streams.iter().map(|s| s.1).max().expect("images")];
    let mut g = c.benchmark_group("inflate");
    g.sampling_mode(SamplingMode::Flat);
    g.sample_size(10);
    g.bench_function("fdeflate", |b| {
        b.iter(|| {
            for (stream, len) in &streams {
                let mut d = fdeflate::Decompressor::new();
                d.ignore_adler32();
                let (_, n) = d.read(stream, &mut out[..*len], 0, true).expect("fdeflate");
                assert_eq!(n, *len);
            }
        })
    });
    g.bench_function("zlib_rs", |b| {
        // The raw deflate stream (its 2-byte header and Adler-32 left out): no checksum.
        let raw = zlib_rs::InflateConfig { window_bits: -15 };
        b.iter(|| {
            for (stream, len) in &streams {
                let body = &stream[2..stream.len() - 4];
                let (n, rc) = zlib_rs::decompress_slice(&mut out[..*len], body, raw);
                assert_eq!((n.len(), rc), (*len, zlib_rs::ReturnCode::Ok));
            }
        })
    });
    g.bench_function("miniz_oxide", |b| {
        b.iter(|| {
            for (stream, len) in &streams {
                let n = miniz_oxide::inflate::decompress_slice_iter_to_slice(
                    &mut out[..*len],
                    std::iter::once(stream.as_slice()),
                    true,
                    true,
                )
                .expect("miniz_oxide");
                assert_eq!(n, *len);
            }
        })
    });
    g.finish();
}

criterion_group!(benches, stages, session, archive, growth, inflate);

/// `criterion_main!`, with the allocator set up first as the `robocal` binary sets it.
fn main() {
    robocal::memory::keep_freed_memory();
    benches();
    Criterion::default().configure_from_args().final_summary();
}
