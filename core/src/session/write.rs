//! Writing sessions in robocal-session/1 or /2 (used by the simulator and by tests).
//!
//! Numbers are written with Rust's shortest round-trip formatting, so a reader recovers the
//! exact `f64` that was written.

use std::fmt::Write as _;

use super::layout::FlangeLayout;
use super::truth::{TRUTH_FORMAT, Truth};
use super::{Polarity, RobotPose, SessionMeta};
use crate::geometry::{Iso3, rotvec};

/// One row of poses.csv: the robot state and the image paths relative to the session.
#[derive(Debug, Clone)]
pub struct PoseRow {
    pub robot: Option<RobotPose>,
    pub board_image: String,
    pub stripe_image: Option<String>,
}

/// One row of scan.csv.
#[derive(Debug, Clone)]
pub struct ScanRow {
    pub robot: RobotPose,
    pub image: String,
}

/// The text of session.yaml.
pub fn session_yaml(m: &SessionMeta) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "format: robocal-session/{}", m.format_version);
    let _ = writeln!(s, "session_id: {}", m.session_id);
    let _ = writeln!(s, "recorded_at: {}", m.recorded_at.text);
    let _ = writeln!(s, "station: {}", m.station);
    let _ = writeln!(s, "sensor: {}", m.sensor);
    let _ = writeln!(s, "camera:\n  width: {}\n  height: {}", m.width, m.height);
    if let Some(r) = &m.robot {
        s.push_str("robot:\n");
        if let Some(model) = &r.model {
            let _ = writeln!(s, "  model: {model}");
        }
        if let Some(dh) = &r.dh {
            s.push_str("  dh:\n");
            for row in &dh.rows {
                let _ = writeln!(
                    s,
                    "    - {{theta0_deg: {}, alpha_deg: {}, a_mm: {}, d_mm: {}}}",
                    row.theta0_deg, row.alpha_deg, row.a_mm, row.d_mm
                );
            }
        }
    }
    let t = &m.target;
    let _ = writeln!(
        s,
        "target:\n  rows: {}\n  cols: {}\n  pitch_mm: {}\n  diameter_mm: {}",
        t.rows, t.cols, t.pitch_mm, t.diameter_mm
    );
    if let Some(mk) = &t.markers {
        let cells: Vec<String> = mk
            .cells
            .iter()
            .map(|[r, c]| format!("[{r}, {c}]"))
            .collect();
        let _ = writeln!(
            s,
            "  markers:\n    cells: [{}]\n    diameter_mm: {}",
            cells.join(", "),
            mk.diameter_mm
        );
    }
    let pol = match t.polarity {
        Polarity::DarkOnLight => "dark_on_light",
        Polarity::LightOnDark => "light_on_dark",
    };
    let _ = writeln!(s, "  polarity: {pol}");
    if let Some(r) = &m.reference {
        let _ = writeln!(
            s,
            "reference:\n  kind: sphere\n  diameter_mm: {}\n  uncertainty_mm: {}",
            r.diameter_mm, r.uncertainty_mm
        );
        if let Some(src) = &r.source {
            let _ = writeln!(s, "  source: {src}");
        }
    }
    s
}

fn robot_header(robot: Option<&RobotPose>, layout: FlangeLayout) -> String {
    match robot {
        Some(RobotPose::Joints(_)) => ",j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg".into(),
        Some(RobotPose::Flange(_)) => format!(",{}", layout.columns().join(",")),
        None => String::new(),
    }
}

fn robot_fields(s: &mut String, robot: Option<&RobotPose>, layout: FlangeLayout) {
    match robot {
        Some(RobotPose::Joints(q)) => {
            for x in q {
                let _ = write!(s, ",{x}");
            }
        }
        Some(RobotPose::Flange(t)) => {
            for x in layout.values(t) {
                let _ = write!(s, ",{x}");
            }
        }
        None => {}
    }
}

