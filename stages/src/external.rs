//! Stage `external`: a user's own command as a node, without recompiling robocal. Protocol
//! `robocal-external/1` (docs/external-stages.md):
//!
//! - robocal starts `params.command` (argv, no shell) in the session's directory, with
//!   `ROBOCAL_SESSION_ID` and `ROBOCAL_SESSION_DIR` set;
//! - it writes the input point cloud to the command's stdin as one Arrow IPC stream: columns
//!   `frame: int64, point: int64, x_mm, y_mm, z_mm, u_px, v_px: float64` (base frame, mm; the
//!   stripe pixel), schema metadata `robocal.protocol`, `robocal.session_id`;
//! - the command writes one Arrow IPC stream to stdout with at least `frame, point, x_mm,
//!   y_mm, z_mm`: the points it keeps, each named by its input `(frame, point)`, coordinates
//!   possibly changed (a filter, a correction);
//! - exit status 0 is success; anything else, a timeout, or a stream that does not follow the
//!   protocol fails the node, with the command's last stderr lines in the message.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use arrow::array::{Array, Float64Array, Int64Array, RecordBatch};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::ipc::reader::StreamReader;
use arrow::ipc::writer::StreamWriter;
use nalgebra::Point3;

use crate::stage::{Ctx, ParamsError, Stage};
use crate::vocab::PointCloud;
use crate::{Error, Result};

/// The protocol's name, in the input stream's metadata.
pub const PROTOCOL: &str = "robocal-external/1";

/// Parameters of `external`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "ExternalParams")]
pub struct Params {
    /// The program and its arguments (no shell). Relative programs are looked up on PATH.
    pub command: Vec<String>,
    /// The command is killed after this many seconds.
    pub timeout_s: f64,
    /// Extra environment variables for the command.
    pub env: BTreeMap<String, String>,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            command: Vec::new(),
            timeout_s: 300.0,
            env: BTreeMap::new(),
        }
    }
}

crate::inputs! {
    /// Input of `external`: the point cloud to hand to the command.
    pub struct Inputs<'a> {
        pub points: &'a PointCloud,
    }
}

crate::outputs! {
    /// Output of `external`: the points the command kept, as it wrote them.
    pub struct Outputs {
        pub points: PointCloud,
    }
}

/// Stage `external`.
pub struct External;

impl Stage for External {
    const KIND: &'static str = "external";
    const SUMMARY: &'static str = "a user's command on the point cloud, exchanging Arrow IPC streams on stdin/stdout (robocal-external/1)";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn check(p: &Params) -> std::result::Result<(), ParamsError> {
        if p.command.first().is_none_or(String::is_empty) {
            return Err(ParamsError::at(
                "command",
                "`command` must name the program to run (a list: program, then its arguments)",
            ));
        }
        if !(p.timeout_s > 0.0 && p.timeout_s.is_finite()) {
            return Err(ParamsError::at(
                "timeout_s",
                "`timeout_s` must be a positive number of seconds",
            ));
        }
        Ok(())
    }

    fn run(ctx: &Ctx<'_>, p: &Params, i: Inputs<'_>) -> Result<Outputs> {
        Ok(Outputs {
            points: run(p, i.points, &ctx.session.meta.session_id, &ctx.session.dir)?,
        })
    }
}

fn fail(p: &Params, reason: impl Into<String>) -> Error {
    Error::External {
        command: p.command.join(" "),
        reason: reason.into(),
    }
}

fn input_batch(p: &Params, cloud: &PointCloud, session_id: &str) -> Result<RecordBatch> {
    let mut cols: [Vec<f64>; 5] = Default::default();
    let (mut frame, mut point) = (Vec::new(), Vec::new());
    for f in &cloud.points {
        for (k, (p, q)) in f.base_mm.iter().zip(&f.pixels).enumerate() {
            frame.push(i64::try_from(f.frame).unwrap_or(i64::MAX));
            point.push(i64::try_from(k).unwrap_or(i64::MAX));
            for (c, v) in cols.iter_mut().zip([p.x, p.y, p.z, q.x, q.y]) {
                c.push(v);
            }
        }
    }
    let metadata: std::collections::HashMap<String, String> = [
        ("robocal.protocol".to_string(), PROTOCOL.to_string()),
        ("robocal.session_id".to_string(), session_id.to_string()),
    ]
    .into_iter()
    .collect();
    let mut fields = vec![
        Field::new("frame", DataType::Int64, false),
        Field::new("point", DataType::Int64, false),
    ];
    fields.extend(
        ["x_mm", "y_mm", "z_mm", "u_px", "v_px"]
            .iter()
            .map(|n| Field::new(*n, DataType::Float64, false)),
    );
    let schema = Arc::new(Schema::new(fields).with_metadata(metadata));
    let mut arrays: Vec<Arc<dyn Array>> = vec![
        Arc::new(Int64Array::from(frame)),
        Arc::new(Int64Array::from(point)),
    ];
    arrays.extend(
        cols.into_iter()
            .map(|c| Arc::new(Float64Array::from(c)) as Arc<dyn Array>),
    );
    RecordBatch::try_new(schema, arrays)
        .map_err(|e| fail(p, format!("cannot build the input stream: {e}")))
}

