//! The stage graph of a configuration, resolved and checked: every kind known, every input
//! wired to an output of its type, no cycle, params that fit their kind. [`plan`] reports
//! every problem at once, each at its line and column; warnings (an output nobody reads) are
//! kept apart and never make a config invalid.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use robocal_core::{Diagnostic, Diagnostics};
use robocal_stages::registry::{self, KINDS};
use robocal_stages::stage::{KindInfo, PathStep, Port};
use robocal_stages::vocab::SOURCE;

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

/// What [`plan`]'s passes share: the config, the node kinds found, and the problems so far.
struct Planning<'a> {
    loaded: &'a Loaded,
    /// Node id → index in the config.
    index: BTreeMap<&'a str, usize>,
    /// Each node's kind, where it is registered.
    infos: Vec<Option<&'static KindInfo>>,
    errors: Vec<Diagnostic>,
}

impl<'a> Planning<'a> {
    fn field(i: usize, f: &str) -> Vec<PathStep> {
        vec![
            PathStep::Key("stages".into()),
            PathStep::Index(i),
            PathStep::Key(f.into()),
        ]
    }

    fn error(&mut self, path: &[PathStep], message: String) {
        self.errors.push(self.loaded.at(path, message));
    }

    /// Pass 1: ids unique and well formed, kinds registered, params that fit their kind.
    fn kinds(loaded: &'a Loaded) -> Self {
        let mut p = Planning {
            loaded,
            index: BTreeMap::new(),
            infos: Vec::new(),
            errors: Vec::new(),
        };
        for (i, n) in loaded.config.stages.iter().enumerate() {
            if !valid_id(&n.id) || n.id == SESSION {
                p.error(
                    &Self::field(i, "id"),
                    format!(
                        "node id `{}` must be letters, digits, `_` and `-`, and not `{SESSION}`",
                        n.id
                    ),
                );
            } else if let Some(&first) = p.index.get(n.id.as_str()) {
                let f = loaded.at(&Self::field(first, "id"), "");
                p.error(
                    &Self::field(i, "id"),
                    format!(
                        "duplicate node id `{}` (first at line {})",
                        n.id,
                        f.line.unwrap_or(0)
                    ),
                );
            } else {
                p.index.insert(&n.id, i);
            }
            let info = registry::find(&n.kind);
            match info {
                None => p.error(
                    &Self::field(i, "kind"),
                    format!(
                        "node `{}`: unknown stage kind `{}`; known kinds: {}",
                        n.id,
                        n.kind,
                        kinds_list()
                    ),
                ),
                Some(info) => {
                    if let Err(e) = (info.check)(&n.params) {
                        let mut at = Self::field(i, "params");
                        at.extend(e.path.iter().cloned());
                        let what = crate::config::yaml::path_text(&at[2..]);
                        p.error(
                            &at,
                            format!("node `{}` ({}): `{what}`: {}", n.id, info.kind, e.message),
                        );
                    }
                }
            }
            p.infos.push(info);
        }
        p
    }

    /// Every output that exists, `node.port`, for messages.
    fn outputs(&self) -> Vec<String> {
        let mut outputs: Vec<String> = SOURCE
            .iter()
            .map(|p| format!("{SESSION}.{}", p.name))
            .collect();
        for (n, info) in self.loaded.config.stages.iter().zip(&self.infos) {
            if let Some(info) = info {
                outputs.extend(info.outputs.iter().map(|p| format!("{}.{}", n.id, p.name)));
            }
        }
        outputs
    }

    /// The output a `node.port` reference names, with its port.
    fn resolve(&self, reference: &str) -> Option<(Source, &'static Port)> {
        let (node, port) = reference.split_once('.')?;
        if node == SESSION {
            return SOURCE
                .iter()
                .position(|p| p.name == port)
                .map(|p| (Source::Session(p), &SOURCE[p]));
        }
        let &i = self.index.get(node)?;
        let info = self.infos[i]?;
        info.outputs
            .iter()
            .position(|p| p.name == port)
            .map(|p| (Source::Node { node: i, port: p }, &info.outputs[p]))
    }

