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

/// A column: name, type, whether it may be null, and what it holds (for docs/tables.md).
#[derive(Debug, Clone, Copy)]
pub struct Column {
    pub name: &'static str,
    pub kind: Kind,
    pub nullable: bool,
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

/// Builds the record batch of `rows` (each in the order of `columns`).
pub fn batch(columns: &[Column], rows: &[Vec<Cell>]) -> Result<RecordBatch> {
    let bad = |m: String| Error::Invalid(format!("table rows: {m}"));
    let mut arrays: Vec<ArrayRef> = Vec::with_capacity(columns.len());
    for (j, c) in columns.iter().enumerate() {
        let cells = rows.iter().map(|r| r.get(j));
        let mismatch = || bad(format!("column `{}` has a value of another type", c.name));
        let array: ArrayRef = match c.kind {
            Kind::F64 => {
                let mut b = Float64Builder::with_capacity(rows.len());
                for cell in cells {
                    match cell {
                        Some(Cell::F64(v)) => b.append_option(v.filter(|x| x.is_finite())),
                        _ => return Err(mismatch()),
                    }
                }
                Arc::new(b.finish())
            }
            Kind::I64 => {
                let mut b = Int64Builder::with_capacity(rows.len());
                for cell in cells {
                    match cell {
                        Some(Cell::I64(v)) => b.append_option(*v),
                        _ => return Err(mismatch()),
                    }
                }
                Arc::new(b.finish())
            }
            Kind::Bool => {
                let mut b = BooleanBuilder::with_capacity(rows.len());
                for cell in cells {
                    match cell {
                        Some(Cell::Bool(v)) => b.append_option(*v),
                        _ => return Err(mismatch()),
                    }
                }
                Arc::new(b.finish())
            }
            Kind::Str => {
                let mut b = StringBuilder::new();
                for cell in cells {
                    match cell {
                        Some(Cell::Str(v)) => b.append_option(v.as_deref()),
                        _ => return Err(mismatch()),
                    }
                }
                Arc::new(b.finish())
            }
            Kind::Timestamp => {
                let mut b = TimestampMicrosecondBuilder::with_capacity(rows.len());
                for cell in cells {
                    match cell {
                        Some(Cell::Timestamp(v)) => b.append_option(*v),
                        _ => return Err(mismatch()),
                    }
                }
                Arc::new(b.finish().with_timezone("UTC"))
            }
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

/// Writes `batch` to `path` atomically, with `metadata` in the file's key–value metadata.
pub fn write(path: &Path, batch: &RecordBatch, metadata: &[(&str, String)]) -> Result<()> {
    atomic(path, |file, tmp| {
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
    atomic(path, |file, tmp| {
        file.write_all(bytes).map_err(|e| Error::io(tmp, e))
    })
}

/// Creates `path`'s hidden temporary, lets `fill` write it, syncs it and renames it into
/// place; on any error the temporary goes and `path` is as it was.
fn atomic(path: &Path, fill: impl FnOnce(&mut File, &Path) -> Result<()>) -> Result<()> {
    let dir = path
        .parent()
        .ok_or_else(|| Error::Invalid(format!("{}: no parent directory", path.display())))?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| Error::Invalid(format!("{}: not a file name", path.display())))?;
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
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
