//! A pipeline configuration (`robocal-pipeline/1`): the archive, the output root, the stage
//! graph, the tables and how to run it.
//!
//! ```yaml
//! # yaml-language-server: $schema=robocal-pipeline.schema.json
//! format: robocal-pipeline/1
//! archive: ${ROBOCAL_ARCHIVE:-../demo}   # relative paths: from this file's directory
//! out: ${ROBOCAL_OUT:-../out}
//! stages:
//!   - {id: board, kind: decode, inputs: {path: session.board_images}}
//!   - {id: detect, kind: circles, inputs: {image: board.image}, params: {threshold: 0.2}}
//! tables:
//!   calibrations: refine.calibration
//! ```
//!
//! Loading collects every problem at once, each with its line and column ([`load`]); the
//! graph itself is checked by [`crate::dag::plan`].

// Reads files: no indexing that can panic on what they hold.
#![deny(clippy::indexing_slicing)]

pub mod drift;
pub mod yaml;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use robocal_core::session::yaml::Node;
use robocal_core::{Diagnostic, Diagnostics};
use robocal_stages::stage::PathStep;
use schemars::JsonSchema;
use serde::Deserialize;

/// The format string of a configuration.
pub const FORMAT: &str = "robocal-pipeline/1";

/// A pipeline configuration. `N` is a node as read: [`NodeSpec`], or a raw value while
/// loading (so that one bad node does not hide the others).
#[derive(Debug, Clone, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Config<N = NodeSpec> {
    /// Always `robocal-pipeline/1`.
    pub format: String,
    /// The archive of recorded sessions (only ever read). Relative to this file's directory.
    pub archive: PathBuf,
    /// The output root: tables, state, lock. Relative to this file's directory.
    pub out: PathBuf,
    /// The stage graph, run once per session.
    pub stages: Vec<N>,
    /// Which node output each table is written from.
    #[serde(default)]
    pub tables: Tables,
    #[serde(default)]
    pub parallelism: Parallelism,
    #[serde(default)]
    pub incremental: Incremental,
    /// Drift analysis over the tables (`robocal drift`); absent: not run after `robocal run`,
    /// and `robocal drift` uses the defaults.
    #[serde(default)]
    pub drift: Option<drift::Drift>,
}

/// One node of the stage graph.
#[derive(Debug, Clone, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    /// The node's name, unique in the graph (letters, digits, `_`, `-`).
    pub id: String,
    /// The stage kind (`robocal explain` and `robocal validate` list them).
    pub kind: String,
    /// Each input port of the kind, from `node.port` (or `session.port`).
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
    /// The kind's parameters; every one has a default.
    #[serde(default)]
    pub params: serde_json::Value,
}

/// The per-session tables and the node output each is written from (`node.port`), by table
/// name ([`crate::tables::TABLES`]). A table left out is not written; `failures` and `runs` are
/// always written. An unknown table is a config error that lists the known ones.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct Tables(pub BTreeMap<String, String>);

impl Tables {
    /// The node output of `table`, if the config writes it.
    pub fn get(&self, table: &str) -> Option<&str> {
        self.0.get(table).map(String::as_str)
    }
}

/// The schema of `tables:`: one optional key per table a node output is written to.
impl JsonSchema for Tables {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "Tables".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        let properties: serde_json::Map<String, serde_json::Value> = crate::tables::TABLES
            .iter()
            .filter_map(|t| match t.source {
                crate::tables::Source::Node { ty, .. } => Some((
                    t.name.to_string(),
                    serde_json::json!({
                        "description": format!("A `{ty}` output (`node.port`): {}.", t.row),
                        "type": "string",
                    }),
                )),
                crate::tables::Source::Runner => None,
            })
            .collect();
        schemars::json_schema!({
            "description": "Which node output each table is written from; a table left out is not written (`failures` and `runs` always are).",
            "type": "object",
            "properties": properties,
            "additionalProperties": false,
        })
    }
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Parallelism {
    /// Sessions processed at once and threads in all; 0: one per core.
    pub threads: usize,
}

#[derive(Debug, Clone, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Incremental {
    /// Skip a session whose files, stage params and robocal version are unchanged since its
    /// last success (`--force` overrides).
    pub skip_unchanged: bool,
}

impl Default for Incremental {
    fn default() -> Self {
        Self {
            skip_unchanged: true,
        }
    }
}

/// A configuration as loaded: the config, its file, and its YAML tree (for positions).
#[derive(Debug, Clone)]
pub struct Loaded {
    pub file: PathBuf,
    pub config: Config,
    pub root: Node,
}

impl Loaded {
    /// A diagnostic at a path of the document.
    pub fn at(&self, path: &[PathStep], message: impl Into<String>) -> Diagnostic {
        let n = yaml::locate(&self.root, path);
        Diagnostic::at(&self.file, n.line, n.column, message)
    }

    /// The output root, `out:` taken from the config's directory.
    pub fn out_dir(&self) -> PathBuf {
        let out = &self.config.out;
        if out.is_absolute() {
            out.clone()
        } else {
            self.base_dir().join(out)
        }
    }

