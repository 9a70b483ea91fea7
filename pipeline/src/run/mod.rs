//! The runner: every session of the archive through the stage graph, sessions in parallel,
//! each session's tables written as soon as it is done.
//!
//! Per session: hash its files; skip it when its files, the graph's params and robocal's
//! version are unchanged since its last success; read it (the strict reader); run the nodes in
//! order, each with its inputs (a node whose required input is absent does not run); turn the
//! outputs the config names into table rows; write them, then the session's state. The first
//! failing stage becomes a `failures` row and ends the session's run; what the stages before it
//! produced still stands (a calibration whose sphere fit failed is written with status
//! `partial`). Nothing one session does reaches another. The archive is only ever read.

pub mod discover;
pub mod lock;
pub mod state;

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

use rayon::prelude::*;
use robocal_core::session::{Session, Timestamp};
use robocal_stages::vocab::{Calibration, PortType};

use crate::config::Loaded;
use crate::dag::Plan;
use crate::error::{Error, Result};
use crate::exec::{self, Failure, execute};
use crate::tables::{self, Provenance};
use discover::{Found, Shard};
use state::SessionState;

/// What a run may change from its config.
#[derive(Debug, Clone, Default)]
pub struct Options {
    pub archive: Option<PathBuf>,
    pub out: Option<PathBuf>,
    /// Reprocess every selected session.
    pub force: bool,
    /// Only sessions whose id or archive path matches this glob.
    pub sessions: Option<String>,
    /// List what would run, write nothing.
    pub dry_run: bool,
    pub shard: Option<Shard>,
    /// Wait for another run's lock instead of refusing.
    pub wait: bool,
    /// Draw a progress bar (on a terminal).
    pub progress: bool,
}

/// What became of one session.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    Processed,
    Skipped,
    /// Some stage failed; the number of failures rows.
    Failed(usize),
}

/// The end of a run.
#[derive(Debug, Clone)]
pub struct Summary {
    pub run_id: String,
    pub archive: PathBuf,
    pub out: PathBuf,
    pub seen: usize,
    pub selected: usize,
    pub processed: usize,
    pub skipped: usize,
    pub failed: usize,
    /// Per node: total seconds over the sessions processed.
    pub stage_seconds: BTreeMap<String, f64>,
    /// Sessions and their outcome, in archive order.
    pub sessions: Vec<(String, Outcome)>,
    pub seconds: f64,
}

/// BLAKE3 of the graph and the tables (what a session's results depend on; the archive and
/// output paths do not count).
pub fn config_hash(loaded: &Loaded) -> String {
    let c = &loaded.config;
    let graph = serde_json::json!({
        "stages": c.stages.iter().map(|n| serde_json::json!({
            "id": n.id, "kind": n.kind, "inputs": n.inputs, "params": n.params,
        })).collect::<Vec<_>>(),
        // Every table a node writes, in the registry's order, null where not written: the
        // hash of a config is the same whatever order its `tables:` lists them in.
        "tables": crate::tables::TABLES
            .iter()
            .filter(|t| matches!(t.source, crate::tables::Source::Node { .. }))
            .map(|t| (t.name.to_string(), serde_json::json!(c.tables.get(t.name))))
            .collect::<serde_json::Map<_, _>>(),
    });
    blake3::hash(graph.to_string().as_bytes()).to_hex()[..16].to_string()
}

/// The absolute path with symbolic links resolved, for a path that may not exist yet: its
/// deepest existing ancestor canonicalised, the rest appended.
fn real_path(p: &Path) -> Option<PathBuf> {
    let abs = std::path::absolute(p).ok()?;
    let mut rest = Vec::new();
    let mut cur = abs.as_path();
    loop {
        if let Ok(c) = std::fs::canonicalize(cur) {
            return Some(rest.iter().rev().fold(c, |acc, part| acc.join(part)));
        }
        rest.push(cur.file_name()?.to_os_string());
        cur = cur.parent()?;
    }
}

