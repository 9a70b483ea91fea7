//! poses.csv (one row per calibration pose) and scan.csv (one row per scan frame).

use std::path::{Path, PathBuf};

use nalgebra::{Translation3, Vector3};

use super::csv::{self, Field, Record};
use super::{RobotColumns, RobotPose, numbers, paths};
use crate::Diagnostic;
use crate::geometry::{Iso3, quat_wxyz};

const JOINT_COLS: [&str; 6] = ["j1_deg", "j2_deg", "j3_deg", "j4_deg", "j5_deg", "j6_deg"];
const FLANGE_COLS: [&str; 7] = ["x_mm", "y_mm", "z_mm", "qw", "qx", "qy", "qz"];

/// Most problems reported per CSV file; a file broken on every line says so once, at the end.
const MAX_DIAGNOSTICS_PER_FILE: usize = 50;

/// Which table is read: they differ in the index column and the image columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    Poses,
    Scan,
}

impl Table {
    fn index_col(self) -> &'static str {
        match self {
            Table::Poses => "pose",
            Table::Scan => "frame",
        }
    }
}

/// One data row: its index, robot pose and image paths (joined to the session directory).
#[derive(Debug, Clone)]
pub struct Row {
    pub index: usize,
    pub robot: Option<RobotPose>,
    pub images: Vec<PathBuf>,
}

/// What was read from one CSV file.
#[derive(Debug, Clone)]
pub struct Parsed {
    pub robot: RobotColumns,
    /// poses.csv only: whether the `stripe_image` column is present.
    pub has_stripe: bool,
    pub rows: Vec<Row>,
    /// Where the header stands, for errors about the table as a whole.
    pub header_line: u32,
}

fn header_layouts(table: Table) -> Vec<(RobotColumns, bool, Vec<&'static str>)> {
    let mut out = Vec::new();
    for robot in [
        RobotColumns::Joints,
        RobotColumns::Flange,
        RobotColumns::None,
    ] {
        let robot_cols: &[&str] = match robot {
            RobotColumns::Joints => &JOINT_COLS,
            RobotColumns::Flange => &FLANGE_COLS,
            RobotColumns::None => &[],
        };
        let mut base = vec![table.index_col()];
        base.extend_from_slice(robot_cols);
        match table {
            Table::Poses => {
                let mut without = base.clone();
                without.push("board_image");
                let mut with = without.clone();
                with.push("stripe_image");
                out.push((robot, true, with));
                out.push((robot, false, without));
            }
            Table::Scan => {
                base.push("image");
                out.push((robot, false, base));
            }
        }
    }
    out
}

/// Reads one CSV table. Problems go to `diags`; `None` when the table cannot be used at all.
pub fn read(
    file: &Path,
    text: &str,
    table: Table,
    session_dir: &Path,
    canonical_dir: &Path,
    diags: &mut Vec<Diagnostic>,
) -> Option<Parsed> {
    let start = diags.len();
    let records = csv::records(text);
    let Some((header, data)) = records.split_first() else {
        diags.push(Diagnostic::file(
            file,
            "the file is empty; a header row is required",
        ));
        return None;
    };
    let names: Vec<&str> = header.fields.iter().map(|f| f.text).collect();
    let layouts = header_layouts(table);
    let Some((robot, has_stripe, _)) = layouts.iter().find(|(_, _, cols)| *cols == names) else {
        let expected: Vec<String> = layouts.iter().map(|(_, _, c)| c.join(",")).collect();
        diags.push(Diagnostic::at(
            file,
            header.line,
            1,
            format!(
                "unexpected header `{}`; expected one of: {}",
                names.join(","),
                expected.join(" | ")
            ),
        ));
        return None;
    };
    let (robot, has_stripe) = (*robot, *has_stripe);
    let ncols = names.len();
    let mut rows = Vec::new();
    for (ordinal, rec) in data.iter().enumerate() {
        if diags.len() - start >= MAX_DIAGNOSTICS_PER_FILE {
            diags.push(Diagnostic::file(
                file,
                "too many errors; the rest of the file was not checked",
            ));
            break;
        }
        if let Some(row) = read_row(
            file,
            rec,
            table,
            robot,
            ncols,
            ordinal,
            session_dir,
            canonical_dir,
            diags,
        ) {
            rows.push(row);
        }
    }
    Some(Parsed {
        robot,
        has_stripe,
        rows,
        header_line: header.line,
    })
}

