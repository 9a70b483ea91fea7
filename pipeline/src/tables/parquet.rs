//! Rows to Arrow record batches to Parquet files, written whole or not at all: to a hidden
//! temporary name beside the target (`.part-….parquet.tmp`, which no `*.parquet` glob
//! matches), flushed to disk, renamed over the target, and the directory synced.

use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BooleanBuilder, Float64Builder, Int64Builder, ListBuilder, StringBuilder,
    StructBuilder, TimestampMicrosecondBuilder,
};
use arrow::datatypes::{DataType, Field, Fields, Schema, TimeUnit};
use arrow::record_batch::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

use crate::error::{Error, Result};

/// The type of a column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    F64,
    I64,
    Bool,
    Str,
    /// UTC, microseconds.
    Timestamp,
    /// A list of strings.
    StrList,
    /// A list of `{stage, seconds}`.
    StageTimes,
}

/// One value of a row; `None` is null.
#[derive(Debug, Clone, PartialEq)]
pub enum Cell {
    F64(Option<f64>),
    I64(Option<i64>),
    Bool(Option<bool>),
    Str(Option<String>),
    /// Microseconds since the Unix epoch, UTC.
    Timestamp(Option<i64>),
    StrList(Vec<String>),
    StageTimes(Vec<(String, f64)>),
}

/// A column: name, type, whether it may be null, its unit and what it holds (docs/tables.md is
/// checked against these).
#[derive(Debug, Clone, Copy)]
pub struct Column {
    pub name: &'static str,
    pub kind: Kind,
    pub nullable: bool,
    /// `mm`, `rad`, `px`, `deg`, …; empty for a dimensionless number, a name or a flag.
    pub unit: &'static str,
    pub doc: &'static str,
}

impl Column {
    pub const fn new(
        name: &'static str,
        kind: Kind,
        nullable: bool,
        unit: &'static str,
        doc: &'static str,
    ) -> Self {
        Self {
            name,
            kind,
            nullable,
            unit,
            doc,
        }
    }
}

fn stage_fields() -> Fields {
    Fields::from(vec![
        Field::new("stage", DataType::Utf8, false),
        Field::new("seconds", DataType::Float64, false),
    ])
}

fn data_type(k: Kind) -> DataType {
    match k {
        Kind::F64 => DataType::Float64,
        Kind::I64 => DataType::Int64,
        Kind::Bool => DataType::Boolean,
        Kind::Str => DataType::Utf8,
        Kind::Timestamp => DataType::Timestamp(TimeUnit::Microsecond, Some("UTC".into())),
        Kind::StrList => DataType::List(Arc::new(Field::new("item", DataType::Utf8, true))),
        Kind::StageTimes => DataType::List(Arc::new(Field::new(
            "item",
            DataType::Struct(stage_fields()),
            true,
        ))),
    }
}

/// The Arrow schema of a column list.
pub fn schema(columns: &[Column]) -> Schema {
    Schema::new(
        columns
            .iter()
            .map(|c| Field::new(c.name, data_type(c.kind), c.nullable))
            .collect::<Vec<_>>(),
    )
}

/// Appends every cell of a column of one scalar variant to an Arrow builder (`None`: null),
/// or returns the column's type-mismatch error.
macro_rules! scalars {
    ($cells:expr, $mismatch:expr, $builder:expr, $variant:ident, |$v:ident| $value:expr) => {{
        let mut b = $builder;
        for cell in $cells {
            match cell {
                Some(Cell::$variant($v)) => b.append_option($value),
                _ => return Err($mismatch()),
            }
        }
        b
    }};
}

