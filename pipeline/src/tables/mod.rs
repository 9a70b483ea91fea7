//! The output tables, each defined once in its own file: its name, what a row is, where its
//! rows come from (the port type of the node output it is written from, or the runner), its
//! columns (type, unit, meaning) and its row builder, which sets cells by column name.
//! [`TABLES`] lists them; docs/tables.md's column reference is generated from them
//! (`robocal schema --tables`), and a test keeps the two equal.
//!
//! Layout: `OUT/<table>/date=YYYY-MM-DD/part-<key>.parquet`, hive-partitioned by the
//! session's UTC date (`recorded_at`); `<key>` is derived from the session's path in the
//! archive, so a session always lands in the same file and a rerun replaces it. Every
//! per-session table starts with `session_id, station, sensor, recorded_at`. Units are in the
//! column names (`_mm`, `_rad`, `_px`); `_sd` columns are one standard deviation.

pub mod calibrations;
pub mod failures;
pub mod parameters;
pub mod parquet;
pub mod poses;
pub mod runs;
pub mod spheres;

use std::fmt::Write as _;

use arrow::record_batch::RecordBatch;
use robocal_core::session::SessionMeta;
use robocal_stages::vocab::Value;

use crate::error::{Error, Result};
pub use parquet::{Cell, Column, Kind};

/// Every table, in the order docs/tables.md lists them.
pub const TABLES: &[&Table] = &[
    &calibrations::TABLE,
    &poses::TABLE,
    &spheres::TABLE,
    &failures::TABLE,
    &runs::TABLE,
];

/// The table of this name.
pub fn find(name: &str) -> Option<&'static Table> {
    TABLES.iter().copied().find(|t| t.name == name)
}

/// A table.
#[derive(Debug)]
pub struct Table {
    pub name: &'static str,
    /// What one row is, e.g. "one row per calibrated session".
    pub row: &'static str,
    pub source: Source,
    pub columns: &'static [Column],
}

/// Where a table's rows come from.
#[derive(Debug, Clone, Copy)]
pub enum Source {
    /// A node output of port type `ty`, named in the config's `tables:`; `rows` makes a
    /// session's rows from its value.
    Node { ty: &'static str, rows: RowsFn },
    /// The runner itself: `failures` (every session that failed) and `runs` (every run).
    Runner,
}

/// A session's rows of a table, from the value of the node output it is written from (of the
/// table's port type; another type is an error).
pub type RowsFn = fn(&RowCtx<'_>, &Value) -> Result<Vec<Row>>;

/// What a session's rows carry besides the node's value.
pub struct RowCtx<'a> {
    pub meta: &'a SessionMeta,
    /// `ok`, or `partial` when a stage after the table's node failed.
    pub status: &'a str,
    pub provenance: &'a Provenance<'a>,
}

/// Where the table rows of a session come from.
pub struct Provenance<'a> {
    pub config_hash: &'a str,
    pub input_hash: &'a str,
}

impl Table {
    /// The record batch of `rows`, each cell put in its column by name: a row that misses a
    /// column, or names one the table does not have, is an error (a bug of its builder).
    pub fn batch(&self, rows: &[Row]) -> Result<RecordBatch> {
        let bad = |m: String| Error::Invalid(format!("table {}: {m}", self.name));
        let mut ordered = Vec::with_capacity(rows.len());
        for row in rows {
            if let Some((name, _)) = row
                .0
                .iter()
                .find(|(n, _)| !self.columns.iter().any(|c| c.name == *n))
            {
                return Err(bad(format!("a row sets `{name}`, which is not a column")));
            }
            let cells = self
                .columns
                .iter()
                .map(|c| {
                    let mut set = row.0.iter().filter(|(n, _)| *n == c.name);
                    match (set.next(), set.next()) {
                        (Some((_, cell)), None) => Ok(cell.clone()),
                        (None, _) => Err(bad(format!("a row leaves `{}` unset", c.name))),
                        (Some(_), Some(_)) => Err(bad(format!("a row sets `{}` twice", c.name))),
                    }
                })
                .collect::<Result<Vec<Cell>>>()?;
            ordered.push(cells);
        }
        parquet::batch(self.columns, &ordered)
    }

