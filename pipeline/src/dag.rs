//! The stage graph of a configuration, resolved and checked: every kind known, every input
//! wired to an output of its type, no cycle, params that fit their kind. [`plan`] reports
//! every problem at once, each at its line and column; warnings (an output nobody reads) are
//! kept apart and never make a config invalid.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use robocal_stages::flow::SOURCE;
use robocal_stages::registry::{self, KINDS};
use robocal_stages::stage::{KindInfo, PathStep, Port};
use robocal_stages::{Diagnostic, Diagnostics};

use crate::config::Loaded;

/// The name of the implicit source node.
pub const SESSION: &str = "session";

/// Where an input comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// A port of the session ([`SOURCE`]).
    Session(usize),
    /// Output `port` of node `node`.
    Node { node: usize, port: usize },
}

/// A node, resolved.
#[derive(Debug, Clone)]
pub struct PlanNode {
    pub id: String,
    pub info: &'static KindInfo,
    pub params: serde_json::Value,
    /// One entry per input port of the kind; `None` for an optional input left out.
    pub inputs: Vec<Option<Source>>,
}

/// A checked graph: its nodes, an order that runs every node after its inputs, and the
/// tables' sources.
#[derive(Debug, Clone)]
pub struct Plan {
    pub nodes: Vec<PlanNode>,
    pub order: Vec<usize>,
    pub tables: Vec<(&'static str, Source)>,
    pub warnings: Vec<Diagnostic>,
}

/// Why a graph is invalid, and the warnings found on the way.
#[derive(Debug, Clone)]
pub struct Invalid {
    pub errors: Diagnostics,
    pub warnings: Vec<Diagnostic>,
}

impl Plan {
    /// How many node inputs read an output of node `k` (tables are not counted: they read
    /// session-level results, never a set of images).
    pub fn readers(&self, k: usize) -> usize {
        self.nodes
            .iter()
            .flat_map(|n| &n.inputs)
            .filter(|s| matches!(s, Some(Source::Node { node, .. }) if *node == k))
            .count()
    }

    /// The name `node.port` of a source.
    pub fn name(&self, s: Source) -> String {
        match s {
            Source::Session(p) => format!("{SESSION}.{}", SOURCE[p].name),
            Source::Node { node, port } => {
                let n = &self.nodes[node];
                format!("{}.{}", n.id, n.info.outputs[port].name)
            }
        }
    }

    fn port(&self, s: Source) -> &'static Port {
        match s {
            Source::Session(p) => &SOURCE[p],
            Source::Node { node, port } => &self.nodes[node].info.outputs[port],
        }
    }

    /// The source of a table, if the config writes it.
    pub fn table(&self, table: &str) -> Option<Source> {
        self.tables
            .iter()
            .find(|(t, _)| *t == table)
            .map(|(_, s)| *s)
    }
}

fn kinds_list() -> String {
    KINDS.iter().map(|k| k.kind).collect::<Vec<_>>().join(", ")
}

fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// Resolves and checks the graph of a loaded configuration.
pub fn plan(loaded: &Loaded) -> Result<Plan, Invalid> {
    let cfg = &loaded.config;
    let mut errors: Vec<Diagnostic> = Vec::new();
    let node_path = |i: usize| vec![PathStep::Key("stages".into()), PathStep::Index(i)];
    let field = |i: usize, f: &str| {
        let mut p = node_path(i);
        p.push(PathStep::Key(f.into()));
        p
    };
    // Ids and kinds.
    let mut index: BTreeMap<&str, usize> = BTreeMap::new();
    let mut infos: Vec<Option<&'static KindInfo>> = Vec::new();
    for (i, n) in cfg.stages.iter().enumerate() {
        if !valid_id(&n.id) || n.id == SESSION {
            errors.push(loaded.at(
                &field(i, "id"),
                format!(
                    "node id `{}` must be letters, digits, `_` and `-`, and not `{SESSION}`",
                    n.id
                ),
            ));
        } else if let Some(&first) = index.get(n.id.as_str()) {
            let f = loaded.at(&field(first, "id"), "");
            errors.push(loaded.at(
                &field(i, "id"),
                format!(
                    "duplicate node id `{}` (first at line {})",
                    n.id,
                    f.line.unwrap_or(0)
                ),
            ));
        } else {
            index.insert(&n.id, i);
        }
        let info = registry::find(&n.kind);
        if info.is_none() {
            errors.push(loaded.at(
                &field(i, "kind"),
                format!(
                    "node `{}`: unknown stage kind `{}`; known kinds: {}",
                    n.id,
                    n.kind,
                    kinds_list()
                ),
            ));
        }
        if let Some(info) = info
            && let Err(e) = (info.check)(&n.params)
        {
            let mut p = field(i, "params");
            p.extend(e.path.iter().cloned());
            let what = crate::config::yaml::path_text(&p[2..]);
            errors.push(loaded.at(
                &p,
                format!("node `{}` ({}): `{what}`: {}", n.id, info.kind, e.message),
            ));
        }
        infos.push(info);
    }
    // Every output that exists, for messages.
    let mut outputs: Vec<String> = SOURCE
        .iter()
        .map(|p| format!("{SESSION}.{}", p.name))
        .collect();
    for (n, info) in cfg.stages.iter().zip(&infos) {
        if let Some(info) = info {
            outputs.extend(info.outputs.iter().map(|p| format!("{}.{}", n.id, p.name)));
        }
    }
    let resolve = |reference: &str| -> Option<(Source, &'static Port)> {
        let (node, port) = reference.split_once('.')?;
        if node == SESSION {
            return SOURCE
                .iter()
                .position(|p| p.name == port)
                .map(|p| (Source::Session(p), &SOURCE[p]));
        }
        let &i = index.get(node)?;
        let info = infos[i]?;
        info.outputs
            .iter()
            .position(|p| p.name == port)
            .map(|p| (Source::Node { node: i, port: p }, &info.outputs[p]))
    };
    // Inputs.
    let mut nodes: Vec<Option<PlanNode>> = vec![None; cfg.stages.len()];
    for (i, n) in cfg.stages.iter().enumerate() {
        let Some(info) = infos[i] else { continue };
        let mut inputs: Vec<Option<Source>> = vec![None; info.inputs.len()];
        for (port, reference) in &n.inputs {
            let mut at = field(i, "inputs");
            at.push(PathStep::Key(port.clone()));
            let Some(slot) = info.inputs.iter().position(|p| p.name == *port) else {
                let key = crate::config::yaml::locate_key(&loaded.root, &at[..at.len() - 1], port);
                let d = format!(
                    "node `{}` ({}) has no input `{port}`; its inputs: {}",
                    n.id,
                    info.kind,
                    info.inputs
                        .iter()
                        .map(|p| p.name)
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                errors.push(match key {
                    Some(k) => Diagnostic::at(&loaded.file, k.line, k.column, d),
                    None => loaded.at(&at, d),
                });
                continue;
            };
            let want = &info.inputs[slot];
            match resolve(reference) {
                None => errors.push(loaded.at(
                    &at,
                    format!(
                        "node `{}` input `{port}`: `{reference}` resolves to nothing; outputs that exist: {}",
                        n.id,
                        outputs.join(", ")
                    ),
                )),
                Some((_, have)) if have.ty != want.ty => errors.push(loaded.at(
                    &at,
                    format!(
                        "node `{}` input `{port}` wants {}, but `{reference}` is {}",
                        n.id, want.ty, have.ty
                    ),
                )),
                Some((s, _)) => inputs[slot] = Some(s),
            }
        }
        for p in info.inputs {
            if !p.optional && !n.inputs.contains_key(p.name) {
                errors.push(loaded.at(
                    &field(i, "id"),
                    format!(
                        "node `{}` ({}): required input `{}` ({}) is not connected",
                        n.id, info.kind, p.name, p.ty
                    ),
                ));
            }
        }
        nodes[i] = Some(PlanNode {
            id: n.id.clone(),
            info,
            params: n.params.clone(),
            inputs,
        });
    }
    // Tables.
    let mut tables = Vec::new();
    for (table, reference, ty) in cfg.tables.entries() {
        let at = vec![PathStep::Key("tables".into()), PathStep::Key(table.into())];
        match resolve(reference) {
            None => errors.push(loaded.at(
                &at,
                format!(
                    "table `{table}`: `{reference}` resolves to nothing; outputs that exist: {}",
                    outputs.join(", ")
                ),
            )),
            Some((_, have)) if have.ty != ty => errors.push(loaded.at(
                &at,
                format!(
                    "table `{table}` is written from a {ty}, but `{reference}` is {}",
                    have.ty
                ),
            )),
            Some((s, _)) => tables.push((table, s)),
        }
    }
    // Cycles, among the nodes that resolved: depth-first, the first one as its chain.
    let order = match topological(&nodes) {
        Ok(o) => o,
        Err(chain) => {
            let names: Vec<&str> = chain.iter().map(|&k| cfg.stages[k].id.as_str()).collect();
            let first = chain.first().copied().unwrap_or(0);
            errors.push(loaded.at(
                &field(first, "id"),
                format!("cycle: {}", names.join(" -> ")),
            ));
            Vec::new()
        }
    };
    if !errors.is_empty() {
        return Err(Invalid {
            errors: Diagnostics(errors),
            warnings: Vec::new(),
        });
    }
    // No errors: every node resolved.
    let nodes: Vec<PlanNode> = nodes.into_iter().flatten().collect();
    let mut plan = Plan {
        nodes,
        order,
        tables,
        warnings: Vec::new(),
    };
    // Warnings: outputs nobody reads.
    for (i, n) in plan.nodes.iter().enumerate() {
        for (p, port) in n.info.outputs.iter().enumerate() {
            let s = Source::Node { node: i, port: p };
            let read = plan.nodes.iter().any(|m| m.inputs.contains(&Some(s)))
                || plan.tables.iter().any(|(_, t)| *t == s);
            if !read {
                plan.warnings.push(loaded.at(
                    &field(i, "id"),
                    format!(
                        "output `{}.{}` ({}) is read by no node and no table",
                        n.id, port.name, port.ty
                    ),
                ));
            }
        }
    }
    Ok(plan)
}

/// An order running every node after the nodes it reads, or a cycle as the chain of node
/// indices `a, b, …, a`.
fn topological(nodes: &[Option<PlanNode>]) -> Result<Vec<usize>, Vec<usize>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        Open,
        Done,
    }
    fn visit(
        k: usize,
        nodes: &[Option<PlanNode>],
        marks: &mut [Mark],
        stack: &mut Vec<usize>,
        order: &mut Vec<usize>,
    ) -> Result<(), Vec<usize>> {
        match marks[k] {
            Mark::Done => return Ok(()),
            Mark::Open => {
                let from = stack.iter().position(|&s| s == k).unwrap_or(0);
                let mut chain = stack[from..].to_vec();
                chain.push(k);
                return Err(chain);
            }
            Mark::New => {}
        }
        marks[k] = Mark::Open;
        stack.push(k);
        let inputs = nodes[k]
            .as_ref()
            .map(|n| n.inputs.as_slice())
            .unwrap_or(&[]);
        for s in inputs.iter().flatten() {
            if let Source::Node { node, .. } = s {
                visit(*node, nodes, marks, stack, order)?;
            }
        }
        stack.pop();
        marks[k] = Mark::Done;
        order.push(k);
        Ok(())
    }
    let mut marks = vec![Mark::New; nodes.len()];
    let mut order = Vec::with_capacity(nodes.len());
    for k in 0..nodes.len() {
        visit(k, nodes, &mut marks, &mut Vec::new(), &mut order)?;
    }
    Ok(order)
}

