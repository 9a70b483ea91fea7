//! The parameters that drift analysis follows night by night: the columns of `calibrations`
//! and `spheres` that have a standard deviation, and a few derived ones that read better than
//! their components (an angle instead of three normal components, a distance instead of three
//! translations). Names are the column names, or the derived names below; units are in them.
//!
//! Each has a *nominal*: most are compared with their baseline (the first nights, or a pinned
//! session); a parameter whose nominal is zero (the size error against the CMM certificate, and
//! the derived distances and angles, which already measure a departure from the baseline) is
//! compared with zero by its tolerance.

/// Where a parameter's value comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// A column of a table, with the column of its standard deviation.
    Column {
        table: &'static str,
        column: &'static str,
        sd: &'static str,
    },
    /// Computed from other columns and the baseline (see the drift crate).
    Derived,
}

/// What a tolerance is measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Nominal {
    /// The parameter's baseline value.
    Baseline,
    /// Zero: the value itself is the departure (an error, a distance, an angle).
    Zero,
}

/// One parameter that drift analysis follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Parameter {
    pub name: &'static str,
    pub unit: &'static str,
    pub source: Source,
    pub nominal: Nominal,
    /// What it is, for plots and `robocal drift --list`.
    pub label: &'static str,
}

const fn cal(
    name: &'static str,
    sd: &'static str,
    unit: &'static str,
    label: &'static str,
) -> Parameter {
    Parameter {
        name,
        unit,
        source: Source::Column {
            table: "calibrations",
            column: name,
            sd,
        },
        nominal: Nominal::Baseline,
        label,
    }
}

const fn sph(
    name: &'static str,
    sd: &'static str,
    nominal: Nominal,
    label: &'static str,
) -> Parameter {
    Parameter {
        name,
        unit: "mm",
        source: Source::Column {
            table: "spheres",
            column: name,
            sd,
        },
        nominal,
        label,
    }
}

const fn derived(name: &'static str, unit: &'static str, label: &'static str) -> Parameter {
    Parameter {
        name,
        unit,
        source: Source::Derived,
        nominal: Nominal::Zero,
        label,
    }
}

/// The derived parameters' names.
pub const PLANE_NORMAL_ANGLE_DEG: &str = "plane_normal_angle_deg";
pub const X_TRANSLATION_DISTANCE_MM: &str = "x_translation_distance_mm";
pub const X_ROTATION_ANGLE_DEG: &str = "x_rotation_angle_deg";
pub const Z_TRANSLATION_DISTANCE_MM: &str = "z_translation_distance_mm";
pub const Z_ROTATION_ANGLE_DEG: &str = "z_rotation_angle_deg";

