//! The session reader against docs/session-format.md: a valid session of each kind, then a table of
//! malformed cases, each with the exact message(s) the reader must give.

use std::fs;
use std::path::{Path, PathBuf};

use robocal_core::Error;
use robocal_core::session::layout::FlangeLayout;
use robocal_core::session::truth::Truth;
use robocal_core::session::{RobotColumns, RobotPose, Session};

const SESSION_YAML: &str = "\
format: robocal-session/1
session_id: cell2-2026-12-01T0200
recorded_at: 2026-12-01T02:00:00Z
station: cell-2
sensor: ls-07
camera:
  width: 768
  height: 576
robot:
  model: MOTOMAN-HP3
  dh:
    - {theta0_deg: 0,    alpha_deg: -90, a_mm: 100, d_mm: 0}
    - {theta0_deg: 90,   alpha_deg: 180, a_mm: 370, d_mm: 0}
    - {theta0_deg: 0,    alpha_deg: -90, a_mm: 85,  d_mm: 0}
    - {theta0_deg: 0,    alpha_deg: 90,  a_mm: 0,   d_mm: -380}
    - {theta0_deg: -180, alpha_deg: 90,  a_mm: 0,   d_mm: 0}
    - {theta0_deg: -180, alpha_deg: 180, a_mm: 0,   d_mm: -90}
target:
  rows: 7
  cols: 9
  pitch_mm: 5.0
  diameter_mm: 2.5
  markers:
    cells: [[0, 0], [0, 1], [1, 0]]
    diameter_mm: 3.5
  polarity: dark_on_light
reference:
  kind: sphere
  diameter_mm: 44.8614
  uncertainty_mm: 0.001
  source: CMM
";

const POSES_CSV: &str = "\
pose,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg,board_image,stripe_image
0,12.5,-3.25,10,0,-60,5,board/pose_000.png,stripe/pose_000.png
1,10.5,-4.25,11,1,-61,6,board/pose_001.png,stripe/pose_001.png
2,8.5,-5.25,12,2,-62,7,board/pose_002.png,stripe/pose_002.png
";

const SCAN_CSV: &str = "\
frame,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg,image
0,1,2,3,4,5,6,scan/frame_0000.png
1,1,2,3,4,5,7,scan/frame_0001.png
";

/// A session directory in a temporary folder, from the texts above with `edit` applied.
struct Fixture {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
}

impl Fixture {
    fn new(session_yaml: &str, poses: &str, scan: Option<&str>) -> Self {
        let tmp = tempfile::tempdir().expect("temp dir");
        let dir = tmp.path().join("s");
        for sub in ["board", "stripe", "scan"] {
            fs::create_dir_all(dir.join(sub)).expect("mkdir");
        }
        for i in 0..3 {
            fs::write(dir.join(format!("board/pose_{i:03}.png")), b"png").expect("write");
            fs::write(dir.join(format!("stripe/pose_{i:03}.png")), b"png").expect("write");
        }
        for i in 0..2 {
            fs::write(dir.join(format!("scan/frame_{i:04}.png")), b"png").expect("write");
        }
        fs::write(dir.join("session.yaml"), session_yaml).expect("write");
        fs::write(dir.join("poses.csv"), poses).expect("write");
        if let Some(s) = scan {
            fs::write(dir.join("scan.csv"), s).expect("write");
        }
        Fixture { _tmp: tmp, dir }
    }

    fn valid() -> Self {
        Self::new(SESSION_YAML, POSES_CSV, Some(SCAN_CSV))
    }

    /// The messages the reader gives, with the session directory replaced by `S`.
    fn errors(&self) -> Vec<String> {
        match Session::read(&self.dir) {
            Ok(_) => vec![],
            Err(Error::Invalid(d)) => {
                let prefix = format!("{}/", self.dir.display());
                d.lines()
                    .into_iter()
                    .map(|l| l.replace(&prefix, "S/"))
                    .collect()
            }
            Err(e) => vec![format!("other error: {e}")],
        }
    }
}

