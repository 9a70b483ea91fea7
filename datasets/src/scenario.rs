//! Multi-night scenarios: one station recorded night after night while its calibration drifts.
//!
//! A scenario file (YAML, `configs/scenarios/*.yaml`) names a preset, a first night and a
//! number of nights, the noise, and a list of drifts. Each drift moves one parameter of the
//! cell by `value × profile(night)`, nights counted from 0:
//!
//! - `linear`: `value × night` (a slow creep, e.g. the laser plane tilting as the cell warms);
//! - `step`: `value` from night `night` on (a knock, e.g. X after a collision);
//! - `sinusoid`: `value × sin(2π·night / period_nights + phase_deg)` (following temperature).
//!
//! Parameters: `focal_rel` (fu and fv scale by 1 + v), `principal_point_px` [du, dv], `k1`,
//! `hand_eye_t_mm` [3] and `hand_eye_rot_deg` [3] (a rotation vector in degrees, applied in the
//! flange frame), `robot_world_t_mm`, `robot_world_rot_deg` (in the base frame),
//! `laser_plane_rot_deg` [3] (the plane turns about the point where it meets the optical axis),
//! `laser_plane_d_mm` [1], `theta0_deg` [6] (added to the true θ0 errors).

use std::path::{Path, PathBuf};

use nalgebra::{UnitQuaternion, Vector3};
use robocal_core::geometry::Iso3;
use robocal_core::session::Timestamp;
use serde::Deserialize;

use crate::preset::Cell;
use crate::simulate::{Options, write_session};
use crate::{Error, Result};

/// What drifts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Param {
    FocalRel,
    PrincipalPointPx,
    K1,
    HandEyeTMm,
    HandEyeRotDeg,
    RobotWorldTMm,
    RobotWorldRotDeg,
    LaserPlaneRotDeg,
    LaserPlaneDMm,
    Theta0Deg,
}

impl Param {
    fn len(self) -> usize {
        match self {
            Param::FocalRel | Param::K1 | Param::LaserPlaneDMm => 1,
            Param::PrincipalPointPx => 2,
            Param::Theta0Deg => 6,
            _ => 3,
        }
    }
}

/// How a drift evolves over nights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    Linear,
    Step,
    Sinusoid,
}

/// One drifting parameter.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drift {
    pub param: Param,
    pub value: Vec<f64>,
    pub profile: Profile,
    /// `step`: the first night (0-based) with the step.
    pub night: Option<usize>,
    /// `sinusoid`: period in nights, and phase.
    pub period_nights: Option<f64>,
    #[serde(default)]
    pub phase_deg: f64,
}

/// A scenario file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub preset: String,
    pub station: String,
    pub sensor: String,
    /// RFC 3339 time of the first night's session; later nights follow at 24 h intervals.
    pub start: String,
    pub nights: usize,
    #[serde(default = "one")]
    pub seed: u64,
    #[serde(default = "eight")]
    pub poses: usize,
    #[serde(default = "sixty")]
    pub scan_frames: usize,
    #[serde(default = "one_and_a_half")]
    pub pixel_sigma: f64,
    #[serde(default)]
    pub encoder_sigma_deg: f64,
    #[serde(default)]
    pub theta0_error_deg: [f64; 6],
    #[serde(default)]
    pub drift: Vec<Drift>,
}

fn one() -> u64 {
    1
}
fn eight() -> usize {
    8
}
fn sixty() -> usize {
    60
}
fn one_and_a_half() -> f64 {
    1.5
}

/// A checked scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub file: ScenarioFile,
    pub start: Timestamp,
    pub path: PathBuf,
}

impl Drift {
    /// The drift's multiplier of `value` on night `k`.
    pub fn factor(&self, k: usize) -> f64 {
        match self.profile {
            Profile::Linear => k as f64,
            Profile::Step => f64::from(u8::from(k >= self.night.unwrap_or(usize::MAX))),
            Profile::Sinusoid => {
                let period = self.period_nights.unwrap_or(1.0);
                (std::f64::consts::TAU * k as f64 / period + self.phase_deg.to_radians()).sin()
            }
        }
    }
}

fn rot_deg(v: &[f64]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(Vector3::new(v[0], v[1], v[2]) * std::f64::consts::PI / 180.0)
}

