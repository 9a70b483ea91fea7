//! The stage plugin interface.
//!
//! A stage is a unit type implementing [`Stage`]: its kind name (what a pipeline's YAML calls
//! it, written once), a summary, a params struct (serde, unknown fields refused, every field
//! defaulted), and typed inputs and outputs, each a struct whose fields are the ports: a field's
//! name is the port's name and its type, a vocabulary type ([`crate::vocab`]), the port's type.
//! [`inputs!`](crate::inputs) and [`outputs!`](crate::outputs) declare them and derive the port
//! lists from the field types, so the graph's wiring is checked against the Rust types when a
//! pipeline is planned, before anything runs.
//!
//! The registry ([`crate::registry`]) holds each kind's [`KindInfo`], made by [`info`] from
//! the `Stage` impl alone: the port lists, the params check and schema, and the node function
//! the runner calls. Stages do not know each other: a stage file imports the core and the
//! vocabulary, never another stage; the order they run in is the graph's.

use robocal_core::session::Session;

pub use crate::vocab::Port;
use crate::vocab::{PortType, Value};
use crate::{Error, Result};

/// What every node of one session's run may read besides its inputs: the session itself
/// (target, image size, reference), and how many nodes read the node's outputs (a set of
/// [`crate::vocab::Images`] keeps what a later reader would decode again).
pub struct Ctx<'a> {
    pub session: &'a Session,
    pub readers: usize,
}

/// A calibration stage.
pub trait Stage {
    /// The name of the stage kind in pipeline configurations.
    const KIND: &'static str;
    /// One line on what it does, for `robocal explain` and the schema.
    const SUMMARY: &'static str;
    /// Its parameters, as a config's `params:` block.
    type Params: Default + serde::de::DeserializeOwned + schemars::JsonSchema;
    /// What it consumes: a struct of borrowed port values ([`inputs!`](crate::inputs)).
    type Inputs<'a>: InputSet<'a>;
    /// What it produces: a struct of owned port values ([`outputs!`](crate::outputs)).
    type Outputs: OutputSet;

    /// Checks params beyond their types (a required field, a range); the default accepts any
    /// that deserialise.
    fn check(_params: &Self::Params) -> std::result::Result<(), ParamsError> {
        Ok(())
    }

    /// Runs the stage on one session. An `Err` is a failure of the session's run; outcomes a
    /// session survives (a rejected view, a frame without stripe) are part of the outputs.
    fn run(ctx: &Ctx<'_>, params: &Self::Params, inputs: Self::Inputs<'_>)
    -> Result<Self::Outputs>;
}

/// A stage's inputs as a set of ports: made by [`inputs!`](crate::inputs).
pub trait InputSet<'a>: Sized {
    /// The ports, in the order of the struct's fields.
    const PORTS: &'static [Port];
    /// The inputs from the values on the ports, in the order of [`InputSet::PORTS`] (`None`
    /// where a port is absent); the name of the first required port without its value.
    fn take(values: &[Option<&'a Value>]) -> std::result::Result<Self, &'static str>;
}

/// A stage's outputs as a set of ports: made by [`outputs!`](crate::outputs).
pub trait OutputSet {
    /// The ports, in the order of the struct's fields.
    const PORTS: &'static [Port];
    /// The values, in the order of [`OutputSet::PORTS`].
    fn into_values(self) -> Vec<Value>;
}

/// One field of an input struct: `&'a T` (a required port) or `Option<&'a T>` (an optional
/// one), `T` a port type.
pub trait Slot<'a>: Sized {
    const TY: &'static str;
    const OPTIONAL: bool;
    /// The field from its port's value; `None` when a required port has none.
    fn take(v: Option<&'a Value>) -> Option<Self>;
}

impl<'a, T: PortType> Slot<'a> for &'a T {
    const TY: &'static str = T::NAME;
    const OPTIONAL: bool = false;
    fn take(v: Option<&'a Value>) -> Option<Self> {
        v.and_then(T::from_value)
    }
}

impl<'a, T: PortType> Slot<'a> for Option<&'a T> {
    const TY: &'static str = T::NAME;
    const OPTIONAL: bool = true;
    fn take(v: Option<&'a Value>) -> Option<Self> {
        Some(v.and_then(T::from_value))
    }
}

