//! `truth.yaml`: the ground truth a simulator writes beside the data it rendered
//! (format `robocal-truth/1`). For tests and scoring only.

use std::path::Path;

use nalgebra::Vector3;

use super::yaml::{self, Checker, Node};
use crate::camera::{Camera, Distortion, Intrinsics};
use crate::geometry::{Iso3, iso_from_rotvec};
use crate::{Diagnostics, Error, Result};

pub const TRUTH_FORMAT: &str = "robocal-truth/1";

/// A laser plane in the camera frame: n·p_c + d = 0, |n| = 1, d < 0 in front of the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub d_mm: f64,
}

/// The true reference sphere, in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    pub center_base_mm: Vector3<f64>,
    pub diameter_mm: f64,
}

/// What the renderer added.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Grey levels, on the image's own scale.
    pub pixel_sigma: f64,
    /// On the encoder readings of poses and scan frames.
    pub encoder_sigma_deg: f64,
}

/// The contents of truth.yaml.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub camera: Camera,
    /// X = T_H←C.
    pub hand_eye: Option<Iso3>,
    /// Z = T_B←W.
    pub robot_world: Option<Iso3>,
    pub laser_plane: Option<Plane>,
    pub sphere: Option<Sphere>,
    /// True θ0 minus the θ0 written in session.yaml, per joint.
    pub theta0_error_deg: Option<[f64; 6]>,
    pub noise: Noise,
}

const KEYS: &[&str] = &[
    "format",
    "intrinsics",
    "hand_eye",
    "robot_world",
    "laser_plane",
    "sphere",
    "theta0_error_deg",
    "noise",
];

impl Truth {
    /// Reads and checks a truth.yaml file; every problem at once on failure.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut diags = Vec::new();
        let truth = yaml::parse_file(path, &text, &mut diags).and_then(|root| {
            let mut c = Checker::new(path);
            let t = check(&mut c, &root);
            diags.extend(c.diagnostics);
            t
        });
        match truth {
            Some(t) if diags.is_empty() => Ok(t),
            _ => Err(Error::Invalid(Diagnostics(diags))),
        }
    }
}

fn check(c: &mut Checker, root: &Node) -> Option<Truth> {
    let f = c.fields(root, "", KEYS, &["format", "intrinsics", "noise"])?;
    if let Some(n) = f.get("format") {
        let s = c.string(n, "format")?;
        if s != TRUTH_FORMAT {
            c.error(n, format!("`format` must be `{TRUTH_FORMAT}`, found `{s}`"));
        }
    }
    let camera = f.get("intrinsics").and_then(|n| {
        let keys = ["fu", "fv", "u0", "v0", "k1", "k2", "p1", "p2"];
        let g = c.fields(n, "intrinsics.", &keys, &keys)?;
        let mut v = [0.0; 8];
        let mut ok = true;
        for (slot, k) in v.iter_mut().zip(keys) {
            match g
                .get(k)
                .and_then(|x| c.number(x, &format!("intrinsics.{k}")))
            {
                Some(x) => *slot = x,
                None => ok = false,
            }
        }
        ok.then_some(Camera {
            intrinsics: Intrinsics {
                fu: v[0],
                fv: v[1],
                u0: v[2],
                v0: v[3],
            },
            distortion: Distortion {
                k1: v[4],
                k2: v[5],
                p1: v[6],
                p2: v[7],
            },
        })
    });
    let hand_eye = opt(c, f.get("hand_eye"), |c, n| transform(c, n, "hand_eye"));
    let robot_world = opt(c, f.get("robot_world"), |c, n| {
        transform(c, n, "robot_world")
    });
    let laser_plane = opt(c, f.get("laser_plane"), |c, n| {
        let g = c.fields(n, "laser_plane.", &["normal", "d_mm"], &["normal", "d_mm"])?;
        let normal = g
            .get("normal")
            .and_then(|x| c.unit_vector::<3>(x, "laser_plane.normal"));
        let d = g.get("d_mm").and_then(|x| c.number(x, "laser_plane.d_mm"));
        Some(Plane {
            normal: Vector3::from(normal?),
            d_mm: d?,
        })
    });
    let sphere = opt(c, f.get("sphere"), |c, n| {
        let keys = ["center_base_mm", "diameter_mm"];
        let g = c.fields(n, "sphere.", &keys, &keys)?;
        let centre = g
            .get("center_base_mm")
            .and_then(|x| c.vector::<3>(x, "sphere.center_base_mm"));
        let dia = g
            .get("diameter_mm")
            .and_then(|x| c.positive(x, "sphere.diameter_mm"));
        Some(Sphere {
            center_base_mm: Vector3::from(centre?),
            diameter_mm: dia?,
        })
    });
    let theta0 = opt(c, f.get("theta0_error_deg"), |c, n| {
        c.vector::<6>(n, "theta0_error_deg")
    });
    let noise = f.get("noise").and_then(|n| {
        let keys = ["pixel_sigma", "encoder_sigma_deg"];
        let g = c.fields(n, "noise.", &keys, &keys)?;
        let p = g
            .get("pixel_sigma")
            .and_then(|x| c.number(x, "noise.pixel_sigma"));
        let e = g
            .get("encoder_sigma_deg")
            .and_then(|x| c.number(x, "noise.encoder_sigma_deg"));
        Some(Noise {
            pixel_sigma: p?,
            encoder_sigma_deg: e?,
        })
    });
    Some(Truth {
        camera: camera?,
        hand_eye: hand_eye?,
        robot_world: robot_world?,
        laser_plane: laser_plane?,
        sphere: sphere?,
        theta0_error_deg: theta0?,
        noise: noise?,
    })
}

/// `Some(None)` when absent, `Some(Some(v))` when present and valid, `None` when invalid.
fn opt<T>(
    c: &mut Checker,
    n: Option<&Node>,
    f: impl FnOnce(&mut Checker, &Node) -> Option<T>,
) -> Option<Option<T>> {
    match n {
        None => Some(None),
        Some(n) => f(c, n).map(Some),
    }
}

fn transform(c: &mut Checker, n: &Node, key: &str) -> Option<Iso3> {
    let p = format!("{key}.");
    let g = c.fields(n, &p, &["rotvec_rad", "t_mm"], &["rotvec_rad", "t_mm"])?;
    let rv = g
        .get("rotvec_rad")
        .and_then(|x| c.vector::<3>(x, &format!("{p}rotvec_rad")));
    let t = g
        .get("t_mm")
        .and_then(|x| c.vector::<3>(x, &format!("{p}t_mm")));
    Some(iso_from_rotvec(Vector3::from(rv?), Vector3::from(t?)))
}
