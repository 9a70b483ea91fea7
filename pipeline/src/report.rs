//! The calibration as one JSON document, keys and units as in truth.yaml
//! (docs/session-format.md), so a result can be scored against any simulator's truth:
//!
//! - `intrinsics {fu, fv, u0, v0, k1, k2, p1, p2}` (px; dimensionless), each with `<key>_sd`;
//! - `hand_eye {rotvec_rad, t_mm}` (X = T_H←C) and `robot_world {rotvec_rad, t_mm}`
//!   (Z = T_B←W), with `rotation_sd_rad` (about the axes of H resp. B) and `t_mm_sd`;
//! - `laser_plane {normal, d_mm, fit_rms_mm}` with `normal_sd_rad` (tilt about each of two
//!   axes across the normal) and `d_mm_sd`;
//! - `sphere {center_base_mm, diameter_mm, ps_mm, pf_mm, rms_mm}` with `center_base_mm_sd`,
//!   `diameter_mm_sd`;
//! - `poses [{pose, used, rotvec_rad, t_mm, reprojection_rms_px}]` (A_i = T_C←W), `used: false`
//!   with a `reason`, the `stage` that left the view out and the `file` to blame where there is
//!   one (and `stripe_problem`, `stripe_problem_stage` where a used view's stripe could not be
//!   measured or disagreed with the laser plane); `reprojection_rms_px`.
//!
//! - with `--kinematics` on a joint-column session: `theta0_correction_deg` (six entries,
//!   degrees, true θ0 minus the θ0 written in session.yaml, `null` where not identifiable),
//!   `theta0_correction_deg_sd`, and `identifiability {rank_all_free, params_all_free,
//!   condition, min_independence, joints: [{joint, identifiable, independence, most_like,
//!   reason}]}` (what was held at the written table and why; see `joint_refine`), and
//!   `encoder_sigma_deg`, the encoders' noise estimated from the views.
//!
//! Keys whose inputs the session lacks are absent. `format` names the layout
//! (`robocal-calibration/1`).

use robocal_core::geometry::{Iso3, rotvec};
use robocal_stages::vocab::{Calibration, Scan};
use serde_json::{Map, Value, json};

fn pose_json(p: &Iso3) -> (Value, Value) {
    let r = rotvec(&p.rotation);
    let t = p.translation.vector;
    (json!([r.x, r.y, r.z]), json!([t.x, t.y, t.z]))
}

fn transform(p: &Iso3, sd: Option<[f64; 6]>) -> Value {
    let (r, t) = pose_json(p);
    let mut m = Map::new();
    m.insert("rotvec_rad".into(), r);
    m.insert("t_mm".into(), t);
    if let Some(s) = sd {
        m.insert("rotation_sd_rad".into(), json!([s[0], s[1], s[2]]));
        m.insert("t_mm_sd".into(), json!([s[3], s[4], s[5]]));
    }
    Value::Object(m)
}

/// The version of this document's layout; a change of keys or units changes it.
pub const FORMAT: &str = "robocal-calibration/1";