/// Declares a stage's input struct: each field a port, `&'a T` required or `Option<&'a T>`
/// optional, with `T` a vocabulary type; the struct implements [`InputSet`].
///
/// ```text
/// robocal_stages::inputs! {
///     /// Inputs of `laser_plane`.
///     pub struct Inputs<'a> {
///         pub camera: &'a CameraEstimate,
///         pub stripes: Option<&'a StripeCentres>,
///     }
/// }
/// ```
#[macro_export]
macro_rules! inputs {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident<$a:lifetime> {
            $($(#[$fmeta:meta])* $fvis:vis $field:ident: $ty:ty),* $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis struct $name<$a> {
            $($(#[$fmeta])* $fvis $field: $ty,)*
        }

        impl<$a> $crate::stage::InputSet<$a> for $name<$a> {
            const PORTS: &'static [$crate::stage::Port] = &[$($crate::stage::Port {
                name: stringify!($field),
                ty: <$ty as $crate::stage::Slot<$a>>::TY,
                optional: <$ty as $crate::stage::Slot<$a>>::OPTIONAL,
            }),*];

            fn take(
                values: &[Option<&$a $crate::vocab::Value>],
            ) -> std::result::Result<Self, &'static str> {
                let mut values = values.iter().copied();
                Ok(Self {
                    $($field: <$ty as $crate::stage::Slot<$a>>::take(values.next().flatten())
                        .ok_or(stringify!($field))?,)*
                })
            }
        }
    };
}

/// Declares a stage's output struct: each field a port of its vocabulary type; the struct
/// implements [`OutputSet`].
#[macro_export]
macro_rules! outputs {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $($(#[$fmeta:meta])* $fvis:vis $field:ident: $ty:ty),* $(,)?
        }
    ) => {
        $(#[$meta])*
        $vis struct $name {
            $($(#[$fmeta])* $fvis $field: $ty,)*
        }

        impl $crate::stage::OutputSet for $name {
            const PORTS: &'static [$crate::stage::Port] = &[$($crate::stage::Port::required(
                stringify!($field),
                <$ty as $crate::vocab::PortType>::NAME,
            )),*];

            fn into_values(self) -> Vec<$crate::vocab::Value> {
                vec![$($crate::vocab::PortType::into_value(self.$field)),*]
            }
        }
    };
}

/// How a kind runs as a graph node: its params (as the config's JSON-like value), the values
/// on its input ports in their declared order (`None` where absent), and its outputs in the
/// order of its declared output ports.
pub type NodeFn = fn(&Ctx<'_>, &serde_json::Value, &[Option<&Value>]) -> Result<Vec<Value>>;

/// What the registry knows of a stage kind: enough to validate a config, print its schema
/// and run it as a node. Made from the [`Stage`] impl by [`info`].
#[derive(Clone, Copy)]
pub struct KindInfo {
    pub kind: &'static str,
    pub summary: &'static str,
    pub inputs: &'static [Port],
    pub outputs: &'static [Port],
    /// Checks a `params:` value against the kind's params.
    pub check: fn(&serde_json::Value) -> std::result::Result<(), ParamsError>,
    /// The params struct's JSON Schema.
    pub schema: fn(&mut schemars::SchemaGenerator) -> schemars::Schema,
    /// Runs the kind on one session.
    pub run: NodeFn,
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

/// The registry's entry of stage `S`.
pub const fn info<S: Stage>() -> KindInfo {
    KindInfo {
        kind: S::KIND,
        summary: S::SUMMARY,
        inputs: <S::Inputs<'static> as InputSet<'static>>::PORTS,
        outputs: <S::Outputs as OutputSet>::PORTS,
        check: check_params::<S>,
        schema: schema::<S::Params>,
        run: run_node::<S>,
    }
}

fn check_params<S: Stage>(value: &serde_json::Value) -> std::result::Result<(), ParamsError> {
    S::check(&params::<S::Params>(value)?)
}

fn run_node<'v, S: Stage>(
    ctx: &Ctx<'_>,
    value: &serde_json::Value,
    values: &[Option<&'v Value>],
) -> Result<Vec<Value>> {
    let p: S::Params = params(value).map_err(|e| Error::Params {
        kind: S::KIND,
        message: e.message.clone(),
    })?;
    S::check(&p).map_err(|e| Error::Params {
        kind: S::KIND,
        message: e.message,
    })?;
    let inputs = <S::Inputs<'v> as InputSet<'v>>::take(values).map_err(|port| Error::Wiring {
        kind: S::KIND,
        port,
    })?;
    Ok(S::run(ctx, &p, inputs)?.into_values())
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

impl ParamsError {
    /// A problem with the field `key` of the params.
    pub fn at(key: &str, message: impl Into<String>) -> Self {
        Self {
            path: vec![PathStep::Key(key.into())],
            message: message.into(),
        }
    }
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

/// [`KindInfo::schema`] for a params struct.
pub fn schema<P: schemars::JsonSchema>(g: &mut schemars::SchemaGenerator) -> schemars::Schema {
    g.subschema_for::<P>()
}
