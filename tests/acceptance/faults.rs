//! Fault injection: broken sessions among good ones, through `robocal run configs/nightly.yaml`.
//! Every case is a session of its own in one shared archive, run once. A session broken as a
//! whole gives exactly one `failures` row with the file to blame and a clear reason; a session
//! with one broken pose calibrates from the others, `ok`, with one `failures` row for that
//! pose; with half its poses broken it fails naming each. The good sessions' results stay
//! whole. docs/reliability.md lists the cases and outcomes.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::OnceLock;

use robocal::run::{Options, Outcome};
use robocal_acceptance::{copy_dir, tree};

use crate::drift::strings;
use crate::pipeline::{archive, frame, nightly_without_drift, summary};
use crate::run_in_process;

/// A copy of the first good session of the shared archive, as `name`, changed by `edit`.
fn broken(root: &Path, name: &str, edit: impl FnOnce(&Path)) -> PathBuf {
    let src = std::fs::read_dir(archive().join("2026-10-01"))
        .expect("night dir")
        .flatten()
        .next()
        .expect("a session")
        .path();
    let dir = root.join(name);
    copy_dir(&src, &dir);
    let yaml = dir.join("session.yaml");
    let text = std::fs::read_to_string(&yaml).expect("session.yaml");
    let old_id = text
        .lines()
        .find_map(|l| l.strip_prefix("session_id: "))
        .expect("session_id")
        .trim()
        .to_string();
    std::fs::write(&yaml, text.replace(&old_id, name)).expect("rename the session");
    edit(&dir);
    dir
}

fn images(dir: &Path, sub: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir.join(sub))
        .unwrap_or_else(|e| panic!("{sub}/: {e}"))
        .flatten()
        .map(|e| e.path())
        .collect();
    v.sort();
    v
}

fn first_image(dir: &Path) -> PathBuf {
    images(dir, "board").remove(0)
}

fn edit_text(dir: &Path, file: &str, f: impl Fn(&str) -> String) {
    let p = dir.join(file);
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{file}: {e}"));
    std::fs::write(&p, f(&text)).expect("write");
}

/// poses.csv with cell `col` of data row `row` (0-based, header excluded) replaced.
fn set_cell(dir: &Path, row: usize, col: usize, value: &str) {
    edit_text(dir, "poses.csv", |t| {
        let mut lines: Vec<String> = t.lines().map(String::from).collect();
        let mut cells: Vec<String> = lines[row + 1].split(',').map(String::from).collect();
        cells[col] = value.into();
        lines[row + 1] = cells.join(",");
        lines.join("\n") + "\n"
    });
}

/// Gives each pose the image of `sub` that the next pose had (the last gets the first's).
fn rotate(dir: &Path, sub: &str) {
    let imgs = images(dir, sub);
    let tmp = dir.join("rotated.png");
    std::fs::copy(&imgs[0], &tmp).expect("copy");
    for k in 0..imgs.len() - 1 {
        std::fs::copy(&imgs[k + 1], &imgs[k]).expect("copy");
    }
    std::fs::rename(&tmp, imgs.last().expect("an image")).expect("move");
}

/// A flat grey image of the session's size in place of `path`.
fn blank(path: &Path) {
    let img = image::open(path).expect("decode").to_luma8();
    let flat = image::GrayImage::from_pixel(img.width(), img.height(), image::Luma([128]));
    flat.save(path).expect("write blank");
}

/// What a case must give: the session's one failure, or the poses it calibrated without.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expect {
    Fails,
    Drops(&'static [i64]),
}
use Expect::{Drops, Fails};

