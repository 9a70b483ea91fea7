//! The pose layouts of poses.csv and scan.csv: how a controller writes T_B←H
//! (docs/session-format.md, "Robot columns").
//!
//! A layout is named by its header alone: three translation columns (`x_mm,y_mm,z_mm`, or
//! `x_m,y_m,z_m` in metres) and a rotation written as a quaternion (ABB's q1..q4 order: w
//! first), FANUC/Yaskawa W,P,R, KUKA A,B,C, a UR rotation vector, or a 3×4 row-major matrix.
//! Every layout reads to the same [`Iso3`] in millimetres; nothing downstream knows which
//! one a controller wrote.
//!
//! Conventions, fixed here once (Rx, Ry, Rz are right-handed rotations about the base axes):
//! - W,P,R (FANUC, Yaskawa): R = Rz(r)·Ry(p)·Rx(w), degrees.
//! - A,B,C (KUKA): R = Rz(a)·Ry(b)·Rx(c), degrees.
//! - rx,ry,rz (UR): the rotation vector, axis × angle, radians.

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::geometry::{Iso3, quat_wxyz};

/// How the rotation of T_B←H is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RotationColumns {
    /// `qw,qx,qy,qz`: a unit quaternion, scalar first (ABB's q1..q4).
    Quaternion,
    /// `w_deg,p_deg,r_deg`: FANUC/Yaskawa, R = Rz(r)·Ry(p)·Rx(w).
    Wpr,
    /// `a_deg,b_deg,c_deg`: KUKA, R = Rz(a)·Ry(b)·Rx(c).
    Abc,
    /// `rx_rad,ry_rad,rz_rad`: a rotation vector (UR).
    RotationVector,
    /// `r11,r12,r13,x,r21,r22,r23,y,r31,r32,r33,z`: the 3×4 matrix [R | t], row by row.
    Matrix,
}

/// The unit of the translation columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LengthUnit {
    Millimetre,
    Metre,
}

impl LengthUnit {
    fn suffix(self) -> &'static str {
        match self {
            LengthUnit::Millimetre => "mm",
            LengthUnit::Metre => "m",
        }
    }

    fn to_mm(self) -> f64 {
        match self {
            LengthUnit::Millimetre => 1.0,
            LengthUnit::Metre => 1000.0,
        }
    }
}

/// A layout of flange-pose columns: the rotation's form and the translation's unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FlangeLayout {
    pub rotation: RotationColumns,
    pub unit: LengthUnit,
}

/// Largest departure of RᵀR from the identity (any element) that a matrix layout accepts.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-6;

impl FlangeLayout {
    /// The layout of robocal-session/1: millimetres and a quaternion.
    pub const QUATERNION_MM: FlangeLayout = FlangeLayout {
        rotation: RotationColumns::Quaternion,
        unit: LengthUnit::Millimetre,
    };

    /// Every layout the format knows.
    pub fn all() -> Vec<FlangeLayout> {
        let mut out = Vec::new();
        for unit in [LengthUnit::Millimetre, LengthUnit::Metre] {
            for rotation in [
                RotationColumns::Quaternion,
                RotationColumns::Wpr,
                RotationColumns::Abc,
                RotationColumns::RotationVector,
                RotationColumns::Matrix,
            ] {
                out.push(FlangeLayout { rotation, unit });
            }
        }
        out
    }

    /// The header's column names, in order.
    pub fn columns(self) -> Vec<String> {
        let u = self.unit.suffix();
        let (x, y, z) = (format!("x_{u}"), format!("y_{u}"), format!("z_{u}"));
        let names: Vec<String> = match self.rotation {
            RotationColumns::Quaternion => {
                vec![x, y, z, "qw".into(), "qx".into(), "qy".into(), "qz".into()]
            }
            RotationColumns::Wpr => vec![x, y, z, "w_deg".into(), "p_deg".into(), "r_deg".into()],
            RotationColumns::Abc => vec![x, y, z, "a_deg".into(), "b_deg".into(), "c_deg".into()],
            RotationColumns::RotationVector => {
                vec![x, y, z, "rx_rad".into(), "ry_rad".into(), "rz_rad".into()]
            }
            RotationColumns::Matrix => {
                let r = |i: usize, j: usize| format!("r{i}{j}");
                vec![
                    r(1, 1),
                    r(1, 2),
                    r(1, 3),
                    x,
                    r(2, 1),
                    r(2, 2),
                    r(2, 3),
                    y,
                    r(3, 1),
                    r(3, 2),
                    r(3, 3),
                    z,
                ]
            }
        };
        names
    }

    /// The first format version that has this layout.
    pub fn since_version(self) -> u32 {
        if self == Self::QUATERNION_MM { 1 } else { 2 }
    }

