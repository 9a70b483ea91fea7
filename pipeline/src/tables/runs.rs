//! Table `runs`: one row per run (or per shard), written by the runner.

use super::{Cell, Source, Table, columns};

pub const TABLE: Table = Table {
    name: "runs",
    row: "one row per run",
    source: Source::Runner,
    columns: columns! {
        key "run_id" Str "" "16 hex digits";
        key "started_at" Timestamp "" "when the run started";
        key "finished_at" Timestamp "" "when it finished";
        key "archive" Str "" "the archive it read";
        key "out" Str "" "the output root it wrote";
        key "config_file" Str "" "its configuration";
        key "config_hash" Str "" "the graph and its params (BLAKE3, 16 hex digits)";
        key "robocal_version" Str "" "the robocal that ran";
        col "shard" Str "" "`k/n`, or null for a whole-archive run";
        key "sessions_seen" I64 "" "sessions found in the archive";
        key "processed" I64 "" "sessions processed this run, failed ones included";
        key "skipped" I64 "" "sessions unchanged since their last success";
        key "failed" I64 "" "sessions that failed";
        key "stage_seconds" StageTimes "s" "time per node, summed over the sessions processed";
    },
};

/// A `stage_seconds` cell.
pub fn stage_seconds(by_stage: impl IntoIterator<Item = (String, f64)>) -> Cell {
    Cell::StageTimes(by_stage.into_iter().collect())
}