impl Scenario {
    /// Reads and checks a scenario file.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// Parses scenario text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let bad = |msg: String| Error::Scenario(format!("{}: {msg}", path.display()));
        let file: ScenarioFile = serde_saphyr::from_str(text).map_err(|e| bad(e.to_string()))?;
        let start = Timestamp::parse(&file.start).map_err(|e| bad(format!("`start`: {e}")))?;
        Cell::preset(&file.preset).map_err(|e| bad(e.to_string()))?;
        if file.nights == 0 {
            return Err(bad("`nights` must be at least 1".into()));
        }
        for (i, d) in file.drift.iter().enumerate() {
            if d.value.len() != d.param.len() {
                return Err(bad(format!(
                    "drift[{i}]: `{:?}` takes {} values, found {}",
                    d.param,
                    d.param.len(),
                    d.value.len()
                )));
            }
            if d.value.iter().any(|x| !x.is_finite()) {
                return Err(bad(format!("drift[{i}]: values must be finite")));
            }
            match d.profile {
                Profile::Step if d.night.is_none() => {
                    return Err(bad(format!("drift[{i}]: a `step` needs `night`")));
                }
                Profile::Sinusoid if d.period_nights.is_none_or(|p| p <= 0.0) => {
                    return Err(bad(format!(
                        "drift[{i}]: a `sinusoid` needs a positive `period_nights`"
                    )));
                }
                _ => {}
            }
        }
        Ok(Self {
            file,
            start,
            path: path.to_path_buf(),
        })
    }

    /// The cell and options of night `k`.
    pub fn night(&self, k: usize) -> Result<(Cell, Options)> {
        let f = &self.file;
        let mut cell = Cell::preset(&f.preset)?;
        let mut theta0 = f.theta0_error_deg;
        for d in &f.drift {
            let s = d.factor(k);
            let v: Vec<f64> = d.value.iter().map(|x| x * s).collect();
            apply(&mut cell, &mut theta0, d.param, &v);
        }
        let mut opts = Options::new(f.seed.wrapping_add(k as u64 * 7919));
        opts.poses = f.poses;
        opts.scan_frames = f.scan_frames;
        opts.pixel_sigma = f.pixel_sigma;
        opts.encoder_sigma_deg = f.encoder_sigma_deg;
        opts.theta0_error_deg = theta0;
        opts.recorded_at = Timestamp::from_unix(self.start.unix_seconds + 86_400 * k as i64);
        opts.station = f.station.clone();
        opts.sensor = f.sensor.clone();
        Ok((cell, opts))
    }

    /// Writes every night's session under `out` and returns their directories.
    pub fn write_archive(&self, out: &Path) -> Result<Vec<PathBuf>> {
        (0..self.file.nights)
            .map(|k| {
                let (cell, opts) = self.night(k)?;
                write_session(&cell, &opts, out)
            })
            .collect()
    }
}

fn apply(cell: &mut Cell, theta0: &mut [f64; 6], p: Param, v: &[f64]) {
    let v3 = || Vector3::new(v[0], v[1], v[2]);
    match p {
        Param::FocalRel => {
            cell.camera.intrinsics.fu *= 1.0 + v[0];
            cell.camera.intrinsics.fv *= 1.0 + v[0];
        }
        Param::PrincipalPointPx => {
            cell.camera.intrinsics.u0 += v[0];
            cell.camera.intrinsics.v0 += v[1];
        }
        Param::K1 => cell.camera.distortion.k1 += v[0],
        Param::HandEyeTMm => cell.hand_eye.translation.vector += v3(),
        Param::HandEyeRotDeg => cell.hand_eye.rotation = rot_deg(v) * cell.hand_eye.rotation,
        Param::RobotWorldTMm => cell.robot_world.translation.vector += v3(),
        Param::RobotWorldRotDeg => {
            let r = rot_deg(v);
            cell.robot_world =
                Iso3::from_parts(cell.robot_world.translation, r * cell.robot_world.rotation);
        }
        Param::LaserPlaneRotDeg => {
            let plane = &mut cell.laser_plane;
            let pivot = Vector3::new(0.0, 0.0, -plane.d_mm / plane.normal.z);
            plane.normal = rot_deg(v) * plane.normal;
            plane.d_mm = -plane.normal.dot(&pivot);
        }
        Param::LaserPlaneDMm => cell.laser_plane.d_mm += v[0],
        Param::Theta0Deg => {
            for (t, x) in theta0.iter_mut().zip(v) {
                *t += x;
            }
        }
    }
}
