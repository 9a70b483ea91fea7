//! `robocal schema`: the JSON Schema of a pipeline configuration, generated from the config
//! types and every registered stage kind's params, for editors (yaml-language-server); with
//! `--tables`, the output tables' column reference (docs/tables.md holds it).

use std::process::ExitCode;

use crate::config::Config;
use robocal_stages::registry::KINDS;
use serde_json::{Value, json};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Write the schema to this file instead of standard output.
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
    /// Print the tables' column reference (Markdown) instead.
    #[arg(long)]
    pub tables: bool,
}

/// The schema: the config's, with each node's `kind` limited to the registered kinds and its
/// `params` checked against that kind's params.
pub fn schema() -> Value {
    let mut g = schemars::SchemaGenerator::new(schemars::generate::SchemaSettings::draft2020_12());
    let params: Vec<(String, Value)> = KINDS
        .iter()
        .map(|k| (k.kind.to_string(), (k.schema)(&mut g).to_value()))
        .collect();
    let mut root = g.into_root_schema_for::<Config>().to_value();
    root["$id"] = json!("https://example.invalid/robocal/robocal-pipeline-1.schema.json");
    root["title"] = json!("robocal pipeline configuration (robocal-pipeline/1)");
    if let Some(node) = root.pointer_mut("/$defs/NodeSpec") {
        node["properties"]["kind"]["enum"] =
            json!(KINDS.iter().map(|k| k.kind).collect::<Vec<_>>());
        node["allOf"] = Value::Array(
            params
                .into_iter()
                .map(|(kind, p)| {
                    json!({
                        "if": {"properties": {"kind": {"const": kind}}, "required": ["kind"]},
                        "then": {"properties": {"params": p}},
                    })
                })
                .collect(),
        );
    }
    root
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    let text = if a.tables {
        crate::tables::reference_markdown()
    } else {
        serde_json::to_string_pretty(&schema())? + "\n"
    };
    match a.out {
        Some(p) => std::fs::write(&p, text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?,
        None => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}
