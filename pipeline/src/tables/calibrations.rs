//! Table `calibrations`: one row per calibrated session, from a `Calibration` output.

use robocal_core::geometry::{Iso3, rotvec};
use robocal_stages::vocab::{Calibration, PortType, Value};

use super::{Row, RowCtx, Source, Table, columns};
use crate::error::Result;

pub const TABLE: Table = Table {
    name: "calibrations",
    row: "one row per calibrated session",
    source: Source::Node {
        ty: Calibration::NAME,
        rows,
    },
    columns: columns! {
        session;
        key "status" Str "" "`ok`, or `partial` when a stage after the calibration failed (e.g. the sphere fit): the `failures` table says which";
        sd "fu_px" F64 "px" "focal length along u";
        sd "fv_px" F64 "px" "focal length along v";
        sd "u0_px" F64 "px" "principal point, column (pixel origin at the centre of the top-left pixel)";
        sd "v0_px" F64 "px" "principal point, row";
        sd "k1" F64 "" "radial distortion, r² (docs/session-format.md's model, OpenCV's with k3 = 0)";
        sd "k2" F64 "" "radial distortion, r⁴";
        sd "p1" F64 "" "tangential distortion";
        sd "p2" F64 "" "tangential distortion";
        sd "x_rx_rad" F64 "rad" "X = T_H←C (the camera in the flange frame): rotation vector, x; its sd propagates the rotation's covariance (about H's axes) through the rotation vector's Jacobian";
        sd "x_ry_rad" F64 "rad" "X: rotation vector, y";
        sd "x_rz_rad" F64 "rad" "X: rotation vector, z";
        sd "x_tx_mm" F64 "mm" "X: translation, x";
        sd "x_ty_mm" F64 "mm" "X: translation, y";
        sd "x_tz_mm" F64 "mm" "X: translation, z";
        sd "z_rx_rad" F64 "rad" "Z = T_B←W (the board in the robot base): rotation vector, x (sd about B's axes, as for X)";
        sd "z_ry_rad" F64 "rad" "Z: rotation vector, y";
        sd "z_rz_rad" F64 "rad" "Z: rotation vector, z";
        sd "z_tx_mm" F64 "mm" "Z: translation, x";
        sd "z_ty_mm" F64 "mm" "Z: translation, y";
        sd "z_tz_mm" F64 "mm" "Z: translation, z";
        sd "plane_nx" F64 "" "the laser plane in the camera frame, `n·p + d = 0` with a unit `n`: normal, x";
        sd "plane_ny" F64 "" "laser plane normal, y";
        sd "plane_nz" F64 "" "laser plane normal, z";
        sd "plane_d_mm" F64 "mm" "laser plane offset `d` (negative: the plane is in front of the camera)";
        col "plane_tilt_sd_rad" F64 "rad" "standard deviation of the normal's direction (the two tilts combined): the one to compare with an angle tolerance";
        sd "theta0_1_correction_deg" F64 "deg" "joint 1's encoder offset, true θ0 minus the θ0 written in session.yaml, with `joint_refine`'s `kinematics: theta0` (docs/kinematics.md); null when not estimated or not identifiable (θ0_1 never is): held at the written table, never fitted";
        sd "theta0_2_correction_deg" F64 "deg" "joint 2's encoder offset, likewise";
        sd "theta0_3_correction_deg" F64 "deg" "joint 3's encoder offset, likewise";
        sd "theta0_4_correction_deg" F64 "deg" "joint 4's encoder offset, likewise";
        sd "theta0_5_correction_deg" F64 "deg" "joint 5's encoder offset, likewise";
        sd "theta0_6_correction_deg" F64 "deg" "joint 6's encoder offset, likewise (never identifiable: it turns the flange as a rotation of X does)";
        key "reprojection_rms_px" F64 "px" "RMS reprojection of the circle centres through the final model";
        col "plane_fit_rms_mm" F64 "mm" "RMS distance of the stripe points from the separately fitted plane (`laser_plane`)";
        col "plane_points" I64 "" "stripe points that fit used";
        col "circle_sigma_px" F64 "px" "the circle centres' noise the joint model estimated";
        col "stripe_sigma_px" F64 "px" "the stripe centres' noise (across the stripe) the joint model estimated";
        key "poses_used" I64 "" "board views used";
        key "poses_total" I64 "" "board views recorded";
        key "robot_inaccurate" Bool "" "the robot's poses disagree with the images far beyond the image noise; X and Z then come from the pose-space fit (docs/calibration.md)";
        key "warnings" StrList "" "JPEG input, an inaccurate robot, …";
        key "robocal_version" Str "" "the robocal that wrote the row";
        key "config_hash" Str "" "the graph and its params (BLAKE3, 16 hex digits)";
        key "input_hash" Str "" "the session's files (BLAKE3)";
    },
};

