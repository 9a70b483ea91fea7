//! Reading the pipeline's tables with Polars, and writing `drift` and `alerts`.
//!
//! The `calibrations` table is scanned lazily (hive-partitioned, `OUT/calibrations/`), with the
//! `spheres` table left-joined on `session_id` when there is one; only the columns the drift
//! parameters need are read. Rows come back per station and sensor, in time order.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use polars::prelude::*;
use robocal::tables::parameters::{PARAMETERS, Source};
use robocal_core::session::Timestamp;

use crate::error::{Error, Result};

/// One night of a station and sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Night {
    pub session_id: String,
    /// Microseconds since the Unix epoch, UTC.
    pub recorded_at_us: i64,
    /// `YYYY-MM-DD` (UTC), the table's partition.
    pub date: String,
    /// The same date as days since 1970-01-01.
    pub day: i32,
}

/// The nights of one station and sensor, with every column drift analysis reads (a null is
/// `None`: a bench session has no X, a session without a scan no sphere).
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    pub station: String,
    pub sensor: String,
    pub nights: Vec<Night>,
    pub columns: BTreeMap<&'static str, Vec<Option<f64>>>,
}

impl Group {
    /// The column's values (all `None` if the tables had no such column).
    pub fn column(&self, name: &str) -> Vec<Option<f64>> {
        self.columns
            .get(name)
            .cloned()
            .unwrap_or_else(|| vec![None; self.nights.len()])
    }
}

/// The extra columns derived parameters read.
const EXTRA: &[(&str, &str)] = &[("calibrations", "plane_tilt_sd_rad")];

fn needed(table: &str) -> Vec<&'static str> {
    let mut v: Vec<&'static str> = Vec::new();
    for p in PARAMETERS {
        if let Source::Column {
            table: t,
            column,
            sd,
        } = p.source
            && t == table
        {
            for c in [column, sd] {
                if !v.contains(&c) {
                    v.push(c);
                }
            }
        }
    }
    v.extend(EXTRA.iter().filter(|(t, _)| *t == table).map(|(_, c)| *c));
    v
}

fn has_parquet(dir: &Path) -> bool {
    fn walk(dir: &Path) -> bool {
        std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .any(|e| {
                let p = e.path();
                let name = e.file_name();
                let name = name.to_string_lossy();
                if name.starts_with('.') {
                    false
                } else if p.is_dir() {
                    walk(&p)
                } else {
                    name.ends_with(".parquet")
                }
            })
    }
    walk(dir)
}

fn scan(dir: &Path) -> Result<LazyFrame> {
    let text = dir.to_str().ok_or_else(|| Error::Table {
        path: dir.to_path_buf(),
        message: "the path is not UTF-8".into(),
    })?;
    LazyFrame::scan_parquet(PlRefPath::new(text), ScanArgsParquet::default()).map_err(|e| {
        Error::Table {
            path: dir.to_path_buf(),
            message: e.to_string(),
        }
    })
}