#[test]
fn reads_a_joint_session_with_scan() {
    let f = Fixture::valid();
    let s = Session::read(&f.dir).expect("the spec's example session is valid");
    assert_eq!(s.meta.session_id, "cell2-2026-12-01T0200");
    assert_eq!(s.meta.recorded_at.utc_date(), "2026-12-01");
    assert_eq!((s.meta.width, s.meta.height), (768, 576));
    assert_eq!(s.robot_columns, RobotColumns::Joints);
    assert_eq!(s.poses.len(), 3);
    assert_eq!(
        s.poses[0].robot,
        Some(RobotPose::Joints([12.5, -3.25, 10.0, 0.0, -60.0, 5.0]))
    );
    assert_eq!(s.poses[2].board_image, f.dir.join("board/pose_002.png"));
    assert_eq!(
        s.poses[2].stripe_image,
        Some(f.dir.join("stripe/pose_002.png"))
    );
    assert_eq!(s.scan.as_ref().map(Vec::len), Some(2));
    let t = &s.meta.target;
    assert_eq!(t.circle_diameter_mm(0, 1), 3.5);
    assert_eq!(t.circle_diameter_mm(1, 1), 2.5);
    let dh = s
        .meta
        .robot
        .as_ref()
        .and_then(|r| r.dh.as_ref())
        .expect("dh");
    assert_eq!(dh.rows[3].d_mm, -380.0);
    assert_eq!(
        s.meta.reference.as_ref().map(|r| r.diameter_mm),
        Some(44.8614)
    );
}

#[test]
fn reads_flange_and_bench_sessions() {
    let flange_yaml = SESSION_YAML.replace(
        &SESSION_YAML[SESSION_YAML.find("  dh:").expect("dh")
            ..SESSION_YAML.find("target:").expect("target")],
        "",
    );
    let poses = "pose,x_mm,y_mm,z_mm,qw,qx,qy,qz,board_image\n\
                 0,400,0,-200,0,1,0,0,board/pose_000.png\n\
                 1,410,0,-200,0,0.7071067811865476,0.7071067811865476,0,board/pose_001.png\n\
                 2,420,0,-200,0.5,0.5,0.5,0.5,board/pose_002.png\n";
    let f = Fixture::new(&flange_yaml, poses, None);
    let s = Session::read(&f.dir).expect("flange session is valid");
    assert_eq!(
        s.robot_columns,
        RobotColumns::Flange(FlangeLayout::QUATERNION_MM)
    );
    let Some(RobotPose::Flange(t)) = s.poses[1].robot else {
        panic!("flange pose")
    };
    assert!((t.translation.vector.x - 410.0).abs() < 1e-12);
    assert!(s.poses[0].stripe_image.is_none());

    let bench_yaml = SESSION_YAML[..SESSION_YAML.find("robot:").expect("robot")].to_string()
        + &SESSION_YAML[SESSION_YAML.find("target:").expect("target")
            ..SESSION_YAML.find("reference:").expect("ref")];
    let poses = "pose,board_image,stripe_image\n0,board/pose_000.png,stripe/pose_000.png\n\
                 1,board/pose_001.png,stripe/pose_001.png\n2,board/pose_002.png,stripe/pose_002.png\n";
    let f = Fixture::new(&bench_yaml, poses, None);
    let s = Session::read(&f.dir).expect("bench session is valid");
    assert_eq!(s.robot_columns, RobotColumns::None);
    assert!(s.meta.robot.is_none() && s.meta.reference.is_none());
}

/// One malformed case: what is changed, and every message the reader must give.
struct Case {
    name: &'static str,
    yaml: Option<(&'static str, &'static str)>,
    poses: Option<(&'static str, &'static str)>,
    scan: Option<(&'static str, &'static str)>,
    expect: &'static [&'static str],
}