/// (session, the file its failure names, words of the reason, what it gives, how to break it).
type Case = (&'static str, &'static str, &'static str, Expect, fn(&Path));

/// Poses 0–2 get each other's stripe images (0 ← 1 ← 2 ← 0).
fn rotate_first_three(dir: &Path, sub: &str) {
    let imgs = images(dir, sub);
    let tmp = dir.join("rotated.png");
    std::fs::copy(&imgs[0], &tmp).expect("copy");
    std::fs::copy(&imgs[1], &imgs[0]).expect("copy");
    std::fs::copy(&imgs[2], &imgs[1]).expect("copy");
    std::fs::rename(&tmp, &imgs[2]).expect("move");
}

const CASES: &[Case] = &[
    ("truncated-png", "board/", "board", Drops(&[0]), |d| {
        let img = first_image(d);
        let bytes = std::fs::read(&img).expect("read");
        std::fs::write(&img, &bytes[..bytes.len() / 3]).expect("truncate");
    }),
    ("corrupt-png", "board/", "board", Drops(&[0]), |d| {
        // The signature and header stay; the compressed data is overwritten.
        let img = first_image(d);
        let mut bytes = std::fs::read(&img).expect("read");
        let n = bytes.len();
        for b in &mut bytes[n / 2..n / 2 + 64] {
            *b ^= 0x5a;
        }
        std::fs::write(&img, &bytes).expect("corrupt");
    }),
    ("zero-byte", "board/", "board", Drops(&[0]), |d| {
        std::fs::write(first_image(d), b"").expect("empty");
    }),
    ("wrong-size", "board/", "768 × 576", Drops(&[0]), |d| {
        image::GrayImage::from_pixel(100, 80, image::Luma([128]))
            .save(first_image(d))
            .expect("write");
    }),
    (
        "wrong-bit-depth",
        "board/",
        "pixel type",
        Drops(&[0]),
        |d| {
            // A 32-bit float TIFF: not 8- or 16-bit.
            let img = image::Rgb32FImage::from_pixel(768, 576, image::Rgb([0.5, 0.5, 0.5]));
            let path = d.join("board/pose_000.tiff");
            image::DynamicImage::ImageRgb32F(img)
                .save(&path)
                .expect("write tiff");
            let name = first_image(d)
                .file_name()
                .and_then(|n| n.to_str())
                .expect("name")
                .to_string();
            edit_text(d, "poses.csv", |t| {
                t.replacen(&format!("board/{name}"), "board/pose_000.tiff", 1)
            });
        },
    ),
    ("missing-image", "poses.csv", "does not exist", Fails, |d| {
        std::fs::remove_file(first_image(d)).expect("remove");
    }),
    ("symlink-out", "poses.csv", "symbolic link", Fails, |d| {
        let img = first_image(d);
        let outside = d.parent().expect("parent").join("outside.png");
        std::fs::copy(&img, &outside).expect("copy");
        std::fs::remove_file(&img).expect("remove");
        std::os::unix::fs::symlink(&outside, &img).expect("symlink");
    }),
    ("dotdot-path", "poses.csv", "..", Fails, |d| {
        edit_text(d, "poses.csv", |t| t.replacen("board/", "../board/", 1));
    }),
    ("nan-in-csv", "poses.csv", "NaN", Fails, |d| {
        set_cell(d, 0, 1, "NaN")
    }),
    ("inf-in-csv", "poses.csv", "inf", Fails, |d| {
        set_cell(d, 1, 2, "inf")
    }),
    ("empty-field", "poses.csv", "empty", Fails, |d| {
        set_cell(d, 2, 3, "")
    }),
    (
        "comma-decimal",
        "poses.csv",
        "fields on this line",
        Fails,
        |d| set_cell(d, 0, 4, "12,5"),
    ),
    ("duplicate-index", "poses.csv", "without gaps", Fails, |d| {
        set_cell(d, 1, 0, "0")
    }),
    ("missing-index", "poses.csv", "without gaps", Fails, |d| {
        edit_text(d, "poses.csv", |t| {
            let mut lines: Vec<&str> = t.lines().collect();
            lines.remove(2);
            lines.join("\n") + "\n"
        });
    }),
    ("out-of-order", "poses.csv", "without gaps", Fails, |d| {
        edit_text(d, "poses.csv", |t| {
            let mut lines: Vec<&str> = t.lines().collect();
            lines.swap(1, 2);
            lines.join("\n") + "\n"
        });
    }),
    (
        "unknown-key",
        "session.yaml",
        "unknown key `colour`",
        Fails,
        |d| {
            edit_text(d, "session.yaml", |t| format!("{t}colour: blue\n"));
        },
    ),
    (
        "wrong-format",
        "session.yaml",
        "robocal-session/1",
        Fails,
        |d| {
            edit_text(d, "session.yaml", |t| {
                t.replacen("robocal-session/1", "robocal-session/3", 1)
            });
        },
    ),
    ("two-poses", "", "3", Fails, |d| {
        edit_text(d, "poses.csv", |t| {
            t.lines().take(3).collect::<Vec<_>>().join("\n") + "\n"
        });
    }),
    ("board-not-visible", "", "board", Fails, |d| {
        for img in images(d, "board") {
            blank(&img);
        }
    }),
    ("laser-off", "", "stripe", Fails, |d| {
        // The stripe images show the board without the laser.
        for (b, s) in images(d, "board").iter().zip(images(d, "stripe")) {
            std::fs::copy(b, s).expect("copy");
        }
    }),
    ("degenerate-motion", "", "do not determine", Fails, |d| {
        // The robot never turns: every pose is pose 0, images and joints alike.
        let (board, stripe) = (images(d, "board"), images(d, "stripe"));
        for (b, s) in board.iter().zip(&stripe).skip(1) {
            std::fs::copy(&board[0], b).expect("copy");
            std::fs::copy(&stripe[0], s).expect("copy");
        }
        edit_text(d, "poses.csv", |t| {
            let lines: Vec<&str> = t.lines().collect();
            let joints: Vec<&str> = lines[1].split(',').skip(1).take(6).collect();
            let mut out = vec![lines[0].to_string()];
            for l in &lines[1..] {
                let cells: Vec<&str> = l.split(',').collect();
                let mut row = vec![cells[0]];
                row.extend(&joints);
                row.extend(&cells[7..]);
                out.push(row.join(","));
            }
            out.join("\n") + "\n"
        });
    }),
    (
        "swapped-stripes",
        "",
        "another pose's stripe image",
        Fails,
        |d| {
            // Each pose's stripe image is the next pose's: no stripe lies on its pose's board.
            rotate(d, "stripe");
        },
    ),
    ("swapped-boards", "", "mismatched", Fails, |d| {
        // Each pose's board and stripe images are the next pose's: the robot's poses and the
        // images disagree by far more than any robot's inaccuracy.
        rotate(d, "board");
        rotate(d, "stripe");
    }),
    ("one-stripe-swapped", "", "stripe", Drops(&[3]), |d| {
        // Pose 3's stripe image is pose 1's: its stripe is not on pose 3's board.
        let s = images(d, "stripe");
        std::fs::copy(&s[1], &s[3]).expect("copy");
    }),
    ("one-board-swapped", "", "disagrees", Drops(&[2]), |d| {
        // Pose 2's board image is pose 4's: the robot's pose 2 and the image disagree.
        let b = images(d, "board");
        std::fs::copy(&b[4], &b[2]).expect("copy");
    }),
    ("half-stripes-swapped", "", "too few to", Fails, |d| {
        rotate_first_three(d, "stripe");
    }),
    (
        "half-boards-truncated",
        "",
        "identified in 2 of 5",
        Fails,
        |d| {
            for img in images(d, "board").iter().take(3) {
                let bytes = std::fs::read(img).expect("read");
                std::fs::write(img, &bytes[..bytes.len() / 3]).expect("truncate");
            }
        },
    ),
    ("sphere-out-of-view", "", "scan", Fails, |d| {
        for img in images(d, "scan") {
            blank(&img);
        }
    }),
];

type Row = (String, String, String, String, Option<i64>);

/// A nullable integer column.
fn ints(df: &polars::prelude::DataFrame, name: &str) -> Vec<Option<i64>> {
    df.column(name)
        .and_then(|c| c.i64().map(|v| v.iter().collect()))
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

struct Fixture {
    archive: PathBuf,
    out: PathBuf,
    code: ExitCode,
    /// (session_id, stage, file, error, pose) of each failures row.
    failures: Vec<Row>,
    /// session_id → status of its calibrations row.
    calibrations: Vec<(String, String)>,
    untouched: bool,
    _dir: tempfile::TempDir,
}

/// The good nights that sit beside the broken sessions.
const GOOD: [&str; 2] = ["2026-10-02", "2026-10-03"];

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tmp");
        let arch = dir.path().join("archive");
        for night in GOOD {
            copy_dir(&archive().join(night), &arch.join(night));
        }
        let bad = arch.join("broken");
        for (name, _, _, _, edit) in CASES {
            broken(&bad, name, *edit);
        }
        let before = tree(&arch);
        let out = dir.path().join("out");
        let config = nightly_without_drift(dir.path());
        let code = run_in_process(&config, &arch, &out, &[]);
        let untouched = tree(&arch) == before;
        let f = frame(&out, "failures");
        let ids = strings(&f, "session_id");
        let failures = ids
            .into_iter()
            .zip(strings(&f, "stage"))
            .zip(strings(&f, "file"))
            .zip(strings(&f, "error"))
            .zip(ints(&f, "pose"))
            .map(|((((a, b), c), d), e)| (a, b, c, d, e))
            .collect();
        let c = frame(&out, "calibrations");
        let calibrations = strings(&c, "session_id")
            .into_iter()
            .zip(strings(&c, "status"))
            .collect();
        Fixture {
            archive: arch,
            out,
            code,
            failures,
            calibrations,
            untouched,
            _dir: dir,
        }
    })
}

