//! The stage plugin interface.
//!
//! A stage is a unit type implementing [`Stage`]: a kind name (what the YAML pipeline calls it),
//! a params struct (serde, unknown fields refused, every field defaulted), a typed input and a
//! typed output. Stages do not know each other; the order they run in is the caller's
//! ([`crate::calibrate`] runs them in their natural order; the pipeline's DAG will wire them by
//! their ports). Every stage is listed once, in [`crate::registry`].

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

/// A port of a stage kind: its name and the type that flows through it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Port {
    pub name: &'static str,
    pub ty: &'static str,
}

/// What the registry knows of a stage kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KindInfo {
    pub kind: &'static str,
    pub summary: &'static str,
    pub inputs: &'static [Port],
    pub outputs: &'static [Port],
}

/// Shorthand for a port list entry.
pub const fn port(name: &'static str, ty: &'static str) -> Port {
    Port { name, ty }
}