const X: [&str; 6] = [
    "x_rx_rad", "x_ry_rad", "x_rz_rad", "x_tx_mm", "x_ty_mm", "x_tz_mm",
];
const X_SD: [&str; 6] = [
    "x_rx_rad_sd",
    "x_ry_rad_sd",
    "x_rz_rad_sd",
    "x_tx_mm_sd",
    "x_ty_mm_sd",
    "x_tz_mm_sd",
];
const Z: [&str; 6] = [
    "z_rx_rad", "z_ry_rad", "z_rz_rad", "z_tx_mm", "z_ty_mm", "z_tz_mm",
];
const Z_SD: [&str; 6] = [
    "z_rx_rad_sd",
    "z_ry_rad_sd",
    "z_rz_rad_sd",
    "z_tx_mm_sd",
    "z_ty_mm_sd",
    "z_tz_mm_sd",
];
const CAMERA: [(&str, &str); 8] = [
    ("fu_px", "fu_px_sd"),
    ("fv_px", "fv_px_sd"),
    ("u0_px", "u0_px_sd"),
    ("v0_px", "v0_px_sd"),
    ("k1", "k1_sd"),
    ("k2", "k2_sd"),
    ("p1", "p1_sd"),
    ("p2", "p2_sd"),
];
const NORMAL: [(&str, &str); 3] = [
    ("plane_nx", "plane_nx_sd"),
    ("plane_ny", "plane_ny_sd"),
    ("plane_nz", "plane_nz_sd"),
];
const THETA0: [(&str, &str); 6] = [
    ("theta0_1_correction_deg", "theta0_1_correction_deg_sd"),
    ("theta0_2_correction_deg", "theta0_2_correction_deg_sd"),
    ("theta0_3_correction_deg", "theta0_3_correction_deg_sd"),
    ("theta0_4_correction_deg", "theta0_4_correction_deg_sd"),
    ("theta0_5_correction_deg", "theta0_5_correction_deg_sd"),
    ("theta0_6_correction_deg", "theta0_6_correction_deg_sd"),
];

/// A transform's six values and their sds: rotation vector (rad), translation (mm).
fn transform(
    row: &mut Row,
    names: &[&'static str; 6],
    sd_names: &[&'static str; 6],
    value: Option<(&Iso3, [f64; 3], [f64; 6])>,
) {
    for k in 0..6 {
        let (v, sd) = match value {
            Some((t, rot_sd, _)) if k < 3 => (Some(rotvec(&t.rotation)[k]), Some(rot_sd[k])),
            Some((t, _, sd)) => (Some(t.translation.vector[k - 3]), Some(sd[k])),
            None => (None, None),
        };
        row.f64(names[k], v).f64(sd_names[k], sd);
    }
}

fn rows(ctx: &RowCtx<'_>, value: &Value) -> Result<Vec<Row>> {
    let cal: &Calibration = super::expect(TABLE.name, value)?;
    let r = &cal.refined;
    let k = r.camera.intrinsics;
    let d = r.camera.distortion;
    let mut row = Row::session(ctx.meta);
    row.str("status", ctx.status);
    for ((name, sd_name), (v, sd)) in CAMERA.iter().zip(
        [k.fu, k.fv, k.u0, k.v0, d.k1, d.k2, d.p1, d.p2]
            .into_iter()
            .zip(r.camera_sd),
    ) {
        row.f64(name, v).f64(sd_name, sd);
    }
    let he = r.hand_eye.as_ref();
    transform(
        &mut row,
        &X,
        &X_SD,
        he.map(|e| (&e.x, e.x_rotvec_sd(), e.x_sd)),
    );
    transform(
        &mut row,
        &Z,
        &Z_SD,
        he.map(|e| (&e.z, e.z_rotvec_sd(), e.z_sd)),
    );
    let plane = r.plane.as_ref();
    let normal_sd = plane.map(|p| p.normal_sd());
    for (j, (name, sd_name)) in NORMAL.iter().enumerate() {
        row.f64(name, plane.map(|p| p.plane.normal[j]))
            .f64(sd_name, normal_sd.map(|s| s[j]));
    }
    row.f64("plane_d_mm", plane.map(|p| p.plane.d_mm))
        .f64("plane_d_mm_sd", plane.map(|p| p.sd[2]))
        .f64("plane_tilt_sd_rad", plane.map(|p| p.tilt_sd_rad()));
    // θ0 corrections: null when not estimated, or held as not identifiable.
    let kin = r.kinematics.as_ref();
    for (j, (name, sd_name)) in THETA0.iter().enumerate() {
        row.f64(name, kin.and_then(|k| k.theta0_correction_deg[j]))
            .f64(sd_name, kin.and_then(|k| k.theta0_correction_sd_deg[j]));
    }
    row.f64("reprojection_rms_px", r.rms_px)
        .f64(
            "plane_fit_rms_mm",
            cal.plane_alone.as_ref().map(|p| p.fit_rms_mm),
        )
        .set(
            "plane_points",
            super::Cell::I64(
                cal.plane_alone
                    .as_ref()
                    .map(|p| i64::try_from(p.points).unwrap_or(i64::MAX)),
            ),
        )
        .f64("circle_sigma_px", r.circle_sigma_px)
        .f64("stripe_sigma_px", r.stripe_sigma_px)
        .count("poses_used", cal.views.len())
        .count("poses_total", cal.poses.len())
        .set(
            "robot_inaccurate",
            super::Cell::Bool(Some(cal.robot_inaccurate)),
        )
        .set("warnings", super::Cell::StrList(cal.warnings.clone()))
        .provenance(ctx.provenance);
    Ok(vec![row])
}
