//! poses.csv (one row per calibration pose) and scan.csv (one row per scan frame).

use std::path::{Path, PathBuf};

use super::csv::{self, Field, Record};
use super::layout::FlangeLayout;
use super::{RobotColumns, RobotPose, numbers, paths};
use crate::Diagnostic;

const JOINT_COLS: [&str; 6] = ["j1_deg", "j2_deg", "j3_deg", "j4_deg", "j5_deg", "j6_deg"];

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

impl RobotColumns {
    /// The header's robot column names.
    pub fn columns(self) -> Vec<String> {
        match self {
            RobotColumns::Joints => JOINT_COLS.iter().map(|c| c.to_string()).collect(),
            RobotColumns::Flange(layout) => layout.columns(),
            RobotColumns::None => Vec::new(),
        }
    }

    /// Every robot column set the format knows.
    pub fn all() -> Vec<RobotColumns> {
        let mut out = vec![RobotColumns::Joints];
        out.extend(FlangeLayout::all().into_iter().map(RobotColumns::Flange));
        out.push(RobotColumns::None);
        out
    }
}

/// Every header the table may have: (robot columns, stripe column present, names).
fn header_layouts(table: Table) -> Vec<(RobotColumns, bool, Vec<String>)> {
    let mut out = Vec::new();
    for robot in RobotColumns::all() {
        let mut base = vec![table.index_col().to_string()];
        base.extend(robot.columns());
        match table {
            Table::Poses => {
                let mut without = base.clone();
                without.push("board_image".into());
                let mut with = without.clone();
                with.push("stripe_image".into());
                out.push((robot, true, with));
                out.push((robot, false, without));
            }
            Table::Scan => {
                base.push("image".into());
                out.push((robot, false, base));
            }
        }
    }
    out
}

/// Why a header matches no layout: the first column where it leaves the layouts that agree
/// with it longest, and what they have there.
fn header_problem(
    file: &Path,
    header: &Record,
    names: &[&str],
    layouts: &[(RobotColumns, bool, Vec<String>)],
) -> Diagnostic {
    let agree = |cols: &[String]| {
        cols.iter()
            .zip(names)
            .take_while(|(a, b)| a.as_str() == **b)
            .count()
    };
    let best = layouts.iter().map(|(_, _, c)| agree(c)).max().unwrap_or(0);
    let mut expected: Vec<&str> = layouts
        .iter()
        .filter(|(_, _, c)| agree(c) == best)
        .map(|(_, _, c)| c.get(best).map_or("(the end of the line)", String::as_str))
        .collect();
    expected.dedup();
    let listed = expected
        .iter()
        .map(|e| format!("`{e}`"))
        .collect::<Vec<_>>()
        .join(" or ");
    let why = "the layouts are listed in docs/session-format.md, \"Robot columns\"";
    match header.fields.get(best) {
        Some(f) => Diagnostic::at(
            file,
            f.line,
            f.column,
            format!(
                "unexpected header column `{}`: {listed} expected here ({why})",
                f.text
            ),
        ),
        None => Diagnostic::at(
            file,
            header.line,
            1,
            format!(
                "the header `{}` ends early: {listed} expected after it ({why})",
                names.join(",")
            ),
        ),
    }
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
        diags.push(header_problem(file, header, &names, &layouts));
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
    let nrobot = robot.columns().len();
    let mut values = Vec::with_capacity(nrobot);
    for f in rec.fields.get(1..1 + nrobot).unwrap_or_default() {
        match numbers::parse_decimal(f.text) {
            Ok(x) => values.push(x),
            Err(why) => diags.push(at(f, why)),
        }
    }
    let robot_pose = match robot {
        _ if values.len() != nrobot => None,
        RobotColumns::Joints => <[f64; 6]>::try_from(values.as_slice())
            .ok()
            .map(RobotPose::Joints),
        RobotColumns::Flange(layout) => match layout.pose(&values) {
            Ok(pose) => Some(RobotPose::Flange(pose)),
            Err((k, why)) => {
                let field = rec.fields.get(1 + k).unwrap_or(idx_field);
                diags.push(at(field, why));
                None
            }
        },
        RobotColumns::None => None,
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