/// The case's failures rows: the session's one, or one per pose it calibrated without (then
/// the session is `ok`), each with the file and the words it must name.
fn check(name: &str) {
    let f = fixture();
    let (_, file, words, expect, _) = CASES
        .iter()
        .find(|c| c.0 == name)
        .unwrap_or_else(|| panic!("no case {name}"));
    let rows: Vec<&Row> = f.failures.iter().filter(|r| r.0 == name).collect();
    let poses: Vec<Option<i64>> = rows.iter().map(|r| r.4).collect();
    match expect {
        Fails => assert_eq!(poses, vec![None], "{name}: one failures row, got {rows:?}"),
        Drops(ps) => {
            let want: Vec<Option<i64>> = ps.iter().map(|p| Some(*p)).collect();
            assert_eq!(poses, want, "{name}: a row per pose left out, got {rows:?}");
            assert!(
                f.calibrations.contains(&(name.to_string(), "ok".into())),
                "{name}: calibrated from the other poses: {:?}",
                f.calibrations
            );
        }
    }
    for (_, stage, blamed, error, _) in rows {
        assert!(
            blamed.contains(file) && (file.is_empty() || blamed.contains(name)),
            "{name}: the file `{blamed}` (stage {stage}), expected `{file}`: {error}"
        );
        assert!(
            error.contains(words),
            "{name}: the reason `{error}` (stage {stage}) lacks `{words}`"
        );
    }
}