fn resolve(base: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

struct RunCtx<'a> {
    plan: &'a Plan,
    out: PathBuf,
    config_hash: String,
    skip_unchanged: bool,
    force: bool,
    run_date: String,
}

/// One session's result, before it is counted.
struct Done {
    outcome: Outcome,
    stage_seconds: Vec<(String, f64)>,
}

/// Runs the graph over the archive. `Err` only when the run itself cannot proceed (archive
/// unreadable, output locked or unwritable); a session's failure is an outcome.
pub fn run(loaded: &Loaded, plan: &Plan, opts: &Options) -> Result<Summary> {
    let started = Instant::now();
    let started_at = SystemTime::now();
    let base = loaded.base_dir();
    let archive = opts
        .archive
        .clone()
        .unwrap_or_else(|| resolve(&base, &loaded.config.archive));
    let out = opts
        .out
        .clone()
        .unwrap_or_else(|| resolve(&base, &loaded.config.out));
    let found = discover::sessions(&archive)?;
    if let (Some(a), Some(o)) = (real_path(&archive), real_path(&out))
        && o.starts_with(&a)
    {
        return Err(Error::Invalid(format!(
            "{}: the output lies inside the archive {}, which robocal never writes",
            out.display(),
            archive.display()
        )));
    }
    let selected: Vec<(Found, String)> = found
        .iter()
        .map(|f| (f.clone(), session_id_of(f)))
        .filter(|(f, id)| {
            opts.sessions
                .as_deref()
                .is_none_or(|g| discover::glob_match(g, id) || discover::glob_match(g, &f.rel))
        })
        .filter(|(_, id)| opts.shard.is_none_or(|s| s.takes(id)))
        .collect();
    let ctx = RunCtx {
        plan,
        out: out.clone(),
        config_hash: config_hash(loaded),
        skip_unchanged: loaded.config.incremental.skip_unchanged,
        force: opts.force,
        run_date: Timestamp::from_unix(unix_seconds(started_at)).utc_date(),
    };
    let mut summary = Summary {
        run_id: run_id(started_at, opts.shard),
        archive: archive.clone(),
        out: out.clone(),
        seen: found.len(),
        selected: selected.len(),
        processed: 0,
        skipped: 0,
        failed: 0,
        stage_seconds: BTreeMap::new(),
        sessions: Vec::new(),
        seconds: 0.0,
    };
    if opts.dry_run {
        for (f, id) in &selected {
            let prev = state::read(&state::path(&out, &f.rel));
            let unchanged = state::hash_session(&f.dir, prev.as_ref())
                .ok()
                .is_some_and(|(_, h)| is_unchanged(&ctx, prev.as_ref(), &h));
            let outcome = if unchanged {
                Outcome::Skipped
            } else {
                Outcome::Processed
            };
            summary.sessions.push((id.clone(), outcome));
        }
        summary.seconds = started.elapsed().as_secs_f64();
        return Ok(summary);
    }
    let _lock = lock::acquire(&out, opts.shard, opts.wait)?;
    if opts.shard.is_none() {
        // Holding the output alone: temporaries of a killed run can go (a shard leaves them,
        // as another shard may be writing its own).
        sweep_temporaries(&out);
        let _ = std::fs::remove_dir_all(out.join(tables::parquet::STAGING_DIR));
    }
    let threads = loaded.config.parallelism.threads;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Invalid(format!("cannot start {threads} threads: {e}")))?;
    let bar = (opts.progress && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(selected.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} sessions {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let results: Vec<Done> = pool.install(|| {
        selected
            .par_iter()
            .map(|(f, id)| {
                let t0 = Instant::now();
                let done = process(&ctx, f, id);
                match &bar {
                    Some(b) => {
                        b.set_message(id.clone());
                        b.inc(1);
                    }
                    // Unchanged sessions are the bulk of a nightly run: not worth a line each.
                    None if done.outcome == Outcome::Skipped => {
                        tracing::debug!(session = %id, "unchanged, skipped")
                    }
                    None => tracing::info!(
                        session = %id,
                        outcome = ?done.outcome,
                        seconds = format!("{:.2}", t0.elapsed().as_secs_f64()),
                        "session"
                    ),
                }
                done
            })
            .collect()
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    for ((_, id), d) in selected.iter().zip(results) {
        match d.outcome {
            Outcome::Processed => summary.processed += 1,
            Outcome::Skipped => summary.skipped += 1,
            Outcome::Failed(_) => {
                summary.processed += 1;
                summary.failed += 1;
            }
        }
        for (stage, s) in d.stage_seconds {
            *summary.stage_seconds.entry(stage).or_default() += s;
        }
        summary.sessions.push((id.clone(), d.outcome));
    }
    summary.seconds = started.elapsed().as_secs_f64();
    write_run(loaded, &summary, &ctx, started_at, opts.shard)?;
    Ok(summary)
}

/// Removes the hidden `.<name>.tmp-<pid>` files a killed run left behind beside state files
/// (and beside tables, from robocal 0.2.0 and older).
fn sweep_temporaries(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        match e.file_type() {
            Ok(t) if t.is_dir() => sweep_temporaries(&path),
            Ok(t) if t.is_file() => {
                let name = e.file_name();
                let name = name.to_string_lossy();
                if name.starts_with('.') && name.contains(".tmp-") {
                    let _ = std::fs::remove_file(&path);
                }
            }
            _ => {}
        }
    }
}

fn unix_seconds(t: SystemTime) -> i64 {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_secs()).unwrap_or(i64::MAX))
}

