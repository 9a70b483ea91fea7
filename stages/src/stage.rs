//! The stage plugin interface.
//!
//! A stage has two faces. Its typed, per-unit API is a unit type implementing [`Stage`]: a kind
//! name (what the YAML pipeline calls it), a params struct (serde, unknown fields refused, every
//! field defaulted), a typed input and a typed output. Its DAG face is its [`KindInfo`]:
//! session-level ports ([`crate::flow`]), the params check and schema, and the node function the
//! pipeline runs. Stages do not know each other; the order they run in is the caller's
//! ([`crate::calibrate`] composes the node functions in their natural order; the pipeline's DAG
//! wires them by their ports). Every stage kind is listed once, in [`crate::registry`].

use crate::Result;

/// A calibration stage.
pub trait Stage {
    /// The name of the stage kind in pipeline configurations.
    const KIND: &'static str;
    /// Its parameters, as a config's `params:` block.
    type Params: Default + Clone + std::fmt::Debug + serde::de::DeserializeOwned;
    /// What it consumes (borrowed from the caller).
    type Input<'a>;
    /// What it produces.
    type Output;
    /// Runs the stage. An `Err` is a failure of the whole session's calibration; outcomes a
    /// session survives (a rejected view, a frame without stripe) are part of `Output`.
    fn run(params: &Self::Params, input: Self::Input<'_>) -> Result<Self::Output>;
}

/// A port of a stage kind: its name, the type that flows through it (one of
/// [`crate::flow::TYPES`]) and, for inputs, whether the node runs without it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Port {
    pub name: &'static str,
    pub ty: &'static str,
    pub optional: bool,
}

/// What the registry knows of a stage kind: enough to validate a config, print its schema
/// and run it as a DAG node ([`crate::flow`]).
#[derive(Clone, Copy)]
pub struct KindInfo {
    pub kind: &'static str,
    pub summary: &'static str,
    pub inputs: &'static [Port],
    pub outputs: &'static [Port],
    /// Checks a `params:` value against the kind's params struct.
    pub check: fn(&serde_json::Value) -> std::result::Result<(), ParamsError>,
    /// The params struct's JSON Schema.
    pub schema: fn(&mut schemars::SchemaGenerator) -> schemars::Schema,
    /// Runs the kind on one session.
    pub run: crate::flow::NodeFn,
}

impl std::fmt::Debug for KindInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KindInfo")
            .field("kind", &self.kind)
            .field("inputs", &self.inputs)
            .field("outputs", &self.outputs)
            .finish_non_exhaustive()
    }
}

/// Shorthand for a required port.
pub const fn port(name: &'static str, ty: &'static str) -> Port {
    Port {
        name,
        ty,
        optional: false,
    }
}

/// Shorthand for an optional input port.
pub const fn optional(name: &'static str, ty: &'static str) -> Port {
    Port {
        name,
        ty,
        optional: true,
    }
}

/// One step of the path to a bad value inside `params:`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PathStep {
    Key(String),
    Index(usize),
}

/// Why a `params:` value does not fit its kind: where, and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamsError {
    pub path: Vec<PathStep>,
    pub message: String,
}

/// Reads a kind's params from the config's value (`null` or absent: every default).
pub fn params<P: serde::de::DeserializeOwned + Default>(
    value: &serde_json::Value,
) -> std::result::Result<P, ParamsError> {
    if value.is_null() {
        return Ok(P::default());
    }
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e
            .path()
            .iter()
            .filter_map(|s| match s {
                serde_path_to_error::Segment::Seq { index } => Some(PathStep::Index(*index)),
                serde_path_to_error::Segment::Map { key } => Some(PathStep::Key(key.clone())),
                _ => None,
            })
            .collect();
        ParamsError {
            path,
            message: e.into_inner().to_string(),
        }
    })
}

/// [`KindInfo::check`] for a params struct.
pub fn check<P: serde::de::DeserializeOwned + Default>(
    value: &serde_json::Value,
) -> std::result::Result<(), ParamsError> {
    params::<P>(value).map(|_| ())
}

/// [`KindInfo::schema`] for a params struct.
pub fn schema<P: schemars::JsonSchema>(g: &mut schemars::SchemaGenerator) -> schemars::Schema {
    g.subschema_for::<P>()
}

/// A params error as a stage error (the runner has checked params at validation; this only
/// guards a config edited between the two).
impl From<ParamsError> for crate::Error {
    fn from(e: ParamsError) -> Self {
        crate::Error::Degenerate {
            stage: "params",
            reason: e.message,
        }
    }
}