/// Runs the command on a cloud.
pub fn run(
    p: &Params,
    cloud: &PointCloud,
    session_id: &str,
    session_dir: &std::path::Path,
) -> Result<PointCloud> {
    let batch = input_batch(p, cloud, session_id)?;
    let mut stdin_bytes = Vec::new();
    {
        let mut w = StreamWriter::try_new(&mut stdin_bytes, &batch.schema())
            .and_then(|mut w| w.write(&batch).and_then(|()| w.finish()).map(|()| w));
        if let Err(e) = w.as_mut() {
            return Err(fail(p, format!("cannot encode the input stream: {e}")));
        }
    }
    let mut child = Command::new(&p.command[0])
        .args(&p.command[1..])
        .current_dir(session_dir)
        .env("ROBOCAL_SESSION_ID", session_id)
        .env("ROBOCAL_SESSION_DIR", session_dir)
        .envs(&p.env)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| fail(p, format!("cannot start: {e}")))?;
    let (Some(mut stdin), Some(mut stdout), Some(mut stderr)) =
        (child.stdin.take(), child.stdout.take(), child.stderr.take())
    else {
        let _ = child.kill();
        return Err(fail(p, "no pipes to the command"));
    };
    let writer = std::thread::spawn(move || {
        // A command that exits without reading is its own error, reported by its status.
        let _ = stdin.write_all(&stdin_bytes);
    });
    let reader = std::thread::spawn(move || {
        let mut out = Vec::new();
        let _ = stdout.read_to_end(&mut out);
        out
    });
    let errors = std::thread::spawn(move || {
        let mut err = Vec::new();
        let _ = stderr.read_to_end(&mut err);
        err
    });
    let deadline = Instant::now() + Duration::from_secs_f64(p.timeout_s);
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if Instant::now() >= deadline => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(fail(
                    p,
                    format!("killed after {} s (timeout_s)", p.timeout_s),
                ));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(5)),
            Err(e) => return Err(fail(p, format!("cannot wait for it: {e}"))),
        }
    };
    let _ = writer.join();
    let out = reader.join().unwrap_or_default();
    let err = errors.join().unwrap_or_default();
    let tail = || {
        let text = String::from_utf8_lossy(&err);
        let lines: Vec<&str> = text.lines().rev().take(5).collect();
        if lines.is_empty() {
            String::new()
        } else {
            format!(
                "; its stderr ends: {}",
                lines.into_iter().rev().collect::<Vec<_>>().join(" | ")
            )
        }
    };
    if !status.success() {
        return Err(fail(p, format!("exited with {status}{}", tail())));
    }
    let kept = read_output(&out).map_err(|m| fail(p, format!("{m}{}", tail())))?;
    rebuild(cloud, &kept).map_err(|m| fail(p, m))
}

/// (frame, point) → new position.
type Kept = BTreeMap<(usize, usize), Point3<f64>>;

fn read_output(bytes: &[u8]) -> std::result::Result<Kept, String> {
    let reader = StreamReader::try_new(bytes, None)
        .map_err(|e| format!("its stdout is not an Arrow IPC stream ({e})"))?;
    let mut kept = Kept::new();
    for batch in reader {
        let batch = batch.map_err(|e| format!("its output stream is broken ({e})"))?;
        let int = |name: &str| -> std::result::Result<Int64Array, String> {
            batch
                .column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Int64Array>().cloned())
                .ok_or_else(|| format!("its output has no int64 column `{name}`"))
        };
        let float = |name: &str| -> std::result::Result<Float64Array, String> {
            batch
                .column_by_name(name)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>().cloned())
                .ok_or_else(|| format!("its output has no float64 column `{name}`"))
        };
        let (f, k) = (int("frame")?, int("point")?);
        let (x, y, z) = (float("x_mm")?, float("y_mm")?, float("z_mm")?);
        for i in 0..batch.num_rows() {
            let nulls = [
                f.is_null(i),
                k.is_null(i),
                x.is_null(i),
                y.is_null(i),
                z.is_null(i),
            ];
            if nulls.iter().any(|n| *n) {
                return Err(format!("its output row {i} has a null"));
            }
            let p = Point3::new(x.value(i), y.value(i), z.value(i));
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                return Err(format!("its output row {i} is not finite"));
            }
            let key = (
                usize::try_from(f.value(i)).map_err(|_| format!("row {i}: negative frame"))?,
                usize::try_from(k.value(i)).map_err(|_| format!("row {i}: negative point"))?,
            );
            if kept.insert(key, p).is_some() {
                return Err(format!(
                    "its output names frame {} point {} twice",
                    key.0, key.1
                ));
            }
        }
    }
    Ok(kept)
}

fn rebuild(cloud: &PointCloud, kept: &Kept) -> std::result::Result<PointCloud, String> {
    let mut out = cloud.clone();
    let mut used = 0usize;
    for f in &mut out.points {
        let frame = f.frame;
        // The kept points, as the external stage gives them, in the frame's order.
        let positions: Vec<_> = (0..f.pixels.len())
            .filter_map(|k| kept.get(&(frame, k)).copied())
            .collect();
        f.retain_by(|k, _| kept.contains_key(&(frame, k)));
        used += positions.len();
        f.base_mm = positions;
    }
    if used != kept.len() {
        return Err(format!(
            "its output names {} points that were not in its input",
            kept.len() - used
        ));
    }
    out.points.retain(|f| !f.base_mm.is_empty());
    Ok(out)
}