/// The resolved graph as text: nodes in run order, each input with its source and type.
pub fn explain(plan: &Plan) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{SESSION} (source): {}",
        SOURCE
            .iter()
            .map(|p| format!("{} : {}", p.name, p.ty))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for (step, &k) in plan.order.iter().enumerate() {
        let n = &plan.nodes[k];
        let _ = writeln!(
            s,
            "{}. {} ({}): {}",
            step + 1,
            n.id,
            n.info.kind,
            n.info.summary
        );
        for (port, src) in n.info.inputs.iter().zip(&n.inputs) {
            match src {
                Some(src) => {
                    let _ = writeln!(s, "     {} : {} <- {}", port.name, port.ty, plan.name(*src));
                }
                None => {
                    let _ = writeln!(
                        s,
                        "     {} : {} (optional, not connected)",
                        port.name, port.ty
                    );
                }
            }
        }
        for port in n.info.outputs {
            let _ = writeln!(s, "     -> {} : {}", port.name, port.ty);
        }
    }
    for (t, src) in &plan.tables {
        let _ = writeln!(s, "table {t} <- {}", plan.name(*src));
    }
    let _ = writeln!(s, "table failures, table runs (always)");
    s
}

/// The resolved graph in Graphviz DOT: one box per node, one edge per wired input.
pub fn dot(plan: &Plan) -> String {
    let mut s = String::from("digraph robocal {\n  rankdir=LR;\n  node [shape=box];\n");
    let _ = writeln!(s, "  \"{SESSION}\" [shape=ellipse];");
    for n in &plan.nodes {
        let _ = writeln!(
            s,
            "  \"{}\" [label=\"{}\\n({})\"];",
            n.id, n.id, n.info.kind
        );
    }
    for n in &plan.nodes {
        for (port, src) in n.info.inputs.iter().zip(&n.inputs) {
            let Some(src) = src else { continue };
            let from = match src {
                Source::Session(_) => SESSION,
                Source::Node { node, .. } => plan.nodes[*node].id.as_str(),
            };
            let out = plan.port(*src);
            let _ = writeln!(
                s,
                "  \"{from}\" -> \"{}\" [label=\"{} → {} : {}\"];",
                n.id, out.name, port.name, port.ty
            );
        }
    }
    for (t, src) in &plan.tables {
        let from = match src {
            Source::Session(_) => SESSION,
            Source::Node { node, .. } => plan.nodes[*node].id.as_str(),
        };
        let _ = writeln!(s, "  \"table:{t}\" [shape=cylinder, label=\"{t}\"];");
        let _ = writeln!(s, "  \"{from}\" -> \"table:{t}\";");
    }
    s.push_str("}\n");
    s
}