/// The JSON document of a calibration and its scan (absent when the session has none; the
/// error when it could not be measured).
pub fn json(cal: &Calibration, scan: Option<Result<&Scan, &str>>) -> Value {
    let r = &cal.refined;
    let k = r.camera.intrinsics;
    let d = r.camera.distortion;
    let sd = r.camera_sd;
    let mut doc = Map::new();
    doc.insert("format".into(), json!(FORMAT));
    doc.insert("session_id".into(), json!(cal.session_id));
    doc.insert(
        "intrinsics".into(),
        json!({
            "fu": k.fu, "fv": k.fv, "u0": k.u0, "v0": k.v0,
            "k1": d.k1, "k2": d.k2, "p1": d.p1, "p2": d.p2,
            "fu_sd": sd[0], "fv_sd": sd[1], "u0_sd": sd[2], "v0_sd": sd[3],
            "k1_sd": sd[4], "k2_sd": sd[5], "p1_sd": sd[6], "p2_sd": sd[7],
        }),
    );
    if let Some(e) = &r.hand_eye {
        doc.insert("hand_eye".into(), transform(&e.x, Some(e.x_sd)));
        doc.insert("robot_world".into(), transform(&e.z, Some(e.z_sd)));
    }
    if let Some(k) = &r.kinematics {
        doc.insert(
            "theta0_correction_deg".into(),
            json!(k.theta0_correction_deg),
        );
        doc.insert(
            "theta0_correction_deg_sd".into(),
            json!(k.theta0_correction_sd_deg),
        );
        if let Some(sigma) = k.encoder_sigma_deg {
            doc.insert("encoder_sigma_deg".into(), json!(sigma));
        }
        let id = &k.identifiability;
        let joints: Vec<Value> = id
            .joints
            .iter()
            .map(|j| {
                json!({
                    "joint": j.joint,
                    "identifiable": j.identifiable,
                    "independence": j.independence,
                    "most_like": j.most_like.as_ref().map(|(p, v)| json!({"parameter": p, "value": v})),
                    "reason": j.reason,
                })
            })
            .collect();
        doc.insert(
            "identifiability".into(),
            json!({
                "rank_all_free": id.rank_all_free,
                "params_all_free": id.params_all_free,
                "condition": id.condition,
                "min_independence": id.min_independence,
                "joints": joints,
            }),
        );
    }
    if let Some(p) = &r.plane {
        let n = p.plane.normal;
        let mut m = Map::new();
        m.insert("normal".into(), json!([n.x, n.y, n.z]));
        m.insert("d_mm".into(), json!(p.plane.d_mm));
        if let Some(f) = &cal.plane_alone {
            m.insert("fit_rms_mm".into(), json!(f.fit_rms_mm));
            m.insert("points".into(), json!(f.points));
        }
        m.insert("normal_sd_rad".into(), json!([p.sd[0], p.sd[1]]));
        m.insert("d_mm_sd".into(), json!(p.sd[2]));
        doc.insert("laser_plane".into(), Value::Object(m));
    }
    if let Some(Err(e)) = &scan {
        doc.insert("sphere_error".into(), json!(e));
    }
    if let Some(Ok(scan)) = &scan {
        let s = &scan.sphere;
        let c = s.center_mm;
        let mut m = Map::new();
        m.insert("center_base_mm".into(), json!([c.x, c.y, c.z]));
        m.insert("diameter_mm".into(), json!(s.diameter_mm));
        if let Some(ps) = s.ps_mm {
            m.insert("ps_mm".into(), json!(ps));
        }
        m.insert("pf_mm".into(), json!(s.pf_mm));
        m.insert("rms_mm".into(), json!(s.rms_mm));
        m.insert("center_base_mm_sd".into(), json!(s.center_sd_mm));
        m.insert("diameter_mm_sd".into(), json!(s.diameter_sd_mm));
        m.insert("points".into(), json!(s.inliers));
        m.insert("points_total".into(), json!(s.points));
        m.insert("frames".into(), json!(scan.frames));
        if let Some(t) = &s.sheet {
            m.insert("sheet_sigma_mm".into(), json!(t.sigma_mm));
            m.insert(
                "sheet_diameter_effect_mm".into(),
                json!(t.diameter_effect_mm),
            );
            m.insert("sheet_centre_effect_mm".into(), json!(t.centre_effect_mm));
        }
        doc.insert("sphere".into(), Value::Object(m));
    }
    let poses: Vec<Value> = cal
        .poses
        .iter()
        .map(|p| match (&p.rejected, &p.pose_cam_world) {
            (None, Some(a)) => {
                let (rv, t) = pose_json(a);
                let mut v = json!({
                    "pose": p.pose, "used": true, "rotvec_rad": rv, "t_mm": t,
                    "reprojection_rms_px": p.reprojection_rms_px, "circles": p.circles,
                    "stripe_points": p.stripe_points,
                });
                if let Some(why) = &p.stripe_problem {
                    v["stripe_problem"] = json!(why.reason);
                    v["stripe_problem_stage"] = json!(why.stage);
                }
                v
            }
            (Some(why), _) => {
                let mut v = json!({
                    "pose": p.pose, "used": false, "reason": why.reason, "stage": why.stage,
                });
                if let Some(file) = &why.file {
                    v["file"] = json!(file.display().to_string());
                }
                v
            }
            (None, None) => json!({"pose": p.pose, "used": false, "reason": "not used"}),
        })
        .collect();
    doc.insert("poses".into(), Value::Array(poses));
    doc.insert("reprojection_rms_px".into(), json!(r.rms_px));
    doc.insert(
        "noise".into(),
        json!({"circle_sigma_px": r.circle_sigma_px, "stripe_sigma_px": r.stripe_sigma_px}),
    );
    doc.insert("robot_inaccurate".into(), json!(cal.robot_inaccurate));
    doc.insert("warnings".into(), json!(cal.warnings));
    Value::Object(doc)
}
