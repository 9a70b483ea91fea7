//! An external stage for robocal (protocol robocal-external/1, docs/external-stages.md).
//!
//! Reads the scan's point cloud as an Arrow IPC stream on stdin and writes the points it keeps
//! to stdout: here, those at least `MIN_Z_MM` above the table (base z, mm), given as the first
//! argument. It is what a user's own filter looks like, written against the `arrow` crate so
//! that it needs nothing outside the repository; the acceptance tests build and run it.

use std::io::{Read, Write};
use std::process::ExitCode;

use arrow::array::{Array, BooleanArray, Float64Array};
use arrow::compute::filter_record_batch;
use arrow::ipc::reader::StreamReader;
use arrow::ipc::writer::StreamWriter;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(why) => {
            eprintln!("clip-below-table: {why}");
            ExitCode::from(2)
        }
    }
}

fn run() -> Result<(), String> {
    let min_z_mm: f64 = std::env::args()
        .nth(1)
        .ok_or("usage: clip-below-table MIN_Z_MM")?
        .parse()
        .map_err(|e| format!("MIN_Z_MM: {e}"))?;
    let mut input = Vec::new();
    std::io::stdin()
        .read_to_end(&mut input)
        .map_err(|e| format!("stdin: {e}"))?;
    let reader = StreamReader::try_new(input.as_slice(), None).map_err(|e| e.to_string())?;
    let schema = reader.schema();
    if schema
        .metadata()
        .get("robocal.protocol")
        .map(String::as_str)
        != Some("robocal-external/1")
    {
        return Err("not a robocal-external/1 stream".into());
    }
    let keep: Vec<usize> = ["frame", "point", "x_mm", "y_mm", "z_mm"]
        .iter()
        .map(|name| schema.index_of(name).map_err(|e| e.to_string()))
        .collect::<Result<_, _>>()?;
    let out_schema = schema.project(&keep).map_err(|e| e.to_string())?;
    let mut stdout = std::io::stdout().lock();
    let mut writer = StreamWriter::try_new(&mut stdout, &out_schema).map_err(|e| e.to_string())?;
    let (mut kept, mut total) = (0, 0);
    for batch in reader {
        let batch = batch.map_err(|e| e.to_string())?;
        let z = batch
            .column_by_name("z_mm")
            .and_then(|c| c.as_any().downcast_ref::<Float64Array>())
            .ok_or("`z_mm` is not a float64 column")?;
        let mask: BooleanArray = z.iter().map(|z| z.map(|z| z >= min_z_mm)).collect();
        let out = filter_record_batch(&batch, &mask)
            .and_then(|b| b.project(&keep))
            .map_err(|e| e.to_string())?;
        total += batch.num_rows();
        kept += out.num_rows();
        writer.write(&out).map_err(|e| e.to_string())?;
    }
    writer.finish().map_err(|e| e.to_string())?;
    drop(writer);
    stdout.flush().map_err(|e| e.to_string())?;
    eprintln!("kept {kept} of {total} points");
    Ok(())
}