const CASES: &[Case] = &[
    Case {
        name: "wrong format string",
        yaml: Some(("format: robocal-session/1", "format: robocal-session/3")),
        poses: None,
        scan: None,
        expect: &[
            "S/session.yaml:1:9: `format` must be `robocal-session/1` or `robocal-session/2`, found `robocal-session/3`",
        ],
    },
    Case {
        name: "unknown keys, all reported",
        yaml: Some(("  width: 768\n", "  widht: 768\n  bits: 8\n")),
        poses: None,
        scan: None,
        expect: &[
            "S/session.yaml:7:3: unknown key `camera.widht`; expected one of: width, height",
            "S/session.yaml:8:3: unknown key `camera.bits`; expected one of: width, height",
            "S/session.yaml:7:3: missing required key `camera.width`",
        ],
    },
    Case {
        name: "missing required key",
        yaml: Some(("station: cell-2\n", "")),
        poses: None,
        scan: None,
        expect: &["S/session.yaml:1:1: missing required key `station`"],
    },
    Case {
        name: "bad session id and timestamp",
        yaml: Some((
            "session_id: cell2-2026-12-01T0200\nrecorded_at: 2026-12-01T02:00:00Z",
            "session_id: cell 2\nrecorded_at: 2026-12-01 02:00",
        )),
        poses: None,
        scan: None,
        expect: &[
            "S/session.yaml:2:13: `session_id` must match [A-Za-z0-9._-]+, found `cell 2`",
            "S/session.yaml:3:14: `recorded_at`: `2026-12-01 02:00` is not an RFC 3339 timestamp with offset (e.g. 2026-12-01T02:00:00Z)",
        ],
    },
    Case {
        name: "NaN, comma decimal and quoted number in YAML",
        yaml: Some((
            "  pitch_mm: 5.0\n  diameter_mm: 2.5\n",
            "  pitch_mm: .nan\n  diameter_mm: \"2.5\"\n",
        )),
        poses: None,
        scan: None,
        expect: &[
            "S/session.yaml:21:13: `target.pitch_mm`: `.nan` is not a finite number (NaN and infinity are invalid)",
            "S/session.yaml:22:16: `target.diameter_mm` must be a number, found the quoted string \"2.5\"",
        ],
    },
    Case {
        name: "dh with five rows",
        yaml: Some((
            "    - {theta0_deg: -180, alpha_deg: 180, a_mm: 0,   d_mm: -90}\n",
            "",
        )),
        poses: None,
        scan: None,
        expect: &["S/session.yaml:12:5: `robot.dh` must have exactly 6 rows, found 5"],
    },
    Case {
        name: "symmetric markers",
        yaml: Some(("cells: [[0, 0], [0, 1], [1, 0]]", "cells: [[0, 0], [6, 8]]")),
        poses: None,
        scan: None,
        expect: &[
            "S/session.yaml:24:12: the marker cells are symmetric under a 180° rotation of the grid, so they cannot fix its orientation",
        ],
    },
    Case {
        name: "marker outside the grid",
        yaml: Some(("cells: [[0, 0], [0, 1], [1, 0]]", "cells: [[0, 0], [7, 1]]")),
        poses: None,
        scan: None,
        expect: &["S/session.yaml:24:21: marker cell [7, 1] lies outside the 7 × 9 grid"],
    },
    Case {
        name: "markers no larger than the circles",
        yaml: Some(("    diameter_mm: 3.5\n", "    diameter_mm: 2.5\n")),
        poses: None,
        scan: None,
        expect: &[
            "S/session.yaml:25:18: `target.markers.diameter_mm` (2.5) must be larger than `target.diameter_mm` (2.5)",
        ],
    },
    Case {
        name: "markers missing with a robot",
        yaml: Some((
            "  markers:\n    cells: [[0, 0], [0, 1], [1, 0]]\n    diameter_mm: 3.5\n",
            "",
        )),
        poses: None,
        scan: None,
        expect: &[
            "S/session.yaml:19:3: missing required key `target.markers` (robocal-session/1 requires it when the session has a robot; /2 does not)",
        ],
    },
    Case {
        name: "YAML syntax error",
        yaml: Some(("  height: 576\n", "  height: [576\n")),
        poses: None,
        scan: None,
        expect: &["S/session.yaml:9:6: YAML syntax error: illegal placement of ':' indicator"],
    },
    Case {
        name: "NaN, inf, empty and comma-decimal CSV fields",
        yaml: None,
        poses: Some(("0,12.5,-3.25,10,0,-60,5,", "0,NaN,inf,,1,5,5,")),
        scan: None,
        expect: &[
            "S/poses.csv:2:3: `NaN` is not a finite number (NaN and infinity are invalid)",
            "S/poses.csv:2:7: `inf` is not a finite number (NaN and infinity are invalid)",
            "S/poses.csv:2:11: empty value; a number is required",
        ],
    },
    Case {
        name: "pose indices duplicated and out of order",
        yaml: None,
        poses: Some(("\n1,10.5", "\n0,10.5")),
        scan: None,
        expect: &[
            "S/poses.csv:3:1: `pose` must count 0, 1, 2, … without gaps: expected 1, found 0",
        ],
    },
    Case {
        name: "missing image",
        yaml: None,
        poses: Some(("board/pose_001.png", "board/pose_009.png")),
        scan: None,
        expect: &["S/poses.csv:3:25: `board/pose_009.png` does not exist"],
    },
    Case {
        name: "absolute and .. paths",
        yaml: None,
        poses: Some((
            "board/pose_001.png,stripe/pose_001.png",
            "/etc/passwd,../s/stripe/pose_001.png",
        )),
        scan: None,
        expect: &[
            "S/poses.csv:3:25: `/etc/passwd` is an absolute path; paths are relative to the session directory",
            "S/poses.csv:3:37: `../s/stripe/pose_001.png` has a `..` component; paths must stay inside the session directory",
        ],
    },
    Case {
        name: "only two poses",
        yaml: None,
        poses: Some((
            "2,8.5,-5.25,12,2,-62,7,board/pose_002.png,stripe/pose_002.png\n",
            "",
        )),
        scan: None,
        expect: &["S/poses.csv: a calibration needs at least 3 poses; poses.csv has 2"],
    },
    Case {
        name: "unknown header",
        yaml: None,
        poses: Some(("j6_deg,board_image", "j6,board_image")),
        scan: None,
        expect: &[
            "S/poses.csv:1:41: unexpected header column `j6`: `j6_deg` expected here (the layouts are listed in docs/session-format.md, \"Robot columns\")",
        ],
    },
    Case {
        name: "scan with flange columns in a joint session",
        yaml: None,
        poses: None,
        scan: Some((
            "frame,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg,image\n0,1,2,3,4,5,6,",
            "frame,x_mm,y_mm,z_mm,qw,qx,qy,qz,image\n0,1,2,3,1,0,0,0,",
        )),
        expect: &[
            "S/scan.csv:3:1: 8 fields on this line, the header has 9",
            "S/scan.csv:1:1: the robot columns of scan.csv must be of the same kind as those of poses.csv",
        ],
    },
    Case {
        name: "unknown top-level key (a misspelt robot), with what follows from it",
        yaml: Some(("robot:\n  model: MOTOMAN-HP3\n", "unused:\n  model: x\n")),
        poses: None,
        scan: None,
        expect: &[
            "S/session.yaml:9:1: unknown key `unused`; expected one of: format, session_id, recorded_at, station, sensor, camera, robot, target, reference",
            "S/poses.csv:1:1: session.yaml has no `robot` (a bench session), so poses.csv must not have robot columns",
            "S/scan.csv: a session without `robot` (a bench calibration) has no scan",
        ],
    },
];