/// Every station and sensor's nights from `out`'s tables.
pub fn read(out: &Path) -> Result<Vec<Group>> {
    let cal_dir = out.join("calibrations");
    if !has_parquet(&cal_dir) {
        return Err(Error::NoTables(cal_dir));
    }
    let cal_cols = needed("calibrations");
    let mut select = vec![
        col("session_id"),
        col("station"),
        col("sensor"),
        col("recorded_at").cast(DataType::Int64),
    ];
    select.extend(cal_cols.iter().map(|c| col(*c)));
    let mut lf = scan(&cal_dir)?.select(select);
    let sph_dir = out.join("spheres");
    let sph_cols = needed("spheres");
    if has_parquet(&sph_dir) {
        let mut s = vec![col("session_id")];
        s.extend(sph_cols.iter().map(|c| col(*c)));
        let spheres = scan(&sph_dir)?.select(s);
        lf = lf.join(
            spheres,
            [col("session_id")],
            [col("session_id")],
            JoinArgs::new(JoinType::Left),
        );
    }
    let df = lf
        .sort(
            ["station", "sensor", "recorded_at", "session_id"],
            SortMultipleOptions::default(),
        )
        .collect()
        .map_err(|e| Error::Table {
            path: out.to_path_buf(),
            message: e.to_string(),
        })?;
    let bad = |m: PolarsError| Error::Table {
        path: cal_dir.clone(),
        message: m.to_string(),
    };
    let strings = |name: &str| -> Result<Vec<String>> {
        df.column(name)
            .and_then(|c| {
                c.str()
                    .map(|s| s.iter().map(|v| v.unwrap_or("").to_string()).collect())
            })
            .map_err(bad)
    };
    let ids = strings("session_id")?;
    let stations = strings("station")?;
    let sensors = strings("sensor")?;
    let times: Vec<Option<i64>> = df
        .column("recorded_at")
        .and_then(|c| c.i64().map(|a| a.iter().collect()))
        .map_err(bad)?;
    let mut values: BTreeMap<&'static str, Vec<Option<f64>>> = BTreeMap::new();
    for name in cal_cols.iter().chain(&sph_cols) {
        let v: Vec<Option<f64>> = match df.column(name) {
            Ok(c) => c.f64().map(|a| a.iter().collect()).map_err(bad)?,
            // No spheres table at all: the sphere columns are null.
            Err(_) => vec![None; df.height()],
        };
        values.insert(name, v);
    }
    let mut groups: Vec<Group> = Vec::new();
    for i in 0..df.height() {
        let Some(t) = times[i] else { continue };
        let new_group = groups
            .last()
            .is_none_or(|g| g.station != stations[i] || g.sensor != sensors[i]);
        if new_group {
            groups.push(Group {
                station: stations[i].clone(),
                sensor: sensors[i].clone(),
                nights: Vec::new(),
                columns: values.keys().map(|k| (*k, Vec::new())).collect(),
            });
        }
        let Some(g) = groups.last_mut() else { continue };
        g.nights.push(Night {
            session_id: ids[i].clone(),
            recorded_at_us: t,
            date: Timestamp::from_unix(t.div_euclid(1_000_000)).utc_date(),
            day: i32::try_from(t.div_euclid(86_400_000_000)).unwrap_or(i32::MAX),
        });
        for (k, v) in &values {
            if let Some(col) = g.columns.get_mut(k) {
                col.push(v[i]);
            }
        }
    }
    Ok(groups)
}

/// A column of an output table.
pub enum Values {
    Str(Vec<String>),
    F64(Vec<Option<f64>>),
    Bool(Vec<Option<bool>>),
    /// UTC microseconds.
    Timestamp(Vec<i64>),
    /// Days since 1970-01-01, stored as a Date.
    Date(Vec<i32>),
}

/// Writes `columns` as one Parquet file at `path`, atomically (complete or not at all).
pub fn write(path: &Path, columns: Vec<(&str, Values)>) -> Result<()> {
    let fail = |e: PolarsError| Error::Table {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut cols = Vec::new();
    for (name, v) in columns {
        let name: PlSmallStr = name.into();
        let c = match v {
            Values::Str(v) => Column::new(name, v),
            Values::F64(v) => Column::new(name, v),
            Values::Bool(v) => Column::new(name, v),
            Values::Timestamp(v) => Column::new(name, v)
                .cast(&DataType::Datetime(
                    TimeUnit::Microseconds,
                    Some(TimeZone::UTC),
                ))
                .map_err(fail)?,
            Values::Date(v) => Column::new(name, v).cast(&DataType::Date).map_err(fail)?,
        };
        cols.push(c);
    }
    let mut df = DataFrame::new_infer_height(cols).map_err(fail)?;
    let mut bytes = Vec::new();
    ParquetWriter::new(&mut bytes)
        .finish(&mut df)
        .map_err(fail)?;
    // The temporary goes to the output root's staging directory (`<out>/drift/x.parquet`).
    let staging = path
        .parent()
        .and_then(Path::parent)
        .unwrap_or(Path::new("."))
        .join(robocal::tables::parquet::STAGING_DIR);
    robocal::tables::parquet::write_bytes_staged(path, &staging, &bytes).map_err(|e| Error::Write {
        path: PathBuf::from(path),
        message: e.to_string(),
    })
}
