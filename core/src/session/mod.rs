//! Recorded sessions, format `robocal-session/1` (docs/session-format.md).
//!
//! [`Session::read`] checks a session directory against the format to the letter and collects
//! every violation in all its files before failing: each names its file and, for YAML and CSV,
//! the line and column. Unknown keys are errors; paths that are absolute, have a `..` component
//! or leave the session through a symbolic link are refused. The reader never writes.
//!
//! [`truth`] reads the simulator's `truth.yaml` (for tests and scoring only; the pipeline must
//! never read it while calibrating). [`write`](mod@write) writes sessions in the same format.

// Reads files: no indexing that can panic on what they hold.
#![deny(clippy::indexing_slicing)]

mod csv;
pub mod layout;
mod meta;
mod numbers;
mod paths;
mod poses;
mod time;
pub mod truth;
pub mod write;
pub mod yaml;

use std::path::{Path, PathBuf};

pub use meta::{SESSION_FORMAT, SESSION_FORMAT_2, parse_robot, read_robot_file, symmetry_problem};
pub use numbers::parse_decimal;
pub use time::Timestamp;

use crate::geometry::Iso3;
use crate::kinematics::DhChain;
use crate::{Diagnostic, Diagnostics, Error, Result};

/// The contents of session.yaml.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionMeta {
    /// The `format` line's version: 1 or 2 (robocal-session/2 is a superset of /1).
    pub format_version: u32,
    pub session_id: String,
    pub recorded_at: Timestamp,
    pub station: String,
    pub sensor: String,
    /// `camera.width` × `camera.height`, pixels.
    pub width: u32,
    pub height: u32,
    /// Absent for a bench calibration of the sensor alone.
    pub robot: Option<Robot>,
    pub target: Target,
    pub reference: Option<Reference>,
}

/// The robot block: a model name and, for joint-column sessions, the DH table.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    pub model: Option<String>,
    pub dh: Option<DhChain>,
}

/// The circle-marked board. Circle (r, c) is at (c·pitch, r·pitch, 0) in the world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    pub rows: u32,
    pub cols: u32,
    pub pitch_mm: f64,
    pub diameter_mm: f64,
    pub markers: Option<Markers>,
    pub polarity: Polarity,
}

/// The larger circles that fix the board's orientation.
#[derive(Debug, Clone, PartialEq)]
pub struct Markers {
    /// `[row, col]` cells.
    pub cells: Vec<[u32; 2]>,
    pub diameter_mm: f64,
}

/// Dark circles on a light board, or the reverse.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Polarity {
    DarkOnLight,
    LightOnDark,
}

/// The certified reference sphere scanned in scan.csv.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub diameter_mm: f64,
    /// Expanded (k = 2) uncertainty of the certificate.
    pub uncertainty_mm: f64,
    pub source: Option<String>,
}

impl Target {
    /// Diameter (mm) of the circle in cell (row, col).
    pub fn circle_diameter_mm(&self, row: u32, col: u32) -> f64 {
        match &self.markers {
            Some(m) if m.cells.contains(&[row, col]) => m.diameter_mm,
            _ => self.diameter_mm,
        }
    }
}

/// What the robot columns of poses.csv / scan.csv hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotColumns {
    /// `j1_deg … j6_deg`: raw encoder readings.
    Joints,
    /// T_B←H from the controller, in one of the format's layouts.
    Flange(layout::FlangeLayout),
    /// A bench session: no robot.
    None,
}

/// The robot's state at one pose or scan frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RobotPose {
    /// Raw encoder readings, degrees.
    Joints([f64; 6]),
    /// T_B←H as exported by the controller.
    Flange(Iso3),
}

/// One calibration pose: the board image (laser off) and, optionally, the stripe image.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    pub index: usize,
    pub robot: Option<RobotPose>,
    /// Full paths (session directory joined).
    pub board_image: PathBuf,
    pub stripe_image: Option<PathBuf>,
}

/// One scan frame of the reference sphere.
#[derive(Debug, Clone, PartialEq)]
pub struct ScanFrame {
    pub index: usize,
    pub robot: RobotPose,
    pub image: PathBuf,
}

/// A recorded session, checked against the format.
#[derive(Debug, Clone, PartialEq)]
pub struct Session {
    pub dir: PathBuf,
    pub meta: SessionMeta,
    pub robot_columns: RobotColumns,
    pub poses: Vec<Pose>,
    pub scan: Option<Vec<ScanFrame>>,
}

/// A calibration needs at least this many poses.
pub const MIN_POSES: usize = 3;