    /// The table's column reference, as docs/tables.md holds it.
    pub fn markdown(&self) -> String {
        let mut s = format!("## {}: {}\n\n", self.name, self.row);
        s.push_str("| column | type | unit | meaning |\n|---|---|---|---|\n");
        for c in self.columns {
            let ty = match c.kind {
                Kind::F64 => "float64",
                Kind::I64 => "int64",
                Kind::Bool => "bool",
                Kind::Str => "string",
                Kind::Timestamp => "timestamp (UTC, µs)",
                Kind::StrList => "list of string",
                Kind::StageTimes => "list of {stage, seconds}",
            };
            let null = if c.nullable { ", may be null" } else { "" };
            let _ = writeln!(s, "| `{}` | {ty}{null} | {} | {} |", c.name, c.unit, c.doc);
        }
        s
    }
}

/// The column reference of every table, as docs/tables.md holds it.
pub fn reference_markdown() -> String {
    TABLES
        .iter()
        .map(|t| t.markdown())
        .collect::<Vec<_>>()
        .join("\n")
}

/// A row under construction: its cells by column name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Row(Vec<(&'static str, Cell)>);

impl Row {
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets column `name`.
    pub fn set(&mut self, name: &'static str, cell: Cell) -> &mut Self {
        self.0.push((name, cell));
        self
    }

    pub fn f64(&mut self, name: &'static str, x: impl Into<Option<f64>>) -> &mut Self {
        self.set(name, Cell::F64(x.into()))
    }

    pub fn count(&mut self, name: &'static str, n: usize) -> &mut Self {
        self.set(name, count(n))
    }

    pub fn str(&mut self, name: &'static str, s: &str) -> &mut Self {
        self.set(name, Cell::Str(Some(s.to_string())))
    }

    /// The four columns every per-session table starts with.
    pub fn session(meta: &SessionMeta) -> Self {
        let mut row = Self::new();
        row.str("session_id", &meta.session_id)
            .str("station", &meta.station)
            .str("sensor", &meta.sensor)
            .set("recorded_at", Cell::Timestamp(Some(micros(meta))));
        row
    }

    /// `robocal_version`, `config_hash`, `input_hash`.
    pub fn provenance(&mut self, p: &Provenance<'_>) -> &mut Self {
        self.str("robocal_version", env!("CARGO_PKG_VERSION"))
            .str("config_hash", p.config_hash)
            .str("input_hash", p.input_hash)
    }
}

/// A count as an `I64` cell.
pub fn count(n: usize) -> Cell {
    Cell::I64(Some(i64::try_from(n).unwrap_or(i64::MAX)))
}

/// Microseconds since the epoch of a session's `recorded_at`.
pub fn micros(meta: &SessionMeta) -> i64 {
    let t = &meta.recorded_at;
    t.unix_seconds
        .saturating_mul(1_000_000)
        .saturating_add(i64::from(t.nanos / 1000))
}

/// The value a table's row builder was given, as its port type; another is an error.
fn expect<'v, T: robocal_stages::vocab::PortType>(table: &str, v: &'v Value) -> Result<&'v T> {
    T::from_value(v).ok_or_else(|| {
        Error::Invalid(format!(
            "table {table} is written from a {}, not a {}",
            T::NAME,
            v.type_name()
        ))
    })
}

