//! The output tables: their columns, and the rows of a session's results.
//!
//! Layout: `OUT/<table>/date=YYYY-MM-DD/part-<key>.parquet`, hive-partitioned by the
//! session's UTC date (`recorded_at`); `<key>` is derived from the session's path in the
//! archive, so a session always lands in the same file and a rerun replaces it. Every
//! per-session table starts with `session_id, station, sensor, recorded_at`. Units are in the
//! column names (`_mm`, `_rad`, `_px`); `_sd` columns are one standard deviation.
//! docs/tables.md documents every column.

pub mod parameters;
pub mod parquet;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use robocal_stages::calibrate::{Calibration, Scan};
use robocal_stages::geometry::{Iso3, rotvec};
use robocal_stages::session::SessionMeta;

pub use self::parquet::{Cell, Column, Kind};

const fn col(name: &'static str, kind: Kind) -> Column {
    Column {
        name,
        kind,
        nullable: true,
    }
}

const fn key(name: &'static str, kind: Kind) -> Column {
    Column {
        name,
        kind,
        nullable: false,
    }
}

/// The names of every table, in the order docs/tables.md lists them.
pub const TABLES: &[&str] = &["calibrations", "poses", "spheres", "failures", "runs"];

macro_rules! columns {
    ($name:ident: $($c:expr),* $(,)?) => {
        pub const $name: &[Column] = &[$($c),*];
    };
}

columns!(CALIBRATIONS:
    key("session_id", Kind::Str), key("station", Kind::Str), key("sensor", Kind::Str),
    key("recorded_at", Kind::Timestamp), key("status", Kind::Str),
    col("fu_px", Kind::F64), col("fu_px_sd", Kind::F64), col("fv_px", Kind::F64), col("fv_px_sd", Kind::F64),
    col("u0_px", Kind::F64), col("u0_px_sd", Kind::F64), col("v0_px", Kind::F64), col("v0_px_sd", Kind::F64),
    col("k1", Kind::F64), col("k1_sd", Kind::F64), col("k2", Kind::F64), col("k2_sd", Kind::F64),
    col("p1", Kind::F64), col("p1_sd", Kind::F64), col("p2", Kind::F64), col("p2_sd", Kind::F64),
    col("x_rx_rad", Kind::F64), col("x_rx_rad_sd", Kind::F64), col("x_ry_rad", Kind::F64), col("x_ry_rad_sd", Kind::F64),
    col("x_rz_rad", Kind::F64), col("x_rz_rad_sd", Kind::F64), col("x_tx_mm", Kind::F64), col("x_tx_mm_sd", Kind::F64),
    col("x_ty_mm", Kind::F64), col("x_ty_mm_sd", Kind::F64), col("x_tz_mm", Kind::F64), col("x_tz_mm_sd", Kind::F64),
    col("z_rx_rad", Kind::F64), col("z_rx_rad_sd", Kind::F64), col("z_ry_rad", Kind::F64), col("z_ry_rad_sd", Kind::F64),
    col("z_rz_rad", Kind::F64), col("z_rz_rad_sd", Kind::F64), col("z_tx_mm", Kind::F64), col("z_tx_mm_sd", Kind::F64),
    col("z_ty_mm", Kind::F64), col("z_ty_mm_sd", Kind::F64), col("z_tz_mm", Kind::F64), col("z_tz_mm_sd", Kind::F64),
    col("plane_nx", Kind::F64), col("plane_nx_sd", Kind::F64), col("plane_ny", Kind::F64), col("plane_ny_sd", Kind::F64),
    col("plane_nz", Kind::F64), col("plane_nz_sd", Kind::F64), col("plane_d_mm", Kind::F64), col("plane_d_mm_sd", Kind::F64),
    col("plane_tilt_sd_rad", Kind::F64),
    col("theta0_1_correction_deg", Kind::F64), col("theta0_1_correction_deg_sd", Kind::F64),
    col("theta0_2_correction_deg", Kind::F64), col("theta0_2_correction_deg_sd", Kind::F64),
    col("theta0_3_correction_deg", Kind::F64), col("theta0_3_correction_deg_sd", Kind::F64),
    col("theta0_4_correction_deg", Kind::F64), col("theta0_4_correction_deg_sd", Kind::F64),
    col("theta0_5_correction_deg", Kind::F64), col("theta0_5_correction_deg_sd", Kind::F64),
    col("theta0_6_correction_deg", Kind::F64), col("theta0_6_correction_deg_sd", Kind::F64),
    key("reprojection_rms_px", Kind::F64), col("plane_fit_rms_mm", Kind::F64), col("plane_points", Kind::I64),
    col("circle_sigma_px", Kind::F64), col("stripe_sigma_px", Kind::F64),
    key("poses_used", Kind::I64), key("poses_total", Kind::I64), key("robot_inaccurate", Kind::Bool),
    key("warnings", Kind::StrList),
    key("robocal_version", Kind::Str), key("config_hash", Kind::Str), key("input_hash", Kind::Str),
);

