//! Table `spheres`: one row per session with a scan, from a `Sphere` output.

use robocal_stages::vocab::{PortType, Scan, Value};

use super::{Row, RowCtx, Source, Table, columns};
use crate::error::Result;

pub const TABLE: Table = Table {
    name: "spheres",
    row: "one row per session with a scan",
    source: Source::Node {
        ty: Scan::NAME,
        rows,
    },
    columns: columns! {
        session;
        key_sd "center_x_mm" F64 "mm" "the sphere's centre in the robot base frame, x; its sd includes the calibration's own uncertainty";
        key_sd "center_y_mm" F64 "mm" "the sphere's centre, y";
        key_sd "center_z_mm" F64 "mm" "the sphere's centre, z";
        key_sd "diameter_mm" F64 "mm" "the fitted diameter; its sd includes the calibration's own uncertainty";
        col "reference_diameter_mm" F64 "mm" "the certificate's diameter (session.yaml `reference`)";
        col "reference_uncertainty_mm" F64 "mm" "the certificate's expanded uncertainty (k = 2)";
        col "ps_mm" F64 "mm" "size error: fitted minus certified diameter";
        key "pf_mm" F64 "mm" "form error: the range of radial residuals";
        key "rms_mm" F64 "mm" "RMS radial residual";
        key "points_used" I64 "" "points kept by the fit";
        key "points_rejected" I64 "" "points dropped (the table, outliers, grazing angles)";
        key "frames" I64 "" "scan frames";
        key "frames_without_stripe" I64 "" "scan frames where no stripe could be measured";
        col "sheet_sigma_mm" F64 "mm" "the laser sheet's Gaussian thickness σ, from the scan's profile widths (null where they could not tell it from the blur)";
        col "sheet_diameter_effect_mm" F64 "mm" "what correcting each point for the sheet's modelled thickness bias would change in the diameter; in `diameter_mm_sd`, not applied";
        col "sheet_centre_effect_mm" F64 "mm" "the same for the centre (length of the change); in the centre's sds, not applied";
    },
};

const CENTRE: [(&str, &str); 3] = [
    ("center_x_mm", "center_x_mm_sd"),
    ("center_y_mm", "center_y_mm_sd"),
    ("center_z_mm", "center_z_mm_sd"),
];

fn rows(ctx: &RowCtx<'_>, value: &Value) -> Result<Vec<Row>> {
    let scan: &Scan = super::expect(TABLE.name, value)?;
    let sp = &scan.sphere;
    let reference = ctx.meta.reference.as_ref();
    let mut row = Row::session(ctx.meta);
    for (k, (name, sd_name)) in CENTRE.iter().enumerate() {
        row.f64(name, sp.center_mm[k])
            .f64(sd_name, sp.center_sd_mm[k]);
    }
    row.f64("diameter_mm", sp.diameter_mm)
        .f64("diameter_mm_sd", sp.diameter_sd_mm)
        .f64("reference_diameter_mm", reference.map(|r| r.diameter_mm))
        .f64(
            "reference_uncertainty_mm",
            reference.map(|r| r.uncertainty_mm),
        )
        .f64("ps_mm", sp.ps_mm)
        .f64("pf_mm", sp.pf_mm)
        .f64("rms_mm", sp.rms_mm)
        .count("points_used", sp.inliers)
        .count("points_rejected", sp.points.saturating_sub(sp.inliers))
        .count("frames", scan.frames)
        .count("frames_without_stripe", scan.frames_without_stripe.len())
        .f64("sheet_sigma_mm", sp.sheet.map(|t| t.sigma_mm))
        .f64(
            "sheet_diameter_effect_mm",
            sp.sheet.map(|t| t.diameter_effect_mm),
        )
        .f64(
            "sheet_centre_effect_mm",
            sp.sheet.map(|t| t.centre_effect_mm),
        );
    Ok(vec![row])
}