    /// What the layout means, in words (for `robocal check`).
    pub fn describe(self) -> String {
        let rot = match self.rotation {
            RotationColumns::Quaternion => {
                "a unit quaternion qw,qx,qy,qz (scalar first, as ABB's q1..q4)"
            }
            RotationColumns::Wpr => "FANUC/Yaskawa W,P,R in degrees, R = Rz(r)·Ry(p)·Rx(w)",
            RotationColumns::Abc => "KUKA A,B,C in degrees, R = Rz(a)·Ry(b)·Rx(c)",
            RotationColumns::RotationVector => "a rotation vector rx,ry,rz in radians (UR)",
            RotationColumns::Matrix => "a 3×4 matrix [R | t] written row by row",
        };
        let unit = match self.unit {
            LengthUnit::Millimetre => "millimetres",
            LengthUnit::Metre => "metres (read as 1000 mm each)",
        };
        format!("flange poses T_B←H: translation in {unit}, rotation as {rot}")
    }

    /// T_B←H (mm) from the columns' values in header order, or the index of the first value
    /// the problem is about (for its line and column) and what is wrong.
    pub fn pose(self, v: &[f64]) -> Result<Iso3, (usize, String)> {
        let n = self.columns().len();
        if v.len() != n {
            return Err((0, format!("{n} values expected, found {}", v.len())));
        }
        let s = self.unit.to_mm();
        let at = |i: usize| v.get(i).copied().unwrap_or(f64::NAN);
        let (t, rot) = match self.rotation {
            RotationColumns::Matrix => {
                let m = Matrix3::new(
                    at(0),
                    at(1),
                    at(2),
                    at(4),
                    at(5),
                    at(6),
                    at(8),
                    at(9),
                    at(10),
                );
                let t = Vector3::new(at(3), at(7), at(11));
                (t, rotation_of_matrix(&m).map_err(|why| (0, why))?)
            }
            rotation => {
                let t = Vector3::new(at(0), at(1), at(2));
                let rot = match rotation {
                    RotationColumns::Quaternion => {
                        let (w, x, y, z) = (at(3), at(4), at(5), at(6));
                        let norm = (w * w + x * x + y * y + z * z).sqrt();
                        if (norm - 1.0).abs() > 1e-6 {
                            return Err((
                                3,
                                format!(
                                    "quaternion (qw, qx, qy, qz) must be a unit quaternion, its norm is {norm}"
                                ),
                            ));
                        }
                        quat_wxyz(w / norm, x / norm, y / norm, z / norm)
                    }
                    RotationColumns::Wpr | RotationColumns::Abc => {
                        // W,P,R = (about x, about y, about z); A,B,C = (about z, about y, about x).
                        let (rx, ry, rz) = if rotation == RotationColumns::Wpr {
                            (at(3), at(4), at(5))
                        } else {
                            (at(5), at(4), at(3))
                        };
                        zyx_deg(rz, ry, rx)
                    }
                    _ => UnitQuaternion::from_scaled_axis(Vector3::new(at(3), at(4), at(5))),
                };
                (t, rot)
            }
        };
        Ok(Iso3::from_parts(Translation3::from(t * s), rot))
    }

    /// The columns' values for T_B←H (mm), in header order: what [`FlangeLayout::pose`] reads
    /// back to the same pose. Euler angles at ±90° pitch are one of the equivalent choices.
    pub fn values(self, pose: &Iso3) -> Vec<f64> {
        let t = pose.translation.vector / self.unit.to_mm();
        let r = pose.rotation;
        match self.rotation {
            RotationColumns::Quaternion => {
                let q = r.quaternion();
                vec![t.x, t.y, t.z, q.w, q.i, q.j, q.k]
            }
            RotationColumns::Wpr => {
                let (x, y, z) = r.euler_angles();
                vec![
                    t.x,
                    t.y,
                    t.z,
                    x.to_degrees(),
                    y.to_degrees(),
                    z.to_degrees(),
                ]
            }
            RotationColumns::Abc => {
                let (x, y, z) = r.euler_angles();
                vec![
                    t.x,
                    t.y,
                    t.z,
                    z.to_degrees(),
                    y.to_degrees(),
                    x.to_degrees(),
                ]
            }
            RotationColumns::RotationVector => {
                let v = r.scaled_axis();
                vec![t.x, t.y, t.z, v.x, v.y, v.z]
            }
            RotationColumns::Matrix => {
                let m = r.to_rotation_matrix().into_inner();
                let e = |i: usize, j: usize| m.get((i, j)).copied().unwrap_or(f64::NAN);
                vec![
                    e(0, 0),
                    e(0, 1),
                    e(0, 2),
                    t.x,
                    e(1, 0),
                    e(1, 1),
                    e(1, 2),
                    t.y,
                    e(2, 0),
                    e(2, 1),
                    e(2, 2),
                    t.z,
                ]
            }
        }
    }
}

/// Rz(z)·Ry(y)·Rx(x), angles in degrees.
fn zyx_deg(z_deg: f64, y_deg: f64, x_deg: f64) -> UnitQuaternion<f64> {
    let about = |axis: Vector3<f64>, deg: f64| {
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_unchecked(axis), deg.to_radians())
    };
    about(Vector3::z(), z_deg) * about(Vector3::y(), y_deg) * about(Vector3::x(), x_deg)
}