fn unix_micros(t: SystemTime) -> i64 {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_micros()).unwrap_or(i64::MAX))
}

fn run_id(started: SystemTime, shard: Option<Shard>) -> String {
    state::key(&format!(
        "{}-{}-{}",
        unix_micros(started),
        std::process::id(),
        shard.map(|s| s.to_string()).unwrap_or_default()
    ))
}

/// The session's id from its session.yaml, or its directory name when that cannot be read
/// (the reader will say why, in a failures row).
fn session_id_of(f: &Found) -> String {
    let dir_name = || {
        f.dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| f.rel.clone())
    };
    let Ok(text) = std::fs::read_to_string(f.dir.join("session.yaml")) else {
        return dir_name();
    };
    use robocal_core::session::yaml::{Value as Yaml, parse};
    let id = match parse(&text) {
        Ok(Some(root)) => match root.value {
            Yaml::Map(entries) => entries
                .into_iter()
                .find_map(|(k, v)| match (k.value, v.value) {
                    (Yaml::Scalar { text: k, .. }, Yaml::Scalar { text: v, .. })
                        if k == "session_id" && !v.is_empty() =>
                    {
                        Some(v)
                    }
                    _ => None,
                }),
            _ => None,
        },
        _ => None,
    };
    id.unwrap_or_else(dir_name)
}

fn is_unchanged(ctx: &RunCtx<'_>, prev: Option<&SessionState>, input_hash: &str) -> bool {
    !ctx.force
        && ctx.skip_unchanged
        && prev.is_some_and(|p| {
            p.status == "ok"
                && p.input_hash == input_hash
                && p.config_hash == ctx.config_hash
                && p.robocal_version == env!("CARGO_PKG_VERSION")
        })
}