impl Session {
    /// Reads and checks the session in `dir`; every problem in its files at once on failure.
    pub fn read(dir: &Path) -> Result<Self> {
        let mut diags: Vec<Diagnostic> = Vec::new();
        let canonical = std::fs::canonicalize(dir).map_err(|e| Error::io(dir, e))?;

        let yaml_path = dir.join("session.yaml");
        let meta = match std::fs::read_to_string(&yaml_path) {
            Ok(text) => yaml::parse_file(&yaml_path, &text, &mut diags).and_then(|root| {
                let mut c = yaml::Checker::new(&yaml_path);
                let m = meta::check(&mut c, &root);
                diags.extend(c.diagnostics);
                m
            }),
            Err(e) => {
                diags.push(Diagnostic::file(&yaml_path, read_error(&e)));
                None
            }
        };

        let poses_path = dir.join("poses.csv");
        let poses = match std::fs::read_to_string(&poses_path) {
            Ok(text) => poses::read(
                &poses_path,
                &text,
                poses::Table::Poses,
                dir,
                &canonical,
                &mut diags,
            ),
            Err(e) => {
                diags.push(Diagnostic::file(&poses_path, read_error(&e)));
                None
            }
        };

        let scan_path = dir.join("scan.csv");
        let scan = if scan_path.exists() {
            match std::fs::read_to_string(&scan_path) {
                Ok(text) => poses::read(
                    &scan_path,
                    &text,
                    poses::Table::Scan,
                    dir,
                    &canonical,
                    &mut diags,
                )
                .map(Some),
                Err(e) => {
                    diags.push(Diagnostic::file(&scan_path, read_error(&e)));
                    None
                }
            }
        } else {
            Some(None)
        };

        // Cross-file rules: what the robot block allows in the CSV files.
        if let (Some(meta), Some(p)) = (&meta, &poses) {
            check_robot_columns(
                &poses_path,
                p.header_line,
                meta,
                p.robot,
                &yaml_path,
                &mut diags,
            );
            if p.rows.len() < MIN_POSES && diags.is_empty() {
                diags.push(Diagnostic::file(
                    &poses_path,
                    format!(
                        "a calibration needs at least {MIN_POSES} poses; poses.csv has {}",
                        p.rows.len()
                    ),
                ));
            }
            if let Some(Some(s)) = &scan {
                if meta.robot.is_none() {
                    diags.push(Diagnostic::file(
                        &scan_path,
                        "a session without `robot` (a bench calibration) has no scan",
                    ));
                } else if s.robot != p.robot {
                    diags.push(Diagnostic::at(
                        &scan_path,
                        s.header_line,
                        1,
                        "the robot columns of scan.csv must be of the same kind as those of poses.csv",
                    ));
                }
                if !p.has_stripe {
                    diags.push(Diagnostic::file(
                        &scan_path,
                        "a scan needs the laser plane, so poses.csv must have the `stripe_image` column",
                    ));
                }
                if s.rows.is_empty() {
                    diags.push(Diagnostic::file(&scan_path, "scan.csv has no frames"));
                }
            }
        }

        if !diags.is_empty() {
            return Err(Error::Invalid(Diagnostics(diags)));
        }
        let (Some(meta), Some(p), Some(scan)) = (meta, poses, scan) else {
            // Unreachable in practice: every `None` above pushed a diagnostic.
            return Err(Error::Invalid(Diagnostics(vec![Diagnostic::file(
                dir,
                "the session could not be read",
            )])));
        };
        let poses = p
            .rows
            .into_iter()
            .map(|r| {
                let mut images = r.images.into_iter();
                Pose {
                    index: r.index,
                    robot: r.robot,
                    board_image: images.next().unwrap_or_default(),
                    stripe_image: images.next(),
                }
            })
            .collect();
        let scan = scan.map(|s| {
            s.rows
                .into_iter()
                .filter_map(|r| {
                    Some(ScanFrame {
                        index: r.index,
                        robot: r.robot?,
                        image: r.images.into_iter().next()?,
                    })
                })
                .collect()
        });
        Ok(Session {
            dir: dir.to_path_buf(),
            meta,
            robot_columns: p.robot,
            poses,
            scan,
        })
    }

    /// T_B←H of a pose or frame: from the controller, or by forward kinematics.
    pub fn pose_base_flange(&self, robot: &RobotPose) -> Option<Iso3> {
        match robot {
            RobotPose::Flange(t) => Some(*t),
            RobotPose::Joints(q) => {
                Some(self.meta.robot.as_ref()?.dh.as_ref()?.pose_base_flange(q))
            }
        }
    }
}

fn check_robot_columns(
    poses_path: &Path,
    header_line: u32,
    meta: &SessionMeta,
    cols: RobotColumns,
    yaml_path: &Path,
    diags: &mut Vec<Diagnostic>,
) {
    if let RobotColumns::Flange(layout) = cols
        && layout.since_version() > meta.format_version
    {
        diags.push(Diagnostic::at(
            poses_path,
            header_line,
            1,
            format!(
                "the pose layout `{}` is robocal-session/{}; session.yaml says `format: robocal-session/{}`",
                layout.columns().join(","),
                layout.since_version(),
                meta.format_version
            ),
        ));
    }
    let msg = match (&meta.robot, cols) {
        (None, RobotColumns::Joints | RobotColumns::Flange(_)) => Some(
            "session.yaml has no `robot` (a bench session), so poses.csv must not have robot columns",
        ),
        (Some(_), RobotColumns::None) => Some(
            "session.yaml has `robot`, so poses.csv needs joint (j1_deg…) or flange-pose columns (docs/session-format.md, \"Robot columns\")",
        ),
        (Some(r), RobotColumns::Joints) if r.dh.is_none() => {
            diags.push(Diagnostic::file(
                yaml_path,
                "poses.csv has joint columns, so `robot.dh` is required",
            ));
            None
        }
        _ => None,
    };
    if let Some(m) = msg {
        diags.push(Diagnostic::at(poses_path, header_line, 1, m));
    }
}

fn read_error(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::NotFound => "the file is missing".to_string(),
        std::io::ErrorKind::InvalidData => "the file is not valid UTF-8 text".to_string(),
        _ => format!("cannot read the file: {e}"),
    }
}