    /// Where relative paths of the config are taken from.
    pub fn base_dir(&self) -> PathBuf {
        self.file
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default()
    }
}

/// Reads a configuration, with the process environment for `${VAR}`.
pub fn load(file: &Path) -> Result<Loaded, Diagnostics> {
    load_with(file, &|name| std::env::var(name).ok())
}

/// Reads a configuration; every problem in the file at once.
pub fn load_with(file: &Path, env: &dyn Fn(&str) -> Option<String>) -> Result<Loaded, Diagnostics> {
    let text = std::fs::read_to_string(file)
        .map_err(|e| Diagnostics(vec![Diagnostic::file(file, format!("cannot read: {e}"))]))?;
    load_text(file, &text, env)
}

/// Reads a configuration from its text; `file` names it in messages and is where relative
/// paths are taken from.
pub fn load_text(
    file: &Path,
    text: &str,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<Loaded, Diagnostics> {
    let mut diags = Vec::new();
    let Some(mut root) = robocal_core::session::yaml::parse_file(file, text, &mut diags) else {
        return Err(Diagnostics(diags));
    };
    let mut problems = Vec::new();
    yaml::interpolate(&mut root, env, &mut problems);
    diags.extend(
        problems
            .into_iter()
            .map(|(l, c, m)| Diagnostic::at(file, l, c, m)),
    );
    let mut value = yaml::to_json(&root);
    let at = |path: &[PathStep], message: String| {
        let n = yaml::locate(&root, path);
        Diagnostic::at(file, n.line, n.column, message)
    };
    // The top level, with the nodes left raw.
    let top: Option<Config<serde_json::Value>> =
        deserialize_all(&mut value, &[], &root, file, &mut diags);
    let raw_nodes: Vec<serde_json::Value> = match &top {
        Some(c) => c.stages.clone(),
        None => match value.get("stages") {
            Some(serde_json::Value::Array(a)) => a.clone(),
            _ => Vec::new(),
        },
    };
    let mut nodes = Vec::new();
    for (i, raw) in raw_nodes.into_iter().enumerate() {
        let mut raw = raw;
        let prefix = [PathStep::Key("stages".into()), PathStep::Index(i)];
        if let Some(n) = deserialize_all::<NodeSpec>(&mut raw, &prefix, &root, file, &mut diags) {
            nodes.push(n);
        }
    }
    if let Some(c) = &top
        && c.format != FORMAT
    {
        diags.push(at(
            &[PathStep::Key("format".into())],
            format!("`format` must be `{FORMAT}`, found `{}`", c.format),
        ));
    }
    if let Some(d) = top.as_ref().and_then(|c| c.drift.as_ref()) {
        diags.extend(drift::check(d, &root, file));
    }
    match top {
        Some(c) if diags.is_empty() => Ok(Loaded {
            file: file.to_path_buf(),
            config: Config {
                format: c.format,
                archive: c.archive,
                out: c.out,
                stages: nodes,
                tables: c.tables,
                parallelism: c.parallelism,
                incremental: c.incremental,
                drift: c.drift,
            },
            root,
        }),
        _ => Err(Diagnostics(diags)),
    }
}

/// Deserializes `value` (found at `prefix` in the document), reporting every unknown key and
/// then the first other error, each at its place.
fn deserialize_all<T: serde::de::DeserializeOwned>(
    value: &mut serde_json::Value,
    prefix: &[PathStep],
    root: &Node,
    file: &Path,
    diags: &mut Vec<Diagnostic>,
) -> Option<T> {
    loop {
        let e = match serde_path_to_error::deserialize::<_, T>(&*value) {
            Ok(t) => return Some(t),
            Err(e) => e,
        };
        let mut path: Vec<PathStep> = prefix.to_vec();
        path.extend(e.path().iter().filter_map(|s| match s {
            serde_path_to_error::Segment::Seq { index } => Some(PathStep::Index(*index)),
            serde_path_to_error::Segment::Map { key } => Some(PathStep::Key(key.clone())),
            _ => None,
        }));
        let message = e.into_inner().to_string();
        let unknown = message
            .strip_prefix("unknown field `")
            .and_then(|r| r.split_once('`'))
            .map(|(k, _)| k.to_string());
        if let Some(key) = unknown {
            // The path may end at the key itself or at its mapping.
            if path.last() == Some(&PathStep::Key(key.clone())) {
                path.pop();
            }
            let node = yaml::locate_key(root, &path, &key).unwrap_or(yaml::locate(root, &path));
            let whole = yaml::path_text(&path);
            let expected = message
                .split_once(", expected ")
                .map(|(_, x)| format!("; expected {x}"))
                .unwrap_or_default();
            diags.push(Diagnostic::at(
                file,
                node.line,
                node.column,
                format!(
                    "unknown key `{}`{expected}",
                    if whole.is_empty() {
                        key.clone()
                    } else {
                        format!("{whole}.{key}")
                    }
                ),
            ));
            if remove(value, path.get(prefix.len()..).unwrap_or_default(), &key) {
                continue;
            }
            return None;
        }
        let node = yaml::locate(root, &path);
        let whole = yaml::path_text(&path);
        diags.push(Diagnostic::at(
            file,
            node.line,
            node.column,
            if whole.is_empty() {
                message
            } else {
                format!("`{whole}`: {message}")
            },
        ));
        return None;
    }
}

fn remove(value: &mut serde_json::Value, path: &[PathStep], key: &str) -> bool {
    let mut v = value;
    for step in path {
        v = match (step, v) {
            (PathStep::Key(k), serde_json::Value::Object(m)) => match m.get_mut(k) {
                Some(x) => x,
                None => return false,
            },
            (PathStep::Index(i), serde_json::Value::Array(a)) => match a.get_mut(*i) {
                Some(x) => x,
                None => return false,
            },
            _ => return false,
        };
    }
    match v {
        serde_json::Value::Object(m) => m.remove(key).is_some(),
        _ => false,
    }
}

#[cfg(test)]
#[allow(clippy::indexing_slicing)]
mod tests {
    use super::*;

    fn load_text(text: &str) -> Result<Loaded, Vec<String>> {
        let dir = tempfile::tempdir().expect("tmp");
        let f = dir.path().join("c.yaml");
        std::fs::write(&f, text).expect("write");
        load_with(&f, &|_| None).map_err(|d| {
            d.0.iter()
                .map(|d| {
                    format!(
                        "{}:{}: {}",
                        d.line.unwrap_or(0),
                        d.column.unwrap_or(0),
                        d.message
                    )
                })
                .collect()
        })
    }

    #[test]
    fn every_unknown_key_and_the_node_errors_at_once() {
        let e = load_text(
            "format: robocal-pipeline/1\narchive: a\nout: o\nextra: 1\nstages:\n  - {id: a, kind: decode, parms: {}}\n  - id: b\n    colour: red\n    kind: 3\n    shade: dark\n",
        )
        .expect_err("invalid");
        assert_eq!(
            e,
            vec![
                "4:1: unknown key `extra`; expected one of `format`, `archive`, `out`, `stages`, `tables`, `parallelism`, `incremental`, `drift`",
                "6:27: unknown key `stages[0].parms`; expected one of `id`, `kind`, `inputs`, `params`",
                "8:5: unknown key `stages[1].colour`; expected one of `id`, `kind`, `inputs`, `params`",
                "10:5: unknown key `stages[1].shade`; expected one of `id`, `kind`, `inputs`, `params`",
                "9:11: `stages[1].kind`: invalid type: integer `3`, expected a string",
            ]
        );
    }

    #[test]
    fn drift_section_problems_at_their_place() {
        let e = load_text(
            "format: robocal-pipeline/1\narchive: a\nout: o\nstages: []\ndrift:\n  tolerances:\n    plane_tilt_deg: 0.02\n    ps_mm: -1\n  parameters: [fu_px, focal]\n  step: {window: 2, min_nights: 3}\n  sigma: 3\n",
        )
        .expect_err("invalid");
        assert_eq!(e.len(), 5, "{e:?}");
        assert!(
            e[0].starts_with("11:3: unknown key `drift.sigma`; expected one of `after_run`"),
            "{e:?}"
        );
        assert!(
            e[1].starts_with("7:5: unknown parameter `plane_tilt_deg` in `drift.tolerances`; known: fu_px, fv_px,"),
            "{e:?}"
        );
        assert_eq!(
            e[2],
            "8:12: `drift.tolerances.ps_mm` must be a positive number, found -1"
        );
        assert!(
            e[3].starts_with("9:23: unknown parameter `focal` in `drift.parameters`"),
            "{e:?}"
        );
        assert_eq!(
            e[4],
            "10:9: `drift.step` needs 2 <= min_nights <= window, found min_nights 3 and window 2"
        );
        let ok = load_text(
            "format: robocal-pipeline/1\narchive: a\nout: o\nstages: []\ndrift: {tolerances: {x_translation_distance_mm: 0.05}}\n",
        )
        .expect("valid");
        let d = ok.config.drift.expect("drift");
        assert!(d.after_run && d.plots);
        assert_eq!(
            (d.baseline.nights, d.step.window, d.coverage_factor),
            (5, 5, 2.0)
        );
    }

    #[test]
    fn format_and_environment() {
        let e = load_text("format: robocal-pipeline/2\narchive: ${NOPE}\nout: o\nstages: []\n")
            .expect_err("invalid");
        assert_eq!(e.len(), 2, "{e:?}");
        assert!(
            e[0].starts_with("2:10: environment variable `NOPE` is not set"),
            "{e:?}"
        );
        assert_eq!(
            e[1],
            "1:9: `format` must be `robocal-pipeline/1`, found `robocal-pipeline/2`"
        );
        let ok = load_text(
            "format: robocal-pipeline/1\narchive: ${NOPE:-/data/s}\nout: o\nstages: []\n",
        )
        .expect("valid");
        assert_eq!(ok.config.archive, PathBuf::from("/data/s"));
        assert!(ok.config.incremental.skip_unchanged);
    }
}
