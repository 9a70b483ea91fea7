//! A YAML document as a tree of nodes that remember where they stand, and a checker that
//! walks it collecting every problem at once.
//!
//! serde stops at the first error; a user fixing a session file wants all of them in one run,
//! each with its line and column. So the files of the session format are parsed to a
//! [`Node`] tree (events from the YAML parser that serde-saphyr uses) and checked by hand.

use std::collections::HashMap;
use std::path::Path;

use serde_saphyr::granit_parser::{Event, Parser, ScalarStyle};

use super::numbers;
use crate::Diagnostic;

/// A YAML node with its 1-based line and column.
#[derive(Debug, Clone)]
pub struct Node {
    pub value: Value,
    pub line: u32,
    pub column: u32,
}

/// The three kinds of YAML node; scalars keep their source text.
#[derive(Debug, Clone)]
pub enum Value {
    /// `plain` is false for quoted and block scalars: those are always strings.
    Scalar {
        text: String,
        plain: bool,
    },
    Seq(Vec<Node>),
    Map(Vec<(Node, Node)>),
}

/// A YAML syntax error: 1-based line and column, message.
#[derive(Debug, Clone)]
pub struct SyntaxError {
    pub line: u32,
    pub column: u32,
    pub message: String,
}

enum Open {
    Seq {
        node: (u32, u32),
        anchor: usize,
        items: Vec<Node>,
    },
    Map {
        node: (u32, u32),
        anchor: usize,
        entries: Vec<(Node, Node)>,
        key: Option<Node>,
    },
}

fn to_u32(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// Parses one YAML document. `Ok(None)` for a file with no document at all.
pub fn parse(text: &str) -> Result<Option<Node>, SyntaxError> {
    let mut stack: Vec<Open> = Vec::new();
    let mut anchors: HashMap<usize, Node> = HashMap::new();
    let mut root: Option<Node> = None;
    let mut documents = 0usize;
    for item in Parser::new_from_str(text) {
        let (event, span) = item.map_err(|e| SyntaxError {
            line: to_u32(e.marker().line()),
            column: to_u32(e.marker().col() + 1),
            message: e.kind().to_string(),
        })?;
        let pos = (to_u32(span.start.line()), to_u32(span.start.col() + 1));
        let err = |message: &str| SyntaxError {
            line: pos.0,
            column: pos.1,
            message: message.to_string(),
        };
        let finished = match event {
            Event::DocumentStart(..) => {
                documents += 1;
                if documents > 1 {
                    return Err(err("more than one YAML document in the file"));
                }
                None
            }
            Event::Scalar(text, style, anchor, tag) => {
                if tag.is_some() {
                    return Err(err("YAML tags are not used in this format"));
                }
                let node = Node {
                    value: Value::Scalar {
                        text: text.into_owned(),
                        plain: style == ScalarStyle::Plain,
                    },
                    line: pos.0,
                    column: pos.1,
                };
                if anchor != 0 {
                    anchors.insert(anchor, node.clone());
                }
                Some(node)
            }
            Event::SequenceStart(_, anchor, tag) => {
                if tag.is_some() {
                    return Err(err("YAML tags are not used in this format"));
                }
                stack.push(Open::Seq {
                    node: pos,
                    anchor,
                    items: Vec::new(),
                });
                None
            }
            Event::MappingStart(_, anchor, tag) => {
                if tag.is_some() {
                    return Err(err("YAML tags are not used in this format"));
                }
                stack.push(Open::Map {
                    node: pos,
                    anchor,
                    entries: Vec::new(),
                    key: None,
                });
                None
            }
            Event::SequenceEnd | Event::MappingEnd => {
                let (node, anchor) = match stack.pop() {
                    Some(Open::Seq {
                        node,
                        anchor,
                        items,
                    }) => (
                        Node {
                            value: Value::Seq(items),
                            line: node.0,
                            column: node.1,
                        },
                        anchor,
                    ),
                    Some(Open::Map {
                        node,
                        anchor,
                        entries,
                        ..
                    }) => (
                        Node {
                            value: Value::Map(entries),
                            line: node.0,
                            column: node.1,
                        },
                        anchor,
                    ),
                    None => return Err(err("unbalanced YAML collection")),
                };
                if anchor != 0 {
                    anchors.insert(anchor, node.clone());
                }
                Some(node)
            }
            Event::Alias(id) => match anchors.get(&id) {
                Some(n) => Some(Node {
                    line: pos.0,
                    column: pos.1,
                    ..n.clone()
                }),
                None => return Err(err("alias to an unknown anchor")),
            },
            _ => None,
        };
        if let Some(node) = finished {
            match stack.last_mut() {
                Some(Open::Seq { items, .. }) => items.push(node),
                Some(Open::Map { entries, key, .. }) => match key.take() {
                    None => *key = Some(node),
                    Some(k) => entries.push((k, node)),
                },
                None => root = Some(node),
            }
        }
    }
    Ok(root)
}

/// Collects the problems of one file while its tree is checked.
pub struct Checker<'a> {
    pub file: &'a Path,
    pub diagnostics: Vec<Diagnostic>,
}

