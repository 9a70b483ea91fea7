//! The `drift:` section of a pipeline configuration: how `robocal drift` judges the nightly
//! calibrations (baseline, step and trend detectors, tolerances, plots).
//!
//! ```yaml
//! drift:
//!   baseline: {nights: 5}               # or {session: cell-2-2026-11-01}
//!   step: {window: 5, min_nights: 3, threshold: 6}
//!   trend: {min_nights: 10, threshold_z: 4}
//!   tolerances:                         # in each parameter's unit
//!     plane_normal_angle_deg: 0.02
//!     x_translation_distance_mm: 0.05
//!     ps_mm: 0.02
//!   coverage_factor: 2                  # out of tolerance: beyond it by 2 standard uncertainties
//! ```
//!
//! Parameter names are those of `crate::tables::parameters`; a name that is not one of them
//! is an error at its line and column.

use std::collections::BTreeMap;

use robocal_core::Diagnostic;
use robocal_core::session::yaml::Node;
use robocal_stages::stage::PathStep;
use schemars::JsonSchema;
use serde::Deserialize;

use super::yaml;
use crate::tables::parameters::{PARAMETERS, parameter};

/// How drift is judged.
#[derive(Debug, Clone, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Drift {
    /// Run the drift analysis after every whole-archive `robocal run` (not after a shard's:
    /// run `robocal drift` once all shards are done).
    pub after_run: bool,
    pub baseline: Baseline,
    pub step: Step,
    pub trend: Trend,
    /// Largest allowed departure, in the parameter's unit: from the baseline, or from zero for
    /// the size error `ps_mm` and the derived distances and angles.
    pub tolerances: BTreeMap<String, f64>,
    /// The coverage factor k of the decision rule: a night is out of tolerance when its
    /// departure exceeds the tolerance by more than k times its standard uncertainty (ISO
    /// 14253-1: non-conformance proven). 0 compares the departure with the tolerance alone.
    pub coverage_factor: f64,
    /// The parameters analysed (default: all of them).
    pub parameters: Option<Vec<String>>,
    /// Draw a plot per parameter and a dashboard per station (PNG and SVG).
    pub plots: bool,
}

impl Default for Drift {
    fn default() -> Self {
        Self {
            after_run: true,
            baseline: Baseline::default(),
            step: Step::default(),
            trend: Trend::default(),
            tolerances: BTreeMap::new(),
            coverage_factor: 2.0,
            parameters: None,
            plots: true,
        }
    }
}

/// What each night is compared with.
#[derive(Debug, Clone, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Baseline {
    /// The median of a station and sensor's first `nights` nights.
    pub nights: usize,
    /// Or one pinned session (its `session_id`), for every station and sensor it belongs to.
    pub session: Option<String>,
}

impl Default for Baseline {
    fn default() -> Self {
        Self {
            nights: 5,
            session: None,
        }
    }
}

/// The step (change-point) detector: a two-sample test on a sliding window, with a slope
/// common to both sides so that a slow drift is not taken for a step.
#[derive(Debug, Clone, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Step {
    /// Nights on each side of a candidate step.
    pub window: usize,
    /// Nights needed on each side before a step is reported.
    pub min_nights: usize,
    /// The level change, in multiples of its own standard error, that makes a step.
    pub threshold: f64,
}

impl Default for Step {
    fn default() -> Self {
        Self {
            window: 5,
            min_nights: 3,
            threshold: 6.0,
        }
    }
}

/// The trend detector: Theil–Sen slope, Mann–Kendall significance, within the segments
/// between steps.
#[derive(Debug, Clone, PartialEq, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct Trend {
    /// Nights needed before a trend is reported.
    pub min_nights: usize,
    /// The Mann–Kendall z (normal quantile) that makes a trend.
    pub threshold_z: f64,
}

impl Default for Trend {
    fn default() -> Self {
        Self {
            min_nights: 10,
            threshold_z: 4.0,
        }
    }
}

/// The section's problems, each at its place in `root` (the document).
pub fn check(d: &Drift, root: &Node, file: &std::path::Path) -> Vec<Diagnostic> {
    let mut out = Vec::new();
    let base = [PathStep::Key("drift".into())];
    let at = |path: &[&str], key: Option<&str>, message: String| {
        let mut p: Vec<PathStep> = base.to_vec();
        p.extend(path.iter().map(|s| PathStep::Key((*s).into())));
        let n = match key {
            Some(k) => yaml::locate_key(root, &p, k).unwrap_or(yaml::locate(root, &p)),
            None => yaml::locate(root, &p),
        };
        Diagnostic::at(file, n.line, n.column, message)
    };
    let known = || {
        PARAMETERS
            .iter()
            .map(|p| p.name)
            .collect::<Vec<_>>()
            .join(", ")
    };
    for (name, tol) in &d.tolerances {
        if parameter(name).is_none() {
            out.push(at(
                &["tolerances"],
                Some(name),
                format!(
                    "unknown parameter `{name}` in `drift.tolerances`; known: {}",
                    known()
                ),
            ));
        } else if !(tol.is_finite() && *tol > 0.0) {
            out.push(at(
                &["tolerances", name],
                None,
                format!("`drift.tolerances.{name}` must be a positive number, found {tol}"),
            ));
        }
    }
    if let Some(list) = &d.parameters {
        for (i, name) in list.iter().enumerate() {
            if parameter(name).is_none() {
                let mut p: Vec<PathStep> = base.to_vec();
                p.push(PathStep::Key("parameters".into()));
                p.push(PathStep::Index(i));
                let n = yaml::locate(root, &p);
                out.push(Diagnostic::at(
                    file,
                    n.line,
                    n.column,
                    format!(
                        "unknown parameter `{name}` in `drift.parameters`; known: {}",
                        known()
                    ),
                ));
            }
        }
    }
    if d.baseline.nights == 0 && d.baseline.session.is_none() {
        out.push(at(
            &["baseline", "nights"],
            None,
            "`drift.baseline.nights` must be at least 1".into(),
        ));
    }
    if d.step.min_nights < 2 || d.step.window < d.step.min_nights {
        out.push(at(
            &["step"],
            None,
            format!(
                "`drift.step` needs 2 <= min_nights <= window, found min_nights {} and window {}",
                d.step.min_nights, d.step.window
            ),
        ));
    }
    if !(d.step.threshold.is_finite() && d.step.threshold > 0.0) {
        out.push(at(
            &["step", "threshold"],
            None,
            "`drift.step.threshold` must be a positive number".into(),
        ));
    }
    if !(d.coverage_factor.is_finite() && d.coverage_factor >= 0.0) {
        out.push(at(
            &["coverage_factor"],
            None,
            "`drift.coverage_factor` must be a number of 0 or more".into(),
        ));
    }
    if d.trend.min_nights < 3 {
        out.push(at(
            &["trend", "min_nights"],
            None,
            "`drift.trend.min_nights` must be at least 3".into(),
        ));
    }
    if !(d.trend.threshold_z.is_finite() && d.trend.threshold_z > 0.0) {
        out.push(at(
            &["trend", "threshold_z"],
            None,
            "`drift.trend.threshold_z` must be a positive number".into(),
        ));
    }
    out
}