#[allow(clippy::too_many_arguments)]
fn read_row(
    file: &Path,
    rec: &Record,
    table: Table,
    robot: RobotColumns,
    ncols: usize,
    expected_index: usize,
    session_dir: &Path,
    canonical_dir: &Path,
    diags: &mut Vec<Diagnostic>,
) -> Option<Row> {
    let at = |f: &Field, msg: String| Diagnostic::at(file, f.line, f.column, msg);
    if matches!(rec.fields.as_slice(), [f] if f.text.is_empty()) {
        diags.push(Diagnostic::at(file, rec.line, 1, "empty line"));
        return None;
    }
    if rec.fields.len() != ncols {
        diags.push(Diagnostic::at(
            file,
            rec.line,
            1,
            format!(
                "{} fields on this line, the header has {ncols}",
                rec.fields.len()
            ),
        ));
        return None;
    }
    let before = diags.len();
    let idx_field = rec.fields.first()?;
    let index_name = table.index_col();
    let index = match idx_field.text.parse::<usize>() {
        Ok(i) if idx_field.text.bytes().all(|b| b.is_ascii_digit()) => Some(i),
        _ => {
            diags.push(at(
                idx_field,
                format!(
                    "`{index_name}` must be a whole number, found `{}`",
                    idx_field.text
                ),
            ));
            None
        }
    };
    if let Some(i) = index
        && i != expected_index
    {
        diags.push(at(
            idx_field,
            format!("`{index_name}` must count 0, 1, 2, … without gaps: expected {expected_index}, found {i}"),
        ));
    }
    let nrobot = match robot {
        RobotColumns::Joints => 6,
        RobotColumns::Flange => 7,
        RobotColumns::None => 0,
    };
    let mut values = Vec::with_capacity(nrobot);
    for f in rec.fields.get(1..1 + nrobot).unwrap_or_default() {
        match numbers::parse_decimal(f.text) {
            Ok(x) => values.push(x),
            Err(why) => diags.push(at(f, why)),
        }
    }
    let robot_pose = match (robot, values.as_slice()) {
        (RobotColumns::Joints, &[a, b, c, d, e, f]) => Some(RobotPose::Joints([a, b, c, d, e, f])),
        (RobotColumns::Flange, &[x, y, z, qw, qx, qy, qz]) => {
            let norm = (qw * qw + qx * qx + qy * qy + qz * qz).sqrt();
            if (norm - 1.0).abs() > 1e-6 {
                let qw_field = rec.fields.get(4).unwrap_or(idx_field);
                diags.push(at(
                    qw_field,
                    format!(
                        "quaternion (qw, qx, qy, qz) must be a unit quaternion, its norm is {norm}"
                    ),
                ));
                None
            } else {
                let rot = quat_wxyz(qw / norm, qx / norm, qy / norm, qz / norm);
                let t = Translation3::from(Vector3::new(x, y, z));
                Some(RobotPose::Flange(Iso3::from_parts(t, rot)))
            }
        }
        _ => None,
    };
    let mut images = Vec::new();
    for f in rec.fields.get(1 + nrobot..).unwrap_or_default() {
        match paths::check_inside(session_dir, canonical_dir, f.text) {
            Ok(p) => images.push(p),
            Err(why) => diags.push(at(f, why)),
        }
    }
    if diags.len() > before {
        return None;
    }
    Some(Row {
        index: index?,
        robot: robot_pose,
        images,
    })
}