/// The rotation a written matrix stands for: it must be orthonormal to
/// [`ORTHONORMAL_TOLERANCE`] with determinant +1; the nearest rotation is taken.
fn rotation_of_matrix(m: &Matrix3<f64>) -> Result<UnitQuaternion<f64>, String> {
    let off = (m.transpose() * m - Matrix3::identity()).abs().max();
    if off > ORTHONORMAL_TOLERANCE {
        return Err(format!(
            "the matrix r11..r33 is not a rotation: RᵀR departs from the identity by {off:.3e} \
             (at most {ORTHONORMAL_TOLERANCE:e})"
        ));
    }
    let det = m.determinant();
    if det < 0.0 {
        return Err(format!(
            "the matrix r11..r33 is a reflection, not a rotation: its determinant is {det:.6}"
        ));
    }
    let nearest = crate::geometry::nearest_rotation(m);
    Ok(UnitQuaternion::from_rotation_matrix(
        &Rotation3::from_matrix_unchecked(nearest),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rx(deg: f64) -> Matrix3<f64> {
        let (s, c) = deg.to_radians().sin_cos();
        Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
    }
    fn ry(deg: f64) -> Matrix3<f64> {
        let (s, c) = deg.to_radians().sin_cos();
        Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
    }
    fn rz(deg: f64) -> Matrix3<f64> {
        let (s, c) = deg.to_radians().sin_cos();
        Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
    }

    fn layout(rotation: RotationColumns, unit: LengthUnit) -> FlangeLayout {
        FlangeLayout { rotation, unit }
    }

    /// The Euler conventions against matrices written out by hand: a convention error is a
    /// rotation error of tens of degrees, so 1e-12 (round-off of a few products) is plenty.
    #[test]
    fn euler_layouts_follow_the_controllers_conventions() {
        let (a, b, c) = (35.0, -20.0, 110.0);
        let wpr = layout(RotationColumns::Wpr, LengthUnit::Millimetre)
            .pose(&[1.0, 2.0, 3.0, a, b, c])
            .expect("wpr");
        let want = rz(c) * ry(b) * rx(a);
        let got = wpr.rotation.to_rotation_matrix().into_inner();
        assert!(
            (got - want).abs().max() < 1e-12,
            "W,P,R: {got} against {want}"
        );
        let abc = layout(RotationColumns::Abc, LengthUnit::Millimetre)
            .pose(&[1.0, 2.0, 3.0, a, b, c])
            .expect("abc");
        let want = rz(a) * ry(b) * rx(c);
        let got = abc.rotation.to_rotation_matrix().into_inner();
        assert!(
            (got - want).abs().max() < 1e-12,
            "A,B,C: {got} against {want}"
        );
    }

    /// A rotation vector of 90° about z and a translation in metres.
    #[test]
    fn a_rotation_vector_in_metres_reads_to_millimetres() {
        let p = layout(RotationColumns::RotationVector, LengthUnit::Metre)
            .pose(&[0.5, -0.25, 1.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2])
            .expect("rotvec");
        assert!((p.translation.vector - Vector3::new(500.0, -250.0, 1000.0)).norm() < 1e-12);
        let got = p.rotation.to_rotation_matrix().into_inner();
        assert!((got - rz(90.0)).abs().max() < 1e-12, "{got}");
    }

    /// Every layout writes and reads back the same pose (1e-12 mm and rad: round-off).
    #[test]
    fn every_layout_round_trips() {
        let pose = Iso3::from_parts(
            Translation3::new(716.9, -3.3, 853.3),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -2.1, 0.7)),
        );
        for l in FlangeLayout::all() {
            let v = l.values(&pose);
            assert_eq!(v.len(), l.columns().len(), "{l:?}");
            let back = l.pose(&v).expect("reads");
            let (dr, dt) = crate::geometry::pose_difference(&back, &pose);
            assert!(dt < 1e-9 && dr < 1e-12, "{l:?}: {dt} mm, {dr} rad");
        }
    }

    /// A matrix that is not a rotation is refused with why; a slightly off one is projected.
    #[test]
    fn matrices_must_be_rotations() {
        let l = layout(RotationColumns::Matrix, LengthUnit::Millimetre);
        let scaled = [1.01, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0];
        let (_, why) = l.pose(&scaled).expect_err("scaled");
        assert!(why.contains("not a rotation"), "{why}");
        let mirror = [-1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0];
        let (_, why) = l.pose(&mirror).expect_err("mirror");
        assert!(why.contains("reflection"), "{why}");
        let nearly = [
            1.0, 3e-7, 0.0, 1.0, -3e-7, 1.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0,
        ];
        let p = l.pose(&nearly).expect("within tolerance");
        let m = p.rotation.to_rotation_matrix().into_inner();
        assert!((m.transpose() * m - Matrix3::identity()).abs().max() < 1e-15);
    }

    #[test]
    fn headers_name_their_units() {
        let l = layout(RotationColumns::Matrix, LengthUnit::Metre);
        assert_eq!(
            l.columns().join(","),
            "r11,r12,r13,x_m,r21,r22,r23,y_m,r31,r32,r33,z_m"
        );
        assert_eq!(
            FlangeLayout::QUATERNION_MM.columns().join(","),
            "x_mm,y_mm,z_mm,qw,qx,qy,qz"
        );
    }
}
