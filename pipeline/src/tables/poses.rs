//! Table `poses`: one row per session and board pose, used or not, from a `Calibration` output.

use robocal_core::geometry::rotvec;
use robocal_core::solve::joint::stripe_residual;
use robocal_stages::vocab::{Calibration, PortType, Value};

use super::{Cell, Row, RowCtx, Source, Table, columns};
use crate::error::Result;

pub const TABLE: Table = Table {
    name: "poses",
    row: "one row per session and board pose",
    source: Source::Node {
        ty: Calibration::NAME,
        rows,
    },
    columns: columns! {
        session;
        key "pose" I64 "" "the pose index of poses.csv";
        key "used" Bool "" "whether the view was used";
        col "reason" Str "" "why it was not (board not identified, robot pose disagrees, …)";
        col "reason_stage" Str "" "the kind of the stage that left it out (`circles`, `handeye`)";
        col "rx_rad" F64 "rad" "A_i = T_C←W, the board in the camera frame, from the final model (through the robot when there is one): rotation vector, x";
        col "ry_rad" F64 "rad" "A_i: rotation vector, y";
        col "rz_rad" F64 "rad" "A_i: rotation vector, z";
        col "tx_mm" F64 "mm" "A_i: translation, x";
        col "ty_mm" F64 "mm" "A_i: translation, y";
        col "tz_mm" F64 "mm" "A_i: translation, z";
        col "reprojection_rms_px" F64 "px" "the view's RMS reprojection";
        key "circles" I64 "" "circles detected and labelled (the view's inliers)";
        col "stripe_points" I64 "" "stripe centres measured on this pose";
        col "stripe_rms_px" F64 "px" "their RMS distance from the laser plane's line in the image, through the final model";
        col "stripe_problem" Str "" "why no stripe centres were measured, or why they were left out of the laser plane";
        col "stripe_problem_stage" Str "" "the kind of the stage that left them out (`stripe`, `laser_plane`)";
    },
};

const POSE: [&str; 6] = ["rx_rad", "ry_rad", "rz_rad", "tx_mm", "ty_mm", "tz_mm"];

fn rows(ctx: &RowCtx<'_>, value: &Value) -> Result<Vec<Row>> {
    let cal: &Calibration = super::expect(TABLE.name, value)?;
    let r = &cal.refined;
    let mut used = 0usize;
    Ok(cal
        .poses
        .iter()
        .map(|p| {
            let mut row = Row::session(ctx.meta);
            row.count("pose", p.pose)
                .set("used", Cell::Bool(Some(p.rejected.is_none())))
                .set(
                    "reason",
                    Cell::Str(p.rejected.as_ref().map(|d| d.reason.clone())),
                )
                .set(
                    "reason_stage",
                    Cell::Str(p.rejected.as_ref().map(|d| d.stage.into())),
                );
            let values = p.pose_cam_world.map(|a| {
                let rv = rotvec(&a.rotation);
                let t = a.translation.vector;
                [rv.x, rv.y, rv.z, t.x, t.y, t.z]
            });
            for (k, name) in POSE.iter().enumerate() {
                row.f64(name, values.map(|v| v[k]));
            }
            row.f64("reprojection_rms_px", p.reprojection_rms_px)
                .count("circles", p.circles);
            // The stripe residual of the used view: distance of its kept stripe centres from
            // the laser plane's image, through the final model, pixels RMS.
            let stripe_rms = if p.rejected.is_none() {
                let k = used;
                used += 1;
                match (&r.plane, cal.stripes.get(k), r.poses.get(k)) {
                    (Some(plane), Some(pts), Some(pose)) if !pts.is_empty() => {
                        let res: Vec<f64> = pts
                            .iter()
                            .filter_map(|q| stripe_residual(&r.camera, pose, &plane.plane, *q))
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
            row.set(
                "stripe_points",
                if p.rejected.is_none() {
                    super::count(p.stripe_points)
                } else {
                    Cell::I64(None)
                },
            )
            .f64("stripe_rms_px", stripe_rms)
            .set(
                "stripe_problem",
                Cell::Str(p.stripe_problem.as_ref().map(|d| d.reason.clone())),
            )
            .set(
                "stripe_problem_stage",
                Cell::Str(p.stripe_problem.as_ref().map(|d| d.stage.into())),
            );
            row
        })
        .collect())
}