/// Half the poses broken: the session fails, and its reason names every broken pose.
#[test]
fn half_the_poses_broken_fails_naming_each() {
    let f = fixture();
    for name in ["half-stripes-swapped", "half-boards-truncated"] {
        let rows: Vec<&Row> = f.failures.iter().filter(|r| r.0 == name).collect();
        let error = &rows.first().unwrap_or_else(|| panic!("{name}: no row")).3;
        for pose in 0..3 {
            assert!(
                error.contains(&format!("pose {pose} (")),
                "{name}: pose {pose} not named: {error}"
            );
        }
    }
}

macro_rules! cases {
    ($($test:ident => $name:literal),* $(,)?) => {
        $(
            #[test]
            fn $test() {
                check($name);
            }
        )*

        #[test]
        fn every_case_has_its_test() {
            let tested = [$($name),*];
            for (name, ..) in CASES {
                assert!(tested.contains(name), "{name} has no test");
            }
        }
    };
}

cases! {
    truncated_image => "truncated-png",
    corrupt_image => "corrupt-png",
    zero_byte_image => "zero-byte",
    image_of_the_wrong_size => "wrong-size",
    image_of_the_wrong_bit_depth => "wrong-bit-depth",
    missing_image => "missing-image",
    symbolic_link_leaving_the_session => "symlink-out",
    dotdot_path => "dotdot-path",
    nan_in_poses_csv => "nan-in-csv",
    inf_in_poses_csv => "inf-in-csv",
    empty_csv_field => "empty-field",
    comma_decimal => "comma-decimal",
    duplicated_pose_index => "duplicate-index",
    missing_pose_index => "missing-index",
    out_of_order_pose_index => "out-of-order",
    unknown_yaml_key => "unknown-key",
    wrong_format_string => "wrong-format",
    too_few_poses => "two-poses",
    board_not_visible => "board-not-visible",
    laser_off => "laser-off",
    degenerate_motion => "degenerate-motion",
    mismatched_stripe_images => "swapped-stripes",
    mismatched_board_images => "swapped-boards",
    one_stripe_image_of_another_pose => "one-stripe-swapped",
    one_board_image_of_another_pose => "one-board-swapped",
    half_the_stripe_images_swapped => "half-stripes-swapped",
    half_the_board_images_truncated => "half-boards-truncated",
    sphere_out_of_view => "sphere-out-of-view",
}