    /// Pass 2: every input wired to an output of its port's type, every required input wired.
    fn inputs(&mut self) -> Vec<Option<PlanNode>> {
        let loaded = self.loaded;
        let outputs = self.outputs();
        let mut nodes: Vec<Option<PlanNode>> = vec![None; loaded.config.stages.len()];
        for (i, n) in loaded.config.stages.iter().enumerate() {
            let Some(info) = self.infos[i] else { continue };
            let mut inputs: Vec<Option<Source>> = vec![None; info.inputs.len()];
            for (port, reference) in &n.inputs {
                let mut at = Self::field(i, "inputs");
                at.push(PathStep::Key(port.clone()));
                let Some(slot) = info.inputs.iter().position(|p| p.name == *port) else {
                    let key =
                        crate::config::yaml::locate_key(&loaded.root, &at[..at.len() - 1], port);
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
                    self.errors.push(match key {
                        Some(k) => Diagnostic::at(&loaded.file, k.line, k.column, d),
                        None => loaded.at(&at, d),
                    });
                    continue;
                };
                let want = &info.inputs[slot];
                match self.resolve(reference) {
                    None => self.error(
                        &at,
                        format!(
                            "node `{}` input `{port}`: `{reference}` resolves to nothing; outputs that exist: {}",
                            n.id,
                            outputs.join(", ")
                        ),
                    ),
                    Some((_, have)) if have.ty != want.ty => self.error(
                        &at,
                        format!(
                            "node `{}` input `{port}` wants {}, but `{reference}` is {}",
                            n.id, want.ty, have.ty
                        ),
                    ),
                    Some((s, _)) => inputs[slot] = Some(s),
                }
            }
            for p in info.inputs {
                if !p.optional && !n.inputs.contains_key(p.name) {
                    self.error(
                        &Self::field(i, "id"),
                        format!(
                            "node `{}` ({}): required input `{}` ({}) is not connected",
                            n.id, info.kind, p.name, p.ty
                        ),
                    );
                }
            }
            nodes[i] = Some(PlanNode {
                id: n.id.clone(),
                info,
                params: n.params.clone(),
                inputs,
            });
        }
        nodes
    }

    /// Pass 3: every table known, written from a node output of its port type.
    fn tables(&mut self) -> Vec<(&'static str, Source)> {
        let loaded = self.loaded;
        let mut tables = Vec::new();
        for (name, reference) in &loaded.config.tables.0 {
            let at = vec![PathStep::Key("tables".into()), PathStep::Key(name.clone())];
            let key_at = |message: String| match crate::config::yaml::locate_key(
                &loaded.root,
                &at[..1],
                name,
            ) {
                Some(k) => Diagnostic::at(&loaded.file, k.line, k.column, message),
                None => loaded.at(&at, message),
            };
            let Some(table) = crate::tables::find(name) else {
                let known: Vec<&str> = crate::tables::TABLES
                    .iter()
                    .filter(|t| matches!(t.source, crate::tables::Source::Node { .. }))
                    .map(|t| t.name)
                    .collect();
                self.errors.push(key_at(format!(
                    "unknown table `{name}`; tables written from a node: {}",
                    known.join(", ")
                )));
                continue;
            };
            let crate::tables::Source::Node { ty, .. } = table.source else {
                self.errors.push(key_at(format!(
                    "table `{name}` is written by the runner itself, not from a node"
                )));
                continue;
            };
            match self.resolve(reference) {
                None => {
                    let outputs = self.outputs();
                    self.error(
                        &at,
                        format!(
                            "table `{name}`: `{reference}` resolves to nothing; outputs that exist: {}",
                            outputs.join(", ")
                        ),
                    )
                }
                Some((_, have)) if have.ty != ty => self.error(
                    &at,
                    format!(
                        "table `{name}` is written from a {ty}, but `{reference}` is {}",
                        have.ty
                    ),
                ),
                Some((s, _)) => tables.push((table.name, s)),
            }
        }
        // In the order the tables are listed, whatever the config's.
        tables.sort_by_key(|(t, _)| crate::tables::TABLES.iter().position(|d| d.name == *t));
        tables
    }
}

/// Resolves and checks the graph of a loaded configuration.
pub fn plan(loaded: &Loaded) -> Result<Plan, Invalid> {
    let mut p = Planning::kinds(loaded);
    let nodes = p.inputs();
    let tables = p.tables();
    // Cycles, among the nodes that resolved: depth-first, the first one as its chain.
    let order = match topological(&nodes) {
        Ok(o) => o,
        Err(chain) => {
            let names: Vec<&str> = chain
                .iter()
                .map(|&k| loaded.config.stages[k].id.as_str())
                .collect();
            let first = chain.first().copied().unwrap_or(0);
            p.error(
                &Planning::field(first, "id"),
                format!("cycle: {}", names.join(" -> ")),
            );
            Vec::new()
        }
    };
    if !p.errors.is_empty() {
        return Err(Invalid {
            errors: Diagnostics(p.errors),
            warnings: Vec::new(),
        });
    }
    // No errors: every node resolved.
    let mut plan = Plan {
        nodes: nodes.into_iter().flatten().collect(),
        order,
        tables,
        warnings: Vec::new(),
    };
    plan.warnings = unread_outputs(&plan, loaded);
    Ok(plan)
}

/// Warnings: outputs no node and no table reads.
fn unread_outputs(plan: &Plan, loaded: &Loaded) -> Vec<Diagnostic> {
    let mut warnings = Vec::new();
    for (i, n) in plan.nodes.iter().enumerate() {
        for (p, port) in n.info.outputs.iter().enumerate() {
            let s = Source::Node { node: i, port: p };
            let read = plan.nodes.iter().any(|m| m.inputs.contains(&Some(s)))
                || plan.tables.iter().any(|(_, t)| *t == s);
            if !read {
                warnings.push(loaded.at(
                    &Planning::field(i, "id"),
                    format!(
                        "output `{}.{}` ({}) is read by no node and no table",
                        n.id, port.name, port.ty
                    ),
                ));
            }
        }
    }
    warnings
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