columns!(POSES:
    key("session_id", Kind::Str), key("station", Kind::Str), key("sensor", Kind::Str),
    key("recorded_at", Kind::Timestamp), key("pose", Kind::I64), key("used", Kind::Bool), col("reason", Kind::Str),
    col("rx_rad", Kind::F64), col("ry_rad", Kind::F64), col("rz_rad", Kind::F64),
    col("tx_mm", Kind::F64), col("ty_mm", Kind::F64), col("tz_mm", Kind::F64),
    col("reprojection_rms_px", Kind::F64), key("circles", Kind::I64),
    col("stripe_points", Kind::I64), col("stripe_rms_px", Kind::F64), col("stripe_problem", Kind::Str),
);

columns!(SPHERES:
    key("session_id", Kind::Str), key("station", Kind::Str), key("sensor", Kind::Str),
    key("recorded_at", Kind::Timestamp),
    key("center_x_mm", Kind::F64), key("center_x_mm_sd", Kind::F64),
    key("center_y_mm", Kind::F64), key("center_y_mm_sd", Kind::F64),
    key("center_z_mm", Kind::F64), key("center_z_mm_sd", Kind::F64),
    key("diameter_mm", Kind::F64), key("diameter_mm_sd", Kind::F64),
    col("reference_diameter_mm", Kind::F64), col("reference_uncertainty_mm", Kind::F64),
    col("ps_mm", Kind::F64), key("pf_mm", Kind::F64), key("rms_mm", Kind::F64),
    key("points_used", Kind::I64), key("points_rejected", Kind::I64),
    key("frames", Kind::I64), key("frames_without_stripe", Kind::I64),
);

columns!(FAILURES:
    key("session_id", Kind::Str), col("station", Kind::Str), col("sensor", Kind::Str),
    col("recorded_at", Kind::Timestamp), key("session_dir", Kind::Str),
    key("stage", Kind::Str), key("error", Kind::Str), col("file", Kind::Str),
    key("robocal_version", Kind::Str), key("config_hash", Kind::Str), key("input_hash", Kind::Str),
);

columns!(RUNS:
    key("run_id", Kind::Str), key("started_at", Kind::Timestamp), key("finished_at", Kind::Timestamp),
    key("archive", Kind::Str), key("out", Kind::Str), key("config_file", Kind::Str),
    key("config_hash", Kind::Str), key("robocal_version", Kind::Str), col("shard", Kind::Str),
    key("sessions_seen", Kind::I64), key("processed", Kind::I64), key("skipped", Kind::I64),
    key("failed", Kind::I64), key("stage_seconds", Kind::StageTimes),
);

/// The columns of a table by name.
pub fn columns(table: &str) -> Option<&'static [Column]> {
    Some(match table {
        "calibrations" => CALIBRATIONS,
        "poses" => POSES,
        "spheres" => SPHERES,
        "failures" => FAILURES,
        "runs" => RUNS,
        _ => return None,
    })
}

fn f(x: f64) -> Cell {
    Cell::F64(Some(x))
}

fn fo(x: Option<f64>) -> Cell {
    Cell::F64(x)
}

fn s(x: &str) -> Cell {
    Cell::Str(Some(x.to_string()))
}

fn count(n: usize) -> Cell {
    Cell::I64(Some(i64::try_from(n).unwrap_or(i64::MAX)))
}

/// Microseconds since the epoch of a session's `recorded_at`.
pub fn micros(meta: &SessionMeta) -> i64 {
    let t = &meta.recorded_at;
    t.unix_seconds
        .saturating_mul(1_000_000)
        .saturating_add(i64::from(t.nanos / 1000))
}

fn session_cells(meta: &SessionMeta) -> Vec<Cell> {
    vec![
        s(&meta.session_id),
        s(&meta.station),
        s(&meta.sensor),
        Cell::Timestamp(Some(micros(meta))),
    ]
}

/// Where the table rows of a session come from.
pub struct Provenance<'a> {
    pub config_hash: &'a str,
    pub input_hash: &'a str,
}

/// The standard deviations of a rotation vector's components, from the covariance of a
/// rotation perturbation δ about the left frame's axes (R' = exp(δ)·R), by the rotation
/// vector's Jacobian (central differences).
fn rotvec_sd(rotation: &UnitQuaternion<f64>, cov: &Matrix3<f64>) -> [f64; 3] {
    let h = 1e-6;
    let mut j = Matrix3::zeros();
    for k in 0..3 {
        let mut e = Vector3::zeros();
        e[k] = h;
        let plus = rotvec(&(UnitQuaternion::from_scaled_axis(e) * rotation));
        let minus = rotvec(&(UnitQuaternion::from_scaled_axis(-e) * rotation));
        j.set_column(k, &((plus - minus) / (2.0 * h)));
    }
    let c = j * cov * j.transpose();
    std::array::from_fn(|k| c[(k, k)].max(0.0).sqrt())
}