/// Column lists, one entry a column:
/// - `key "name" Kind "unit" "meaning";` never null,
/// - `col "name" Kind "unit" "meaning";` may be null,
/// - `sd "name" Kind "unit" "meaning";` may be null, followed by its standard deviation
///   `name_sd`, likewise `key_sd` never null,
/// - `session;` the four columns every per-session table starts with.
macro_rules! columns {
    (@ [$($c:expr),*]) => { &[$($c),*] };
    (@ [$($c:expr),*] session; $($rest:tt)*) => {
        columns!(@ [$($c,)*
            $crate::tables::Column::new("session_id", $crate::tables::Kind::Str, false, "", "from session.yaml; unique in an archive"),
            $crate::tables::Column::new("station", $crate::tables::Kind::Str, false, "", "the measuring cell"),
            $crate::tables::Column::new("sensor", $crate::tables::Kind::Str, false, "", "the laser-stripe sensor"),
            $crate::tables::Column::new("recorded_at", $crate::tables::Kind::Timestamp, false, "", "when the session was recorded")
        ] $($rest)*)
    };
    (@ [$($c:expr),*] key $n:literal $k:ident $u:literal $d:literal; $($rest:tt)*) => {
        columns!(@ [$($c,)* $crate::tables::Column::new($n, $crate::tables::Kind::$k, false, $u, $d)] $($rest)*)
    };
    (@ [$($c:expr),*] col $n:literal $k:ident $u:literal $d:literal; $($rest:tt)*) => {
        columns!(@ [$($c,)* $crate::tables::Column::new($n, $crate::tables::Kind::$k, true, $u, $d)] $($rest)*)
    };
    (@ [$($c:expr),*] sd $n:literal $k:ident $u:literal $d:literal; $($rest:tt)*) => {
        columns!(@ [$($c,)*
            $crate::tables::Column::new($n, $crate::tables::Kind::$k, true, $u, $d),
            $crate::tables::Column::new(concat!($n, "_sd"), $crate::tables::Kind::$k, true, $u, concat!("standard deviation of `", $n, "`"))
        ] $($rest)*)
    };
    (@ [$($c:expr),*] key_sd $n:literal $k:ident $u:literal $d:literal; $($rest:tt)*) => {
        columns!(@ [$($c,)*
            $crate::tables::Column::new($n, $crate::tables::Kind::$k, false, $u, $d),
            $crate::tables::Column::new(concat!($n, "_sd"), $crate::tables::Kind::$k, false, $u, concat!("standard deviation of `", $n, "`"))
        ] $($rest)*)
    };
    ($($rest:tt)*) => { columns!(@ [] $($rest)*) };
}
use columns;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_table_has_unique_documented_columns() {
        for (i, t) in TABLES.iter().enumerate() {
            assert!(
                TABLES[..i].iter().all(|o| o.name != t.name),
                "{} twice",
                t.name
            );
            for (j, c) in t.columns.iter().enumerate() {
                assert!(
                    t.columns[..j].iter().all(|o| o.name != c.name),
                    "{}.{} twice",
                    t.name,
                    c.name
                );
                assert!(!c.doc.is_empty(), "{}.{} has no meaning", t.name, c.name);
                // The unit is in the name, where it has one.
                let suffix = c.name.trim_end_matches("_sd");
                if !c.unit.is_empty() && ["mm", "rad", "px", "deg"].contains(&c.unit) {
                    assert!(
                        suffix.ends_with(&format!("_{}", c.unit)),
                        "{}.{}: unit {} not in the name",
                        t.name,
                        c.name,
                        c.unit
                    );
                }
            }
        }
    }

    #[test]
    fn a_row_is_checked_against_its_columns() {
        let t = &spheres::TABLE;
        let mut row = Row::new();
        row.f64("center_x_mm", 1.0);
        let e = t.batch(&[row.clone()]).expect_err("incomplete").to_string();
        assert!(e.contains("leaves `session_id` unset"), "{e}");
        row.f64("no_such_column", 1.0);
        let e = t.batch(&[row]).expect_err("unknown").to_string();
        assert!(e.contains("`no_such_column`, which is not a column"), "{e}");
    }

    /// docs/tables.md holds every table's column reference as the definitions give it
    /// (`robocal schema --tables` prints it).
    #[test]
    fn docs_tables_md_is_the_definitions() {
        let doc = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/tables.md"),
        )
        .expect("docs/tables.md");
        for t in TABLES {
            assert!(
                doc.contains(&t.markdown()),
                "docs/tables.md does not hold the column reference of `{}` as defined; \
                 `cargo run -p robocal -- schema --tables` prints it:\n{}",
                t.name,
                t.markdown()
            );
        }
    }
}