#[test]
fn the_good_sessions_are_whole_and_the_archive_untouched() {
    let f = fixture();
    // The rows, for docs/reliability.md (`--nocapture` shows them).
    for (id, stage, file, error, pose) in &f.failures {
        eprintln!("FAULT {id} | {stage} | {pose:?} | {file} | {error}");
    }
    assert_eq!(f.code, ExitCode::from(1), "some sessions failed");
    assert!(f.untouched, "the archive was written");
    let ok: Vec<&String> = f
        .calibrations
        .iter()
        .filter(|(id, _)| id.starts_with("cell-9"))
        .map(|(_, s)| s)
        .collect();
    assert_eq!(ok.len(), GOOD.len(), "{:?}", f.calibrations);
    assert!(ok.iter().all(|s| *s == "ok"), "{:?}", f.calibrations);
    // A session whose sphere alone failed keeps its calibration, marked partial.
    assert!(
        f.calibrations
            .contains(&("sphere-out-of-view".into(), "partial".into())),
        "{:?}",
        f.calibrations
    );
    // No failure for a good session; one row per broken session, and one per pose left out.
    assert!(f.failures.iter().all(|r| !r.0.starts_with("cell-9")));
    let failing = CASES.iter().filter(|c| c.3 == Fails).count();
    let rows: usize = CASES
        .iter()
        .map(|c| match c.3 {
            Fails => 1,
            Drops(ps) => ps.len(),
        })
        .sum();
    assert_eq!(f.failures.len(), rows, "{:?}", f.failures);
    // Failures are retried on a rerun (same rows); the good sessions, and those that
    // calibrated without a pose, are skipped.
    let s = summary(&f.archive, &f.out, Options::default());
    assert_eq!(
        (s.skipped, s.failed),
        (GOOD.len() + CASES.len() - failing, failing)
    );
    assert_eq!(
        s.sessions
            .iter()
            .filter(|(_, o)| matches!(o, Outcome::Failed(1)))
            .count(),
        failing
    );
    assert_eq!(frame(&f.out, "failures").height(), rows);
}