/// Six (value, sd) pairs of a transform: rotation vector (rad), translation (mm).
fn transform_cells(t: Option<&Iso3>, sd: Option<[f64; 6]>, cov: Option<Matrix3<f64>>) -> Vec<Cell> {
    let Some(t) = t else {
        return vec![Cell::F64(None); 12];
    };
    let r = rotvec(&t.rotation);
    let tr = t.translation.vector;
    let rsd: Option<[f64; 3]> = match (cov, sd) {
        (Some(c), _) => Some(rotvec_sd(&t.rotation, &c)),
        (None, Some(s)) => Some(rotvec_sd(
            &t.rotation,
            &Matrix3::from_diagonal(&Vector3::new(s[0] * s[0], s[1] * s[1], s[2] * s[2])),
        )),
        (None, None) => None,
    };
    let mut cells = Vec::with_capacity(12);
    for k in 0..3 {
        cells.push(f(r[k]));
        cells.push(fo(rsd.map(|s| s[k])));
    }
    for k in 0..3 {
        cells.push(f(tr[k]));
        cells.push(fo(sd.map(|s| s[3 + k])));
    }
    cells
}

/// The calibrations row of a session. `status` is `ok`, or `partial` when a later stage of
/// the session failed (its `failures` rows say which).
pub fn calibration_row(
    meta: &SessionMeta,
    cal: &Calibration,
    status: &str,
    p: &Provenance<'_>,
) -> Vec<Cell> {
    let r = &cal.refined;
    let k = r.camera.intrinsics;
    let d = r.camera.distortion;
    let csd = r.camera_sd;
    let mut row = session_cells(meta);
    row.push(s(status));
    for (v, sd) in [
        (k.fu, csd[0]),
        (k.fv, csd[1]),
        (k.u0, csd[2]),
        (k.v0, csd[3]),
        (d.k1, csd[4]),
        (d.k2, csd[5]),
        (d.p1, csd[6]),
        (d.p2, csd[7]),
    ] {
        row.push(f(v));
        row.push(f(sd));
    }
    let rot_cov = |c: &Option<nalgebra::DMatrix<f64>>, at: usize| {
        c.as_ref()
            .filter(|c| c.nrows() >= at + 3)
            .map(|c| Matrix3::from_fn(|i, j| c[(at + i, at + j)]))
    };
    row.extend(transform_cells(
        r.hand_eye.as_ref(),
        r.hand_eye_sd,
        rot_cov(&r.hand_eye_cov, 0),
    ));
    row.extend(transform_cells(
        r.robot_world.as_ref(),
        r.robot_world_sd,
        rot_cov(&r.hand_eye_cov, 6),
    ));
    match (&r.plane, r.plane_sd, r.plane_basis) {
        (Some((n, dd)), sd, basis) => {
            // n moves by a·e1 + b·e2 for tilts (a, b) about the two axes across it.
            let cov2 = r
                .plane_cov
                .as_ref()
                .filter(|c| c.nrows() >= 2)
                .map(|c| nalgebra::Matrix2::new(c[(0, 0)], c[(0, 1)], c[(1, 0)], c[(1, 1)]))
                .or(sd.map(|s| nalgebra::Matrix2::new(s[0] * s[0], 0.0, 0.0, s[1] * s[1])));
            let nsd: Option<[f64; 3]> = match (cov2, basis) {
                (Some(c), Some((e1, e2))) => Some(std::array::from_fn(|j| {
                    let g = nalgebra::Vector2::new(e1[j], e2[j]);
                    (g.transpose() * c * g)[(0, 0)].max(0.0).sqrt()
                })),
                _ => None,
            };
            for j in 0..3 {
                row.push(f(n[j]));
                row.push(fo(nsd.map(|s| s[j])));
            }
            row.push(f(*dd));
            row.push(fo(sd.map(|s| s[2])));
            row.push(fo(cov2.map(|c| c.trace().max(0.0).sqrt())));
        }
        _ => row.extend(vec![Cell::F64(None); 9]),
    }
    // θ0 corrections: null when not estimated, or held as not identifiable.
    let kin = r.kinematics.as_ref();
    for j in 0..6 {
        row.push(fo(kin.and_then(|k| k.theta0_correction_deg[j])));
        row.push(fo(kin.and_then(|k| k.theta0_correction_sd_deg[j])));
    }
    row.push(f(r.rms_px));
    row.push(fo(cal.plane_alone.as_ref().map(|p| p.fit_rms_mm)));
    row.push(Cell::I64(
        cal.plane_alone
            .as_ref()
            .map(|p| i64::try_from(p.points).unwrap_or(i64::MAX)),
    ));
    row.push(f(r.circle_sigma_px));
    row.push(fo(r.stripe_sigma_px));
    row.push(count(cal.views.len()));
    row.push(count(cal.poses.len()));
    row.push(Cell::Bool(Some(cal.robot_inaccurate)));
    row.push(Cell::StrList(cal.warnings.clone()));
    row.push(s(env!("CARGO_PKG_VERSION")));
    row.push(s(p.config_hash));
    row.push(s(p.input_hash));
    row
}

