//! From the positioned YAML tree of the session reader to the JSON-like value serde reads,
//! with environment variables interpolated, and back from a serde path to a line and column.

use robocal_core::session::yaml::{Node, Value as Yaml};
use robocal_stages::stage::PathStep;
use serde_json::Value;

/// Replaces `${NAME}` and `${NAME:-default}` in every scalar by the variable's value (or the
/// default when it is unset or empty). Returns the problems, each with its node.
pub fn interpolate(
    node: &mut Node,
    env: &dyn Fn(&str) -> Option<String>,
    problems: &mut Vec<(u32, u32, String)>,
) {
    let (line, column) = (node.line, node.column);
    match &mut node.value {
        Yaml::Scalar { text, .. } => match expand(text, env) {
            Ok(t) => *text = t,
            Err(m) => problems.push((line, column, m)),
        },
        Yaml::Seq(items) => {
            for n in items {
                interpolate(n, env, problems);
            }
        }
        Yaml::Map(entries) => {
            for (_, v) in entries {
                interpolate(v, env, problems);
            }
        }
    }
}

fn expand(text: &str, env: &dyn Fn(&str) -> Option<String>) -> Result<String, String> {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(at) = rest.find("${") {
        out.push_str(&rest[..at]);
        let after = &rest[at + 2..];
        let end = after
            .find('}')
            .ok_or_else(|| format!("unclosed `${{` in `{text}`"))?;
        let inner = &after[..end];
        let (name, default) = match inner.split_once(":-") {
            Some((n, d)) => (n, Some(d)),
            None => (inner, None),
        };
        let valid = !name.is_empty()
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && !name.starts_with(|c: char| c.is_ascii_digit());
        if !valid {
            return Err(format!(
                "`${{{inner}}}`: a variable name is letters, digits and `_`, not starting with a digit"
            ));
        }
        match (env(name).filter(|v| !v.is_empty()), default) {
            (Some(v), _) => out.push_str(&v),
            (None, Some(d)) => out.push_str(d),
            (None, None) => {
                return Err(format!(
                    "environment variable `{name}` is not set and `${{{name}}}` has no default (write `${{{name}:-default}}`)"
                ));
            }
        }
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The JSON value of a node. Plain scalars are typed as YAML 1.2's core schema types them
/// (null, booleans, integers, decimals); quoted and block scalars are strings.
pub fn to_json(node: &Node) -> Value {
    match &node.value {
        Yaml::Scalar { text, plain: false } => Value::String(text.clone()),
        Yaml::Scalar { text, plain: true } => plain(text),
        Yaml::Seq(items) => Value::Array(items.iter().map(to_json).collect()),
        Yaml::Map(entries) => Value::Object(
            entries
                .iter()
                .map(|(k, v)| (key_text(k), to_json(v)))
                .collect(),
        ),
    }
}

fn key_text(k: &Node) -> String {
    match &k.value {
        Yaml::Scalar { text, .. } => text.clone(),
        _ => String::new(),
    }
}

fn plain(text: &str) -> Value {
    match text {
        "" | "~" | "null" | "Null" | "NULL" => return Value::Null,
        "true" | "True" | "TRUE" => return Value::Bool(true),
        "false" | "False" | "FALSE" => return Value::Bool(false),
        _ => {}
    }
    if let Ok(i) = text.parse::<i64>() {
        return Value::from(i);
    }
    if let Ok(x) = robocal_core::session::parse_decimal(text)
        && let Some(n) = serde_json::Number::from_f64(x)
    {
        return Value::Number(n);
    }
    Value::String(text.to_string())
}

/// The node at a path, and the deepest node on the way where the path leaves the tree.
pub fn locate<'n>(root: &'n Node, path: &[PathStep]) -> &'n Node {
    let mut node = root;
    for step in path {
        let next = match (step, &node.value) {
            (PathStep::Key(k), Yaml::Map(entries)) => entries
                .iter()
                .find(|(key, _)| key_text(key) == *k)
                .map(|(_, v)| v),
            (PathStep::Index(i), Yaml::Seq(items)) => items.get(*i),
            _ => None,
        };
        match next {
            Some(n) => node = n,
            None => break,
        }
    }
    node
}

/// The key node of `key` in the mapping at `path` (for a message about the key itself).
pub fn locate_key<'n>(root: &'n Node, path: &[PathStep], key: &str) -> Option<&'n Node> {
    match &locate(root, path).value {
        Yaml::Map(entries) => entries
            .iter()
            .find(|(k, _)| key_text(k) == key)
            .map(|(k, _)| k),
        _ => None,
    }
}

/// `stages[2].params.threshold`.
pub fn path_text(path: &[PathStep]) -> String {
    let mut s = String::new();
    for step in path {
        match step {
            PathStep::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            PathStep::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

#[cfg(test)]
#[allow(clippy::indexing_slicing)]
mod tests {
    use super::*;

    fn env(name: &str) -> Option<String> {
        (name == "ARCHIVE").then(|| "/data/x".to_string())
    }

    #[test]
    fn interpolation() {
        assert_eq!(expand("${ARCHIVE:-/d}/a", &env).expect("set"), "/data/x/a");
        assert_eq!(expand("${OTHER:-/d}", &env).expect("default"), "/d");
        assert_eq!(
            expand("no vars $HOME", &env).expect("plain"),
            "no vars $HOME"
        );
        let e = expand("${OTHER}", &env).expect_err("unset");
        assert!(e.contains("`OTHER` is not set"), "{e}");
        assert!(expand("${1X}", &env).is_err());
        assert!(expand("${ARCHIVE", &env).is_err());
    }

    #[test]
    fn plain_scalars_are_typed() {
        assert_eq!(plain("12"), Value::from(12));
        assert_eq!(plain("-1.5e-3"), Value::from(-1.5e-3));
        assert_eq!(plain("true"), Value::Bool(true));
        assert_eq!(plain("~"), Value::Null);
        assert_eq!(plain("1,5"), Value::from("1,5"));
        assert_eq!(plain(".nan"), Value::from(".nan"));
    }
}
