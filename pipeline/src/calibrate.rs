//! One session through the nightly graph: what `robocal calibrate` and `robocal evaluate` run.
//!
//! The graph is `configs/nightly.yaml`'s, embedded in the binary ([`DEFAULT_CONFIG`]) or read
//! from another config, planned with the command line's overrides and run by the same executor
//! as `robocal run` ([`crate::exec`]), so the two give the same calibration.

use std::path::Path;
use std::sync::Arc;

use robocal_core::session::Session;
use robocal_core::solve::joint::KinematicsModel;
use robocal_core::solve::params::DistortionModel;
use robocal_core::{Diagnostic, Diagnostics};
use robocal_stages::vocab::{Calibration, PortType, Scan};

use crate::config::{self, Loaded};
use crate::dag::{self, Plan};
use crate::exec::{self, Failure};

/// `configs/nightly.yaml` as shipped: the default graph of `robocal calibrate`.
pub const DEFAULT_CONFIG: &str = include_str!("../../configs/nightly.yaml");

/// What the command line changes in the graph's params.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Overrides {
    /// The distortion model of every `intrinsics` and `joint_refine` node.
    pub distortion: Option<DistortionModel>,
    /// `kinematics: theta0` on every `joint_refine` node.
    pub kinematics: bool,
}

/// The default graph, or `config`'s, with the overrides applied to its nodes' params, planned.
pub fn plan(config: Option<&Path>, overrides: &Overrides) -> Result<(Loaded, Plan), Diagnostics> {
    let mut loaded = match config {
        Some(file) => config::load(file)?,
        // Its archive and output paths read the environment, which does not matter here.
        None => config::load_text(Path::new("configs/nightly.yaml"), DEFAULT_CONFIG, &|_| None)?,
    };
    for node in &mut loaded.config.stages {
        let mut set = |key: &str, value: serde_json::Value| {
            if !node.params.is_object() {
                node.params = serde_json::json!({});
            }
            if let Some(m) = node.params.as_object_mut() {
                m.insert(key.to_string(), value);
            }
        };
        match node.kind.as_str() {
            "intrinsics" | "joint_refine" => {
                if let Some(d) = overrides.distortion {
                    set("distortion", serde_json::json!(d));
                }
                if node.kind == "joint_refine" && overrides.kinematics {
                    set("kinematics", serde_json::json!(KinematicsModel::Theta0));
                }
            }
            _ => {}
        }
    }
    let plan = dag::plan(&loaded).map_err(|invalid| invalid.errors)?;
    if plan.table("calibrations").is_none() {
        return Err(Diagnostics(vec![Diagnostic::file(
            &loaded.file,
            "the graph writes no `calibrations` table: nothing says which node output is the calibration",
        )]));
    }
    Ok((loaded, plan))
}

/// A session's calibration and its scan.
#[derive(Debug, Clone)]
pub struct Calibrated {
    pub calibration: Arc<Calibration>,
    /// The scan of the reference sphere: `None` when the session has none; the error of the
    /// stage that could not measure it (the calibration stands without it).
    pub scan: Option<Result<Arc<Scan>, String>>,
    /// Seconds per node.
    pub seconds: Vec<(String, f64)>,
}

/// Runs `plan` on `session`: its calibration (the `calibrations` table's output) and its scan
/// (the `spheres` table's), or the failure that left it without a calibration.
pub fn run(plan: &Plan, session: &Session) -> Result<Calibrated, Failure> {
    let outcome = exec::execute(plan, session);
    let calibration = outcome
        .table_value(plan, "calibrations")
        .and_then(Calibration::shared);
    let Some(calibration) = calibration else {
        return Err(outcome.failures.first().cloned().unwrap_or(Failure {
            stage: "calibrations".into(),
            error: "the graph produced no calibration (its inputs were absent)".into(),
            file: None,
            pose: None,
        }));
    };
    let scan = match outcome.table_value(plan, "spheres").and_then(Scan::shared) {
        Some(s) => Some(Ok(s)),
        None => outcome.failures.first().map(|f| Err(f.error.clone())),
    };
    Ok(Calibrated {
        calibration,
        scan,
        seconds: outcome.seconds.clone(),
    })
}