/// Every parameter, in the order tables and plots list them.
pub const PARAMETERS: &[Parameter] = &[
    cal("fu_px", "fu_px_sd", "px", "focal length u"),
    cal("fv_px", "fv_px_sd", "px", "focal length v"),
    cal("u0_px", "u0_px_sd", "px", "principal point u"),
    cal("v0_px", "v0_px_sd", "px", "principal point v"),
    cal("k1", "k1_sd", "1", "radial distortion k1"),
    cal("k2", "k2_sd", "1", "radial distortion k2"),
    cal("p1", "p1_sd", "1", "tangential distortion p1"),
    cal("p2", "p2_sd", "1", "tangential distortion p2"),
    cal("x_rx_rad", "x_rx_rad_sd", "rad", "X rotation vector x"),
    cal("x_ry_rad", "x_ry_rad_sd", "rad", "X rotation vector y"),
    cal("x_rz_rad", "x_rz_rad_sd", "rad", "X rotation vector z"),
    cal("x_tx_mm", "x_tx_mm_sd", "mm", "X translation x"),
    cal("x_ty_mm", "x_ty_mm_sd", "mm", "X translation y"),
    cal("x_tz_mm", "x_tz_mm_sd", "mm", "X translation z"),
    cal("z_rx_rad", "z_rx_rad_sd", "rad", "Z rotation vector x"),
    cal("z_ry_rad", "z_ry_rad_sd", "rad", "Z rotation vector y"),
    cal("z_rz_rad", "z_rz_rad_sd", "rad", "Z rotation vector z"),
    cal("z_tx_mm", "z_tx_mm_sd", "mm", "Z translation x"),
    cal("z_ty_mm", "z_ty_mm_sd", "mm", "Z translation y"),
    cal("z_tz_mm", "z_tz_mm_sd", "mm", "Z translation z"),
    cal("plane_nx", "plane_nx_sd", "1", "laser-plane normal x"),
    cal("plane_ny", "plane_ny_sd", "1", "laser-plane normal y"),
    cal("plane_nz", "plane_nz_sd", "1", "laser-plane normal z"),
    cal("plane_d_mm", "plane_d_mm_sd", "mm", "laser-plane offset d"),
    cal(
        "theta0_1_correction_deg",
        "theta0_1_correction_deg_sd",
        "deg",
        "joint 1 encoder offset correction",
    ),
    cal(
        "theta0_2_correction_deg",
        "theta0_2_correction_deg_sd",
        "deg",
        "joint 2 encoder offset correction",
    ),
    cal(
        "theta0_3_correction_deg",
        "theta0_3_correction_deg_sd",
        "deg",
        "joint 3 encoder offset correction",
    ),
    cal(
        "theta0_4_correction_deg",
        "theta0_4_correction_deg_sd",
        "deg",
        "joint 4 encoder offset correction",
    ),
    cal(
        "theta0_5_correction_deg",
        "theta0_5_correction_deg_sd",
        "deg",
        "joint 5 encoder offset correction",
    ),
    cal(
        "theta0_6_correction_deg",
        "theta0_6_correction_deg_sd",
        "deg",
        "joint 6 encoder offset correction",
    ),
    derived(
        PLANE_NORMAL_ANGLE_DEG,
        "deg",
        "laser-plane normal: angle to the baseline normal",
    ),
    derived(
        X_TRANSLATION_DISTANCE_MM,
        "mm",
        "X translation: distance from the baseline",
    ),
    derived(
        X_ROTATION_ANGLE_DEG,
        "deg",
        "X rotation: angle from the baseline",
    ),
    derived(
        Z_TRANSLATION_DISTANCE_MM,
        "mm",
        "Z translation: distance from the baseline",
    ),
    derived(
        Z_ROTATION_ANGLE_DEG,
        "deg",
        "Z rotation: angle from the baseline",
    ),
    sph(
        "center_x_mm",
        "center_x_mm_sd",
        Nominal::Baseline,
        "sphere centre x (base frame)",
    ),
    sph(
        "center_y_mm",
        "center_y_mm_sd",
        Nominal::Baseline,
        "sphere centre y (base frame)",
    ),
    sph(
        "center_z_mm",
        "center_z_mm_sd",
        Nominal::Baseline,
        "sphere centre z (base frame)",
    ),
    sph(
        "diameter_mm",
        "diameter_mm_sd",
        Nominal::Baseline,
        "sphere diameter",
    ),
    sph(
        "ps_mm",
        "diameter_mm_sd",
        Nominal::Zero,
        "sphere size error PS (fitted - certified)",
    ),
];

/// The parameter of that name.
pub fn parameter(name: &str) -> Option<&'static Parameter> {
    PARAMETERS.iter().find(|p| p.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_column_parameter_is_a_column_of_its_table() {
        for p in PARAMETERS {
            if let Source::Column { table, column, sd } = p.source {
                let cols = super::super::find(table).expect("table").columns;
                for c in [column, sd] {
                    assert!(
                        cols.iter().any(|x| x.name == c),
                        "{}: {table} has no column {c}",
                        p.name
                    );
                }
            }
        }
    }
}