/// One session: its files hashed (and skipped when unchanged), read, run through the graph,
/// its tables written, then its state.
fn process(ctx: &RunCtx<'_>, f: &Found, id: &str) -> Done {
    let state_path = state::path(&ctx.out, &f.rel);
    let prev = state::read(&state_path);
    let mut failures: Vec<Failure> = Vec::new();
    let (files, input_hash) = match state::hash_session(&f.dir, prev.as_ref()) {
        Ok(h) => h,
        Err(e) => {
            failures.push(Failure {
                stage: "read".into(),
                error: e.to_string(),
                file: match &e {
                    Error::Io { path, .. } => Some(path.display().to_string()),
                    _ => None,
                },
                pose: None,
            });
            (Vec::new(), String::new())
        }
    };
    if failures.is_empty() && is_unchanged(ctx, prev.as_ref(), &input_hash) {
        return Done {
            outcome: Outcome::Skipped,
            stage_seconds: Vec::new(),
        };
    }
    let provenance = Provenance {
        config_hash: &ctx.config_hash,
        input_hash: &input_hash,
    };
    let session = if failures.is_empty() {
        match Session::read(&f.dir) {
            Ok(s) => Some(s),
            Err(e) => {
                failures.push(Failure {
                    stage: "read".into(),
                    error: e.to_string(),
                    file: e.file().map(|p| p.display().to_string()),
                    pose: None,
                });
                None
            }
        }
    } else {
        None
    };
    let mut stage_seconds = Vec::new();
    let mut rows: BTreeMap<&'static str, Vec<tables::Row>> = BTreeMap::new();
    // The poses the session calibrated without: rows of `failures`, not failures of the session.
    let mut left_out: Vec<Failure> = Vec::new();
    if let Some(session) = &session {
        let outcome = execute(ctx.plan, session);
        failures.extend(outcome.failures.iter().cloned());
        left_out = ["calibrations", "poses"]
            .iter()
            .find_map(|t| outcome.table_value(ctx.plan, t))
            .and_then(Calibration::from_value)
            .map(Failure::of_poses)
            .unwrap_or_default();
        stage_seconds = outcome.seconds.clone();
        let rctx = tables::RowCtx {
            meta: &session.meta,
            status: if failures.is_empty() { "ok" } else { "partial" },
            provenance: &provenance,
        };
        match node_rows(ctx.plan, &outcome, &rctx) {
            Ok(r) => rows = r,
            Err(e) => failures.push(Failure {
                stage: "tables".into(),
                error: e.to_string(),
                file: None,
                pose: None,
            }),
        }
    }
    let meta = session.as_ref().map(|s| &s.meta);
    if !failures.is_empty() || !left_out.is_empty() {
        let sid = meta.map_or(id, |m| m.session_id.as_str());
        let all: Vec<Failure> = failures.iter().chain(&left_out).cloned().collect();
        rows.insert(
            tables::failures::TABLE.name,
            tables::failures::rows(sid, meta, &f.dir.display().to_string(), &all, &provenance),
        );
    }
    let date = meta.map_or_else(|| ctx.run_date.clone(), |m| m.recorded_at.utc_date());
    let outputs = match write_tables(ctx, f, &date, &rows) {
        Ok(o) => o,
        Err(e) => {
            // The session's previous state stands (or none): the next run redoes it.
            tracing::error!(session = %id, error = %e, "cannot write the session's tables");
            return Done {
                outcome: Outcome::Failed(failures.len() + 1),
                stage_seconds,
            };
        }
    };
    // Files of the previous run this one did not rewrite (a table no longer produced, or a
    // session whose date moved) go, so that a rerun replaces and never duplicates.
    if let Some(p) = &prev {
        for old in p.outputs.iter().filter(|o| !outputs.contains(o)) {
            let _ = std::fs::remove_file(ctx.out.join(old));
        }
    }
    let st = SessionState {
        format: state::FORMAT.into(),
        rel: f.rel.clone(),
        session_id: meta.map_or(id.to_string(), |m| m.session_id.clone()),
        input_hash: input_hash.clone(),
        config_hash: ctx.config_hash.clone(),
        robocal_version: env!("CARGO_PKG_VERSION").into(),
        status: if failures.is_empty() { "ok" } else { "failed" }.into(),
        files,
        outputs,
    };
    if let Err(e) = state::write(&state_path, &st) {
        tracing::error!(session = %id, error = %e, "cannot write the session's state");
    }
    Done {
        outcome: if failures.is_empty() {
            Outcome::Processed
        } else {
            Outcome::Failed(failures.len())
        },
        stage_seconds,
    }
}