#[test]
fn malformed_sessions_give_the_stated_messages() {
    let mut failures = Vec::new();
    for case in CASES {
        let edit = |text: &str, e: Option<(&str, &str)>| -> String {
            match e {
                Some((from, to)) => {
                    assert!(
                        text.contains(from),
                        "case `{}`: fixture lacks {from:?}",
                        case.name
                    );
                    text.replacen(from, to, 1)
                }
                None => text.to_string(),
            }
        };
        let f = Fixture::new(
            &edit(SESSION_YAML, case.yaml),
            &edit(POSES_CSV, case.poses),
            Some(&edit(SCAN_CSV, case.scan)),
        );
        let got = f.errors();
        if got != case.expect {
            failures.push(format!(
                "case `{}`:\n  expected {:#?}\n  got {:#?}",
                case.name, case.expect, got
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn a_symbolic_link_leaving_the_session_is_refused() {
    let f = Fixture::new(SESSION_YAML, POSES_CSV, None);
    let outside = f.dir.parent().expect("parent").join("outside.png");
    fs::write(&outside, b"png").expect("write");
    let link = f.dir.join("board/pose_001.png");
    fs::remove_file(&link).expect("rm");
    std::os::unix::fs::symlink(&outside, &link).expect("symlink");
    assert_eq!(
        f.errors(),
        vec![
            "S/poses.csv:3:25: `board/pose_001.png` leaves the session directory through a symbolic link"
        ]
    );
}

#[test]
fn missing_files_are_named() {
    let f = Fixture::new(SESSION_YAML, POSES_CSV, None);
    fs::remove_file(f.dir.join("poses.csv")).expect("rm");
    fs::write(f.dir.join("session.yaml"), "").expect("write");
    assert_eq!(
        f.errors(),
        vec![
            "S/session.yaml: the file holds no YAML document",
            "S/poses.csv: the file is missing"
        ]
    );
}

fn truth_file(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("truth.yaml");
    fs::write(&p, text).expect("write");
    p
}

const TRUTH_YAML: &str = "\
format: robocal-truth/1
intrinsics: {fu: 1271.65, fv: 1322.52, u0: 346.14, v0: 262.60, k1: -0.12, k2: 0.0, p1: 0.0, p2: 0.0}
hand_eye:   {rotvec_rad: [-0.3087, 0.2362, 3.0369], t_mm: [29.19, 5.37, 62.64]}
robot_world: {rotvec_rad: [3.141593, 0.0, 0.0], t_mm: [400.0, 0.0, -350.0]}
laser_plane: {normal: [0.628974, -0.049198, 0.775868], d_mm: -79.8728}
sphere: {center_base_mm: [520.0, 10.0, -327.57], diameter_mm: 44.8614}
theta0_error_deg: [0, 0, 0, 0, 0, 0]
noise: {pixel_sigma: 1.5, encoder_sigma_deg: 0.0}
";

#[test]
fn reads_the_spec_truth_example() {
    let tmp = tempfile::tempdir().expect("tmp");
    let t = Truth::read(&truth_file(tmp.path(), TRUTH_YAML)).expect("spec example is valid");
    assert_eq!(t.camera.intrinsics.fu, 1271.65);
    assert_eq!(t.camera.distortion.k1, -0.12);
    let n = t.laser_plane.expect("plane").normal;
    // Normalised on reading: the example's normal has norm 1 to 1e-6.
    assert!((n.norm() - 1.0).abs() < 1e-15);
    assert_eq!(t.sphere.expect("sphere").diameter_mm, 44.8614);
    assert_eq!(t.noise.pixel_sigma, 1.5);
}

#[test]
fn truth_errors_are_all_reported() {
    let tmp = tempfile::tempdir().expect("tmp");
    let bad = TRUTH_YAML
        .replace("d_mm: -79.8728", "d_mm: -79.8728, extra: 1")
        .replace("[0.628974, -0.049198, 0.775868]", "[0.6, 0.0, 0.7]");
    let p = truth_file(tmp.path(), &bad);
    let Err(Error::Invalid(d)) = Truth::read(&p) else {
        panic!("must fail")
    };
    let prefix = format!("{}/", tmp.path().display());
    let got: Vec<String> = d
        .lines()
        .into_iter()
        .map(|l| l.replace(&prefix, ""))
        .collect();
    assert_eq!(
        got,
        vec![
            "truth.yaml:5:56: unknown key `laser_plane.extra`; expected one of: normal, d_mm",
            "truth.yaml:5:23: `laser_plane.normal` must be a unit vector, its norm is 0.9219544457292886",
        ]
    );
}

/// The flange-pose session of the format's text in a given layout: three poses, no scan.
fn flange_session(format: u32, header: &str, rows: &[&str]) -> Fixture {
    let yaml = SESSION_YAML.replace(
        "format: robocal-session/1",
        &format!("format: robocal-session/{format}"),
    );
    let start = yaml.find("  dh:").expect("dh");
    let end = yaml.find("target:").expect("target");
    let yaml = format!("{}{}", &yaml[..start], &yaml[end..]);
    let mut poses = format!("pose,{header},board_image,stripe_image\n");
    for (i, r) in rows.iter().enumerate() {
        poses.push_str(&format!(
            "{i},{r},board/pose_{i:03}.png,stripe/pose_{i:03}.png\n"
        ));
    }
    Fixture::new(&yaml, &poses, None)
}

/// One pose written in every layout of robocal-session/2 reads to the same T_B←H: 90° about
/// z, then 30° about the new x (R = Rz(90°)·Rx(30°)), at (500, -250, 1000) mm.
#[test]
fn every_pose_layout_reads_to_the_same_flange_pose() {
    let (s30, c30) = (0.5f64, 3f64.sqrt() / 2.0);
    let half = (15f64.to_radians().cos(), 15f64.to_radians().sin());
    let q =
        nalgebra::UnitQuaternion::from_euler_angles(30f64.to_radians(), 0.0, 90f64.to_radians());
    let rv = q.scaled_axis();
    let (qw, qx, qy, qz) = (q.w, q.i, q.j, q.k);
    assert!((qw - half.0 * 45f64.to_radians().cos()).abs() < 1e-15);
    let layouts: Vec<(String, String)> = vec![
        (
            "x_mm,y_mm,z_mm,qw,qx,qy,qz".into(),
            format!("500,-250,1000,{qw},{qx},{qy},{qz}"),
        ),
        (
            "x_m,y_m,z_m,qw,qx,qy,qz".into(),
            format!("0.5,-0.25,1,{qw},{qx},{qy},{qz}"),
        ),
        (
            "x_mm,y_mm,z_mm,w_deg,p_deg,r_deg".into(),
            "500,-250,1000,30,0,90".into(),
        ),
        (
            "x_mm,y_mm,z_mm,a_deg,b_deg,c_deg".into(),
            "500,-250,1000,90,0,30".into(),
        ),
        (
            "x_m,y_m,z_m,rx_rad,ry_rad,rz_rad".into(),
            format!("0.5,-0.25,1,{},{},{}", rv.x, rv.y, rv.z),
        ),
        (
            "r11,r12,r13,x_mm,r21,r22,r23,y_mm,r31,r32,r33,z_mm".into(),
            format!("0,-{c30},{s30},500,1,0,0,-250,0,{s30},{c30},1000"),
        ),
    ];
    let want =
        nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(500.0, -250.0, 1000.0), q);
    for (header, row) in &layouts {
        let f = flange_session(2, header, &[row, row, row]);
        let s = Session::read(&f.dir).unwrap_or_else(|e| panic!("{header}: {e}"));
        for p in &s.poses {
            let Some(RobotPose::Flange(t)) = p.robot else {
                panic!("{header}: not a flange pose")
            };
            let (dr, dt) = robocal_core::geometry::pose_difference(&t, &want);
            // Round-off of the written decimals (16–17 digits) only.
            assert!(dt < 1e-9 && dr < 1e-12, "{header}: {dt} mm, {dr} rad");
        }
    }
}

/// A /2 layout in a /1 session, a matrix that is no rotation and one with a reflection: each
/// an error at its line and column.
#[test]
fn pose_layout_errors_name_line_and_column() {
    let f = flange_session(1, "x_mm,y_mm,z_mm,w_deg,p_deg,r_deg", &["1,2,3,0,0,0"; 3]);
    assert_eq!(
        f.errors(),
        [
            "S/poses.csv:1:1: the pose layout `x_mm,y_mm,z_mm,w_deg,p_deg,r_deg` is robocal-session/2; session.yaml says `format: robocal-session/1`"
        ]
    );
    let header = "r11,r12,r13,x_mm,r21,r22,r23,y_mm,r31,r32,r33,z_mm";
    let good = "1,0,0,1,0,1,0,2,0,0,1,3";
    let f = flange_session(
        2,
        header,
        &[
            good,
            "1.001,0,0,1,0,1,0,2,0,0,1,3",
            "-1,0,0,1,0,1,0,2,0,0,1,3",
        ],
    );
    assert_eq!(
        f.errors(),
        [
            "S/poses.csv:3:3: the matrix r11..r33 is not a rotation: RᵀR departs from the identity by 2.001e-3 (at most 1e-6)",
            "S/poses.csv:4:3: the matrix r11..r33 is a reflection, not a rotation: its determinant is -1.000000",
        ]
    );
}

/// robocal-session/2 with a robot and no markers reads (the grid's symmetry is resolved later,
/// from the robot); /1 still requires them.
#[test]
fn markers_are_optional_in_version_2() {
    let row = "500,-250,1000,1,0,0,0";
    let f = flange_session(2, "x_mm,y_mm,z_mm,qw,qx,qy,qz", &[row; 3]);
    let yaml = fs::read_to_string(f.dir.join("session.yaml")).expect("yaml");
    let without = yaml.replace(
        "  markers:\n    cells: [[0, 0], [0, 1], [1, 0]]\n    diameter_mm: 3.5\n",
        "",
    );
    assert_ne!(without, yaml);
    fs::write(f.dir.join("session.yaml"), &without).expect("write");
    let s = Session::read(&f.dir).expect("reads");
    assert_eq!(s.meta.format_version, 2);
    assert!(s.meta.target.markers.is_none());
    fs::write(
        f.dir.join("session.yaml"),
        without.replace("robocal-session/2", "robocal-session/1"),
    )
    .expect("write");
    assert_eq!(f.errors().len(), 1, "{:?}", f.errors());
}