/// Builds the record batch of `rows` (each in the order of `columns`).
pub fn batch(columns: &[Column], rows: &[Vec<Cell>]) -> Result<RecordBatch> {
    let bad = |m: String| Error::Invalid(format!("table rows: {m}"));
    let mut arrays: Vec<ArrayRef> = Vec::with_capacity(columns.len());
    for (j, c) in columns.iter().enumerate() {
        let cells = rows.iter().map(|r| r.get(j));
        let mismatch = || bad(format!("column `{}` has a value of another type", c.name));
        let array: ArrayRef = match c.kind {
            Kind::F64 => Arc::new(
                scalars!(
                    cells,
                    mismatch,
                    Float64Builder::with_capacity(rows.len()),
                    F64,
                    |v| v.filter(|x| x.is_finite())
                )
                .finish(),
            ),
            Kind::I64 => Arc::new(
                scalars!(
                    cells,
                    mismatch,
                    Int64Builder::with_capacity(rows.len()),
                    I64,
                    |v| *v
                )
                .finish(),
            ),
            Kind::Bool => Arc::new(
                scalars!(
                    cells,
                    mismatch,
                    BooleanBuilder::with_capacity(rows.len()),
                    Bool,
                    |v| *v
                )
                .finish(),
            ),
            Kind::Str => Arc::new(
                scalars!(cells, mismatch, StringBuilder::new(), Str, |v| v.as_deref()).finish(),
            ),
            Kind::Timestamp => Arc::new(
                scalars!(
                    cells,
                    mismatch,
                    TimestampMicrosecondBuilder::with_capacity(rows.len()),
                    Timestamp,
                    |v| *v
                )
                .finish()
                .with_timezone("UTC"),
            ),
            Kind::StrList => {
                let mut b = ListBuilder::new(StringBuilder::new());
                for cell in cells {
                    match cell {
                        Some(Cell::StrList(v)) => {
                            for s in v {
                                b.values().append_value(s);
                            }
                            b.append(true);
                        }
                        _ => return Err(mismatch()),
                    }
                }
                Arc::new(b.finish())
            }
            Kind::StageTimes => {
                let fields = stage_fields();
                let mut b = ListBuilder::new(StructBuilder::from_fields(fields, 0));
                for cell in cells {
                    match cell {
                        Some(Cell::StageTimes(v)) => {
                            for (stage, seconds) in v {
                                let s = b.values();
                                s.field_builder::<StringBuilder>(0)
                                    .ok_or_else(|| bad("stage field".into()))?
                                    .append_value(stage);
                                s.field_builder::<Float64Builder>(1)
                                    .ok_or_else(|| bad("seconds field".into()))?
                                    .append_value(*seconds);
                                s.append(true);
                            }
                            b.append(true);
                        }
                        _ => return Err(mismatch()),
                    }
                }
                Arc::new(b.finish())
            }
        };
        arrays.push(array);
    }
    RecordBatch::try_new(Arc::new(schema(columns)), arrays)
        .map_err(|e| bad(format!("cannot build the batch: {e}")))
}

/// The directory of an output root where table files are written before they are renamed into
/// their partition: beside the tables, never inside one, so that a reader scanning a table's
/// directory (Polars refuses a directory with other files in it) only ever sees whole files,
/// even after a run was killed mid-write. The rename stays on the output's file system.
pub const STAGING_DIR: &str = ".staging";

/// Writes `batch` to `path` atomically, with `metadata` in the file's key–value metadata; the
/// temporary is written in `staging` (an output's [`STAGING_DIR`]).
pub fn write(
    path: &Path,
    staging: &Path,
    batch: &RecordBatch,
    metadata: &[(&str, String)],
) -> Result<()> {
    atomic(path, Some(staging), |file, tmp| {
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .set_key_value_metadata(Some(
                metadata
                    .iter()
                    .map(|(k, v)| KeyValue::new((*k).to_string(), v.clone()))
                    .collect(),
            ))
            .build();
        let table_err = |e: parquet::errors::ParquetError| Error::Table {
            path: tmp.to_path_buf(),
            message: e.to_string(),
        };
        let mut w = ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(table_err)?;
        w.write(batch).map_err(table_err)?;
        w.into_inner().map_err(table_err)?;
        Ok(())
    })
}

/// Writes bytes to `path` the same way (state files).
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    atomic(path, None, |file, tmp| {
        file.write_all(bytes).map_err(|e| Error::io(tmp, e))
    })
}

/// Writes bytes to `path` with the temporary in `staging` (a table file made elsewhere).
pub fn write_bytes_staged(path: &Path, staging: &Path, bytes: &[u8]) -> Result<()> {
    atomic(path, Some(staging), |file, tmp| {
        file.write_all(bytes).map_err(|e| Error::io(tmp, e))
    })
}

/// Creates `path`'s temporary (hidden beside it, or in `staging`, named by a hash of `path`
/// and the process), lets `fill` write it, syncs it and renames it into place; on any error
/// the temporary goes and `path` is as it was.
fn atomic(
    path: &Path,
    staging: Option<&Path>,
    fill: impl FnOnce(&mut File, &Path) -> Result<()>,
) -> Result<()> {
    let dir = path
        .parent()
        .ok_or_else(|| Error::Invalid(format!("{}: no parent directory", path.display())))?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| Error::Invalid(format!("{}: not a file name", path.display())))?;
    let pid = std::process::id();
    let tmp = match staging {
        Some(st) => {
            std::fs::create_dir_all(st).map_err(|e| Error::io(st, e))?;
            let key = blake3::hash(path.as_os_str().as_encoded_bytes()).to_hex();
            st.join(format!("{}.tmp-{pid}", &key[..16]))
        }
        None => dir.join(format!(".{name}.tmp-{pid}")),
    };
    let written = File::create(&tmp)
        .map_err(|e| Error::io(&tmp, e))
        .and_then(|mut file| {
            fill(&mut file, &tmp)?;
            file.sync_all().map_err(|e| Error::io(&tmp, e))
        })
        .and_then(|()| std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e)));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    sync_dir(dir);
    Ok(())
}