/// The rows of every table the plan writes from a node output that the session produced.
fn node_rows(
    plan: &Plan,
    outcome: &exec::Outcome,
    rctx: &tables::RowCtx<'_>,
) -> Result<BTreeMap<&'static str, Vec<tables::Row>>> {
    let mut rows = BTreeMap::new();
    for table in tables::TABLES {
        if let (tables::Source::Node { rows: make, .. }, Some(v)) =
            (table.source, outcome.table_value(plan, table.name))
        {
            rows.insert(table.name, make(rctx, v)?);
        }
    }
    Ok(rows)
}

/// Writes a session's rows, each table's to its file in the session's date partition;
/// returns the files written (relative to the output root). Stops at the first that cannot
/// be written.
fn write_tables(
    ctx: &RunCtx<'_>,
    f: &Found,
    date: &str,
    rows: &BTreeMap<&'static str, Vec<tables::Row>>,
) -> Result<Vec<String>> {
    let key = state::key(&f.rel);
    let mut outputs = Vec::new();
    for table in tables::TABLES {
        let Some(rows) = rows.get(table.name).filter(|r| !r.is_empty()) else {
            continue;
        };
        let rel = format!("{}/date={date}/part-{key}.parquet", table.name);
        let batch = table.batch(rows)?;
        tables::parquet::write(
            &ctx.out.join(&rel),
            &ctx.out.join(tables::parquet::STAGING_DIR),
            &batch,
            &[
                ("robocal.version", env!("CARGO_PKG_VERSION").to_string()),
                ("robocal.config_hash", ctx.config_hash.clone()),
                ("robocal.table", table.name.to_string()),
                ("robocal.session", f.rel.clone()),
            ],
        )?;
        outputs.push(rel);
    }
    Ok(outputs)
}

fn write_run(
    loaded: &Loaded,
    s: &Summary,
    ctx: &RunCtx<'_>,
    started_at: SystemTime,
    shard: Option<Shard>,
) -> Result<()> {
    use tables::{Cell, Row};
    let mut row = Row::new();
    row.str("run_id", &s.run_id)
        .set("started_at", Cell::Timestamp(Some(unix_micros(started_at))))
        .set(
            "finished_at",
            Cell::Timestamp(Some(unix_micros(SystemTime::now()))),
        )
        .str("archive", &s.archive.display().to_string())
        .str("out", &s.out.display().to_string())
        .str("config_file", &loaded.file.display().to_string())
        .str("config_hash", &ctx.config_hash)
        .str("robocal_version", env!("CARGO_PKG_VERSION"))
        .set("shard", Cell::Str(shard.map(|s| s.to_string())))
        .count("sessions_seen", s.seen)
        .count("processed", s.processed)
        .count("skipped", s.skipped)
        .count("failed", s.failed)
        .set(
            "stage_seconds",
            tables::runs::stage_seconds(s.stage_seconds.iter().map(|(k, v)| (k.clone(), *v))),
        );
    let table = &tables::runs::TABLE;
    let batch = table.batch(&[row])?;
    tables::parquet::write(
        &ctx.out.join(format!(
            "{}/date={}/part-{}.parquet",
            table.name, ctx.run_date, s.run_id
        )),
        &ctx.out.join(tables::parquet::STAGING_DIR),
        &batch,
        &[
            ("robocal.version", env!("CARGO_PKG_VERSION").to_string()),
            ("robocal.config_hash", ctx.config_hash.clone()),
            ("robocal.table", table.name.to_string()),
        ],
    )
}