/// The entries of a mapping that passed the key check, looked up by name.
pub struct Fields<'n> {
    map: &'n Node,
    entries: Vec<(&'n str, &'n Node)>,
}

impl<'n> Fields<'n> {
    /// The value of `key`, if present.
    pub fn get(&self, key: &str) -> Option<&'n Node> {
        self.entries
            .iter()
            .find(|(k, _)| *k == key)
            .map(|(_, v)| *v)
    }

    /// Where the mapping itself stands.
    pub fn node(&self) -> &'n Node {
        self.map
    }
}

impl<'a> Checker<'a> {
    pub fn new(file: &'a Path) -> Self {
        Self {
            file,
            diagnostics: Vec::new(),
        }
    }

    /// Records a problem at a node.
    pub fn error(&mut self, node: &Node, message: impl Into<String>) {
        self.diagnostics
            .push(Diagnostic::at(self.file, node.line, node.column, message));
    }

    /// Checks that `node` is a mapping whose keys are plain strings from `allowed`, each at most
    /// once, and that every key in `required` is present. `what` names the mapping in messages
    /// (`session.yaml`, `target.markers`, …); `path` is the key path prefix (`target.`).
    pub fn fields<'n>(
        &mut self,
        node: &'n Node,
        path: &str,
        allowed: &[&str],
        required: &[&str],
    ) -> Option<Fields<'n>> {
        let Value::Map(entries) = &node.value else {
            let what = if path.is_empty() {
                "the document".to_string()
            } else {
                format!("`{}`", path.trim_end_matches('.'))
            };
            self.error(
                node,
                format!("{what} must be a mapping, found {}", describe(node)),
            );
            return None;
        };
        let mut seen: Vec<(&'n str, &'n Node)> = Vec::new();
        for (k, v) in entries {
            let Value::Scalar { text, .. } = &k.value else {
                self.error(k, "mapping keys must be plain strings");
                continue;
            };
            if !allowed.contains(&text.as_str()) {
                self.error(
                    k,
                    format!(
                        "unknown key `{path}{text}`; expected one of: {}",
                        allowed.join(", ")
                    ),
                );
                continue;
            }
            if seen.iter().any(|(s, _)| *s == text.as_str()) {
                self.error(k, format!("duplicate key `{path}{text}`"));
                continue;
            }
            seen.push((text.as_str(), v));
        }
        for key in required {
            if !seen.iter().any(|(s, _)| s == key) {
                self.error(node, format!("missing required key `{path}{key}`"));
            }
        }
        Some(Fields {
            map: node,
            entries: seen,
        })
    }

    /// A string scalar (plain or quoted).
    pub fn string(&mut self, node: &Node, key: &str) -> Option<String> {
        match &node.value {
            Value::Scalar { text, .. } => Some(text.clone()),
            _ => {
                self.error(
                    node,
                    format!("`{key}` must be a string, found {}", describe(node)),
                );
                None
            }
        }
    }

    /// A finite decimal number (plain scalar; `.` decimal point, exponent allowed).
    pub fn number(&mut self, node: &Node, key: &str) -> Option<f64> {
        match &node.value {
            Value::Scalar { text, plain: true } => match numbers::parse_decimal(text) {
                Ok(x) => Some(x),
                Err(why) => {
                    self.error(node, format!("`{key}`: {why}"));
                    None
                }
            },
            _ => {
                self.error(
                    node,
                    format!("`{key}` must be a number, found {}", describe(node)),
                );
                None
            }
        }
    }

    /// A number that must be > 0.
    pub fn positive(&mut self, node: &Node, key: &str) -> Option<f64> {
        let x = self.number(node, key)?;
        if x > 0.0 {
            Some(x)
        } else {
            self.error(node, format!("`{key}` must be positive, found {x}"));
            None
        }
    }

    /// A non-negative integer (plain scalar of digits).
    pub fn integer(&mut self, node: &Node, key: &str) -> Option<u64> {
        if let Value::Scalar { text, plain: true } = &node.value
            && !text.is_empty()
            && text.bytes().all(|b| b.is_ascii_digit())
            && let Ok(n) = text.parse::<u64>()
        {
            return Some(n);
        }
        self.error(
            node,
            format!(
                "`{key}` must be a non-negative integer, found {}",
                describe(node)
            ),
        );
        None
    }

    /// A sequence.
    pub fn seq<'n>(&mut self, node: &'n Node, key: &str) -> Option<&'n [Node]> {
        match &node.value {
            Value::Seq(items) => Some(items),
            _ => {
                self.error(
                    node,
                    format!("`{key}` must be a sequence, found {}", describe(node)),
                );
                None
            }
        }
    }

    /// A sequence of exactly `N` numbers.
    pub fn vector<const N: usize>(&mut self, node: &Node, key: &str) -> Option<[f64; N]> {
        let items = self.seq(node, key)?;
        if items.len() != N {
            self.error(
                node,
                format!("`{key}` must have {N} numbers, found {}", items.len()),
            );
            return None;
        }
        let mut out = [0.0; N];
        let mut ok = true;
        for (slot, item) in out.iter_mut().zip(items) {
            match self.number(item, key) {
                Some(x) => *slot = x,
                None => ok = false,
            }
        }
        ok.then_some(out)
    }

    /// A unit vector of `N` numbers, normalised; off unit norm by more than 1e-6 is an error.
    pub fn unit_vector<const N: usize>(&mut self, node: &Node, key: &str) -> Option<[f64; N]> {
        let v = self.vector::<N>(node, key)?;
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > 1e-6 {
            self.error(
                node,
                format!("`{key}` must be a unit vector, its norm is {norm}"),
            );
            return None;
        }
        Some(v.map(|x| x / norm))
    }
}

/// A short description of a node for messages: its text, or its kind.
pub fn describe(node: &Node) -> String {
    match &node.value {
        Value::Scalar { text, plain: true } if text.is_empty() => {
            "nothing (an empty value)".to_string()
        }
        Value::Scalar { text, plain: true } => format!("`{text}`"),
        Value::Scalar { text, plain: false } => format!("the quoted string \"{text}\""),
        Value::Seq(_) => "a sequence".to_string(),
        Value::Map(_) => "a mapping".to_string(),
    }
}

/// Parses a whole YAML file into its root node, or reports why it cannot.
pub fn parse_file(file: &Path, text: &str, diagnostics: &mut Vec<Diagnostic>) -> Option<Node> {
    match parse(text) {
        Ok(Some(root)) => Some(root),
        Ok(None) => {
            diagnostics.push(Diagnostic::file(file, "the file holds no YAML document"));
            None
        }
        Err(e) => {
            diagnostics.push(Diagnostic::at(
                file,
                e.line,
                e.column,
                format!("YAML syntax error: {}", e.message),
            ));
            None
        }
    }
}