/// Makes a rename durable. Best effort: not every file system syncs directories.
fn sync_dir(dir: &Path) {
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Array, Float64Array, StringArray, TimestampMicrosecondArray};
    use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

    const COLUMNS: &[Column] = &[
        Column {
            name: "x_mm",
            kind: Kind::F64,
            nullable: true,
            unit: "",
            doc: "",
        },
        Column {
            name: "n",
            kind: Kind::I64,
            nullable: true,
            unit: "",
            doc: "",
        },
        Column {
            name: "ok",
            kind: Kind::Bool,
            nullable: true,
            unit: "",
            doc: "",
        },
        Column {
            name: "id",
            kind: Kind::Str,
            nullable: true,
            unit: "",
            doc: "",
        },
        Column {
            name: "at",
            kind: Kind::Timestamp,
            nullable: true,
            unit: "",
            doc: "",
        },
        Column {
            name: "notes",
            kind: Kind::StrList,
            nullable: false,
            unit: "",
            doc: "",
        },
        Column {
            name: "times",
            kind: Kind::StageTimes,
            nullable: false,
            unit: "",
            doc: "",
        },
    ];

    #[test]
    fn rows_round_trip_through_a_file_and_bad_cells_are_refused() {
        let rows = vec![
            vec![
                Cell::F64(Some(1.5)),
                Cell::I64(Some(7)),
                Cell::Bool(Some(true)),
                Cell::Str(Some("a".into())),
                Cell::Timestamp(Some(1_700_000_000_000_000)),
                Cell::StrList(vec!["w".into()]),
                Cell::StageTimes(vec![("detect".into(), 0.25)]),
            ],
            vec![
                // Not finite: stored as null, never as NaN.
                Cell::F64(Some(f64::NAN)),
                Cell::I64(None),
                Cell::Bool(None),
                Cell::Str(None),
                Cell::Timestamp(None),
                Cell::StrList(Vec::new()),
                Cell::StageTimes(Vec::new()),
            ],
        ];
        let b = batch(COLUMNS, &rows).expect("batch");
        let dir = tempfile::tempdir().expect("tmp");
        let path = dir.path().join("t/date=2026-01-01/part-x.parquet");
        let staging = dir.path().join(STAGING_DIR);
        write(&path, &staging, &b, &[("robocal.table", "t".into())]).expect("write");
        let names = |d: &Path| -> Vec<String> {
            std::fs::read_dir(d)
                .expect("list")
                .flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        };
        assert_eq!(names(path.parent().expect("dir")), ["part-x.parquet"]);
        assert!(names(&staging).is_empty(), "no temporary left");
        let file = File::open(&path).expect("open");
        let reader = ParquetRecordBatchReaderBuilder::try_new(file).expect("parquet");
        let meta = reader
            .metadata()
            .file_metadata()
            .key_value_metadata()
            .cloned();
        assert!(meta.is_some_and(|m| m.iter().any(|k| k.key == "robocal.table")));
        let back = reader
            .build()
            .expect("reader")
            .next()
            .expect("a batch")
            .expect("ok");
        assert_eq!(back.num_rows(), 2);
        let x = back
            .column(0)
            .as_any()
            .downcast_ref::<Float64Array>()
            .expect("f64");
        assert_eq!((x.value(0), x.is_null(1)), (1.5, true));
        let id = back
            .column(3)
            .as_any()
            .downcast_ref::<StringArray>()
            .expect("str");
        assert_eq!((id.value(0), id.is_null(1)), ("a", true));
        let at = back
            .column(4)
            .as_any()
            .downcast_ref::<TimestampMicrosecondArray>()
            .expect("ts");
        assert_eq!(at.value(0), 1_700_000_000_000_000);
        // A cell of another type than its column: an error, not a wrong file.
        let mut bad = rows.clone();
        bad[0][1] = Cell::F64(Some(1.0));
        let e = batch(COLUMNS, &bad).expect_err("mismatch").to_string();
        assert!(e.contains("column `n`"), "{e}");
    }
}