/// The poses rows of a session: one per board image, used or not.
pub fn pose_rows(meta: &SessionMeta, cal: &Calibration) -> Vec<Vec<Cell>> {
    let r = &cal.refined;
    let mut used = 0usize;
    cal.poses
        .iter()
        .map(|p| {
            let mut row = session_cells(meta);
            row.push(count(p.pose));
            row.push(Cell::Bool(Some(p.rejected.is_none())));
            row.push(Cell::Str(p.rejected.clone()));
            match &p.pose_cam_world {
                Some(a) => {
                    let rv = rotvec(&a.rotation);
                    let t = a.translation.vector;
                    row.extend([f(rv.x), f(rv.y), f(rv.z), f(t.x), f(t.y), f(t.z)]);
                }
                None => row.extend(vec![Cell::F64(None); 6]),
            }
            row.push(fo(p.reprojection_rms_px));
            row.push(count(p.circles));
            // The stripe residual of the used view: distance of its kept stripe centres from
            // the laser plane's image, through the final model, pixels RMS.
            let stripe_rms = if p.rejected.is_none() {
                let k = used;
                used += 1;
                match (&r.plane, cal.stripes.get(k), r.poses.get(k)) {
                    (Some((n, d)), Some(pts), Some(pose)) if !pts.is_empty() => {
                        let res: Vec<f64> = pts
                            .iter()
                            .filter_map(|q| {
                                robocal_stages::joint_refine::stripe_residual(
                                    &r.camera, pose, n, *d, *q,
                                )
                            })
                            .collect();
                        (!res.is_empty()).then(|| {
                            (res.iter().map(|x| x * x).sum::<f64>() / res.len() as f64).sqrt()
                        })
                    }
                    _ => None,
                }
            } else {
                None
            };
            row.push(if p.rejected.is_none() {
                count(p.stripe_points)
            } else {
                Cell::I64(None)
            });
            row.push(fo(stripe_rms));
            row.push(Cell::Str(p.stripe_problem.clone()));
            row
        })
        .collect()
}

/// The spheres row of a session's scan.
pub fn sphere_row(meta: &SessionMeta, scan: &Scan) -> Vec<Cell> {
    let sp = &scan.sphere;
    let c = sp.center_mm;
    let mut row = session_cells(meta);
    for k in 0..3 {
        row.push(f(c[k]));
        row.push(f(sp.center_sd_mm[k]));
    }
    row.push(f(sp.diameter_mm));
    row.push(f(sp.diameter_sd_mm));
    row.push(fo(meta.reference.as_ref().map(|r| r.diameter_mm)));
    row.push(fo(meta.reference.as_ref().map(|r| r.uncertainty_mm)));
    row.push(fo(sp.ps_mm));
    row.push(f(sp.pf_mm));
    row.push(f(sp.rms_mm));
    row.push(count(sp.inliers));
    row.push(count(sp.points.saturating_sub(sp.inliers)));
    row.push(count(scan.frames));
    row.push(count(scan.frames_without_stripe.len()));
    row
}

/// A failure of one stage of a session.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub stage: String,
    pub error: String,
    pub file: Option<String>,
}

/// The failures rows of a session; `meta` is absent when session.yaml itself could not be read.
pub fn failure_rows(
    session_id: &str,
    meta: Option<&SessionMeta>,
    session_dir: &str,
    failures: &[Failure],
    p: &Provenance<'_>,
) -> Vec<Vec<Cell>> {
    failures
        .iter()
        .map(|fl| {
            let mut row = match meta {
                Some(m) => session_cells(m),
                None => vec![
                    s(session_id),
                    Cell::Str(None),
                    Cell::Str(None),
                    Cell::Timestamp(None),
                ],
            };
            row.push(s(session_dir));
            row.push(s(&fl.stage));
            row.push(s(&fl.error));
            row.push(Cell::Str(fl.file.clone()));
            row.push(s(env!("CARGO_PKG_VERSION")));
            row.push(s(p.config_hash));
            row.push(s(p.input_hash));
            row
        })
        .collect()
}
