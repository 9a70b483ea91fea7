//! Table `failures`: one row per failed session and stage, and one per pose (or its stripe)
//! that a session calibrated without, written by the runner.

use robocal_core::session::SessionMeta;
use robocal_stages::vocab::{Calibration, Dropped};

use super::{Cell, Provenance, Row, Source, Table, columns};

/// A failure of one stage of a session: what the executor reports, and a row of this table.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// The node id (`read` for the session reader).
    pub stage: String,
    pub error: String,
    /// The file to blame, where one is.
    pub file: Option<String>,
    /// The pose left out, for a session that calibrated without it; `None` for a failure of
    /// the session.
    pub pose: Option<usize>,
}

impl Failure {
    /// Every pose, and every pose's stripe, that the calibration was made without, and why.
    pub fn of_poses(cal: &Calibration) -> Vec<Self> {
        let row = |pose: usize, what: &str, d: &Dropped| Self {
            stage: d.stage.to_string(),
            error: format!("pose {pose}{what} left out: {}", d.reason),
            file: d.file.as_ref().map(|f| f.display().to_string()),
            pose: Some(pose),
        };
        cal.poses
            .iter()
            .flat_map(|p| {
                let view = p.rejected.as_ref().map(|d| row(p.pose, "", d));
                let stripe = p
                    .stripe_problem
                    .as_ref()
                    .map(|d| row(p.pose, "'s stripe", d));
                view.into_iter().chain(stripe)
            })
            .collect()
    }
}

pub const TABLE: Table = Table {
    name: "failures",
    row: "one row per failed session and stage, and per pose or stripe a session was calibrated without",
    source: Source::Runner,
    columns: columns! {
        key "session_id" Str "" "from session.yaml; its directory's name when session.yaml cannot be read";
        col "station" Str "" "the measuring cell (null when session.yaml cannot be read)";
        col "sensor" Str "" "the laser-stripe sensor (likewise)";
        col "recorded_at" Timestamp "" "when the session was recorded (likewise)";
        key "session_dir" Str "" "the session's directory";
        key "stage" Str "" "the node id of the failing stage (`read` for the session reader); for a pose left out, the kind of the stage that left it out";
        col "pose" I64 "" "the pose left out while the session calibrated from the others (null for a failure of the session)";
        key "error" Str "" "the message, with file:line:column where the problem is in a text file";
        col "file" Str "" "the file to blame, where one is";
        key "robocal_version" Str "" "the robocal that wrote the row";
        key "config_hash" Str "" "the graph and its params (BLAKE3, 16 hex digits)";
        key "input_hash" Str "" "the session's files (BLAKE3)";
    },
};

/// The failures rows of a session; `meta` is absent when session.yaml itself could not be read.
pub fn rows(
    session_id: &str,
    meta: Option<&SessionMeta>,
    session_dir: &str,
    failures: &[Failure],
    p: &Provenance<'_>,
) -> Vec<Row> {
    failures
        .iter()
        .map(|fl| {
            let mut row = match meta {
                Some(m) => Row::session(m),
                None => {
                    let mut r = Row::new();
                    r.str("session_id", session_id)
                        .set("station", Cell::Str(None))
                        .set("sensor", Cell::Str(None))
                        .set("recorded_at", Cell::Timestamp(None));
                    r
                }
            };
            row.str("session_dir", session_dir)
                .str("stage", &fl.stage)
                .set("pose", fl.pose.map_or(Cell::I64(None), super::count))
                .str("error", &fl.error)
                .set("file", Cell::Str(fl.file.clone()))
                .provenance(p);
            row
        })
        .collect()
}