/// The text of poses.csv, flange poses as a quaternion in millimetres (robocal-session/1).
/// All rows must be of the same kind (robot columns, stripe or not).
pub fn poses_csv(rows: &[PoseRow]) -> String {
    poses_csv_in(rows, FlangeLayout::QUATERNION_MM)
}

/// The text of poses.csv with flange poses in `layout` (a layout other than the quaternion in
/// millimetres needs `format: robocal-session/2`).
pub fn poses_csv_in(rows: &[PoseRow], layout: FlangeLayout) -> String {
    let first = rows.first();
    let robot = first.and_then(|r| r.robot.as_ref());
    let stripe = first.is_some_and(|r| r.stripe_image.is_some());
    let mut s = format!(
        "pose{},board_image{}\n",
        robot_header(robot, layout),
        if stripe { ",stripe_image" } else { "" }
    );
    for (i, r) in rows.iter().enumerate() {
        let _ = write!(s, "{i}");
        robot_fields(&mut s, r.robot.as_ref(), layout);
        let _ = write!(s, ",{}", r.board_image);
        if let Some(st) = &r.stripe_image {
            let _ = write!(s, ",{st}");
        }
        s.push('\n');
    }
    s
}

/// The text of scan.csv, flange poses as a quaternion in millimetres.
pub fn scan_csv(rows: &[ScanRow]) -> String {
    scan_csv_in(rows, FlangeLayout::QUATERNION_MM)
}

/// The text of scan.csv with flange poses in `layout`.
pub fn scan_csv_in(rows: &[ScanRow], layout: FlangeLayout) -> String {
    let robot = rows.first().map(|r| &r.robot);
    let mut s = format!("frame{},image\n", robot_header(robot, layout));
    for (i, r) in rows.iter().enumerate() {
        let _ = write!(s, "{i}");
        robot_fields(&mut s, Some(&r.robot), layout);
        let _ = writeln!(s, ",{}", r.image);
    }
    s
}

fn transform_line(s: &mut String, key: &str, t: &Iso3) {
    let rv = rotvec(&t.rotation);
    let p = t.translation.vector;
    let _ = writeln!(
        s,
        "{key}: {{rotvec_rad: [{}, {}, {}], t_mm: [{}, {}, {}]}}",
        rv.x, rv.y, rv.z, p.x, p.y, p.z
    );
}

/// The text of truth.yaml.
pub fn truth_yaml(t: &Truth) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "format: {TRUTH_FORMAT}");
    let (k, d) = (&t.camera.intrinsics, &t.camera.distortion);
    let _ = writeln!(
        s,
        "intrinsics: {{fu: {}, fv: {}, u0: {}, v0: {}, k1: {}, k2: {}, p1: {}, p2: {}}}",
        k.fu, k.fv, k.u0, k.v0, d.k1, d.k2, d.p1, d.p2
    );
    if let Some(x) = &t.hand_eye {
        transform_line(&mut s, "hand_eye", x);
    }
    if let Some(z) = &t.robot_world {
        transform_line(&mut s, "robot_world", z);
    }
    if let Some(p) = &t.laser_plane {
        let n = p.normal;
        let _ = writeln!(
            s,
            "laser_plane: {{normal: [{}, {}, {}], d_mm: {}}}",
            n.x, n.y, n.z, p.d_mm
        );
    }
    if let Some(sp) = &t.sphere {
        let c = sp.center_base_mm;
        let _ = writeln!(
            s,
            "sphere: {{center_base_mm: [{}, {}, {}], diameter_mm: {}}}",
            c.x, c.y, c.z, sp.diameter_mm
        );
    }
    if let Some(e) = &t.theta0_error_deg {
        let v: Vec<String> = e.iter().map(f64::to_string).collect();
        let _ = writeln!(s, "theta0_error_deg: [{}]", v.join(", "));
    }
    let _ = writeln!(
        s,
        "noise: {{pixel_sigma: {}, encoder_sigma_deg: {}}}",
        t.noise.pixel_sigma, t.noise.encoder_sigma_deg
    );
    s
}
