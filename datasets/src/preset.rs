//! Presets: complete, true descriptions of a measuring cell (camera, board, robot, hand–eye,
//! board placement, laser plane, reference sphere, optics and lighting).
//!
//! `paper` is the cell of Li, Wu, Ma, Xu (2009); `wide` is a different camera, board, sensor
//! geometry and polarity, so that nothing in robocal gets tuned to one setup.

use std::path::Path;

use nalgebra::Vector3;
use robocal_core::camera::{Camera, Distortion, Intrinsics};
use robocal_core::geometry::{Iso3, iso_from_rotvec};
use robocal_core::kinematics::DhChain;
use robocal_core::session::truth::Plane;
use robocal_core::session::{Markers, Polarity, Reference, Target, parse_robot};

use crate::{Error, Result};

/// The HP3 table, from the same file users read (`configs/robots/motoman-hp3.yaml`).
const HP3_YAML: &str = include_str!("../../configs/robots/motoman-hp3.yaml");

/// Names of the built-in presets.
pub const PRESETS: &[&str] = &["paper", "wide"];

/// Optics and lighting of the renderer. Grey levels are on the 8-bit scale (16-bit images
/// are scaled by 257).
#[derive(Debug, Clone, PartialEq)]
pub struct Look {
    /// Grey level of a surface of albedo 1 under the board image's lighting.
    pub board_level: f64,
    /// Albedo of the light and dark parts of the print.
    pub light_albedo: f64,
    pub dark_albedo: f64,
    /// Albedo of the table around the board, and of the reference sphere.
    pub table_albedo: f64,
    pub sphere_albedo: f64,
    /// Illumination gradient: relative change across the image width and height.
    pub gradient: [f64; 2],
    /// Defocus blur, Gaussian sigma in pixels.
    pub blur_sigma_px: f64,
    /// Laser sheet thickness, Gaussian sigma in mm (across the plane).
    pub sheet_sigma_mm: f64,
    /// Grey level of the laser line's peak on albedo 1, head-on.
    pub laser_level: f64,
    /// Ambient light in stripe and scan images, as a fraction of the board image's.
    pub ambient_factor: f64,
    /// Speckle: relative standard deviation of the laser's intensity, per pixel.
    pub speckle: f64,
    /// The ambient light's gradient in stripe and scan images, where it differs from the board
    /// image's (the room's lights changed between the two shots); `None`: the same.
    pub stripe_gradient: Option<[f64; 2]>,
    /// Natural vignetting: the irradiance falls off with the fourth power of the cosine of the
    /// field angle, on the ambient light and the laser's alike.
    pub vignetting: bool,
    /// A second, weaker laser sheet: a ghost of the projector's optics (a reflection in its
    /// window), parallel to the laser plane.
    pub ghost: Option<Ghost>,
}

/// A ghost of the laser sheet: parallel to it, `offset_mm` along its normal, with `gain` of its
/// irradiance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ghost {
    pub offset_mm: f64,
    pub gain: f64,
}

/// What stands around the board besides the table it lies on.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Surroundings {
    /// How far the table lies behind the board's face (mm along world +z): the board is a plate
    /// this thick, and light that runs past its edge falls on the table at another depth, with
    /// the plate's shadow beside it. 0: the table is the board's plane.
    pub table_depth_mm: f64,
    /// A ball on a stand in front of the board: its centre (world frame, mm; z < 0 is toward the
    /// camera) and radius. It hides part of the board in some views and catches the laser.
    pub occluder: Option<(Vector3<f64>, f64)>,
    /// The reference sphere stands in the calibration views too (it is always in the scan).
    pub sphere_in_view: bool,
}

/// A measuring cell, as it truly is.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub preset: String,
    pub width: u32,
    pub height: u32,
    pub camera: Camera,
    pub target: Target,
    pub robot_model: String,
    /// The DH table as written in session.yaml (the nominal one).
    pub chain: DhChain,
    /// X = T_H←C.
    pub hand_eye: Iso3,
    /// Z = T_B←W: the board's place in the base frame, face up on the table.
    pub robot_world: Iso3,
    /// The laser plane in the camera frame.
    pub laser_plane: Plane,
    /// The certificate of the reference sphere.
    pub reference: Reference,
    /// Where the sphere rests on the table, world x and y (mm); its centre is at z = −R.
    pub sphere_world_xy_mm: [f64; 2],
    /// Distance from the camera to the board's centre in calibration poses, mm.
    pub view_distance_mm: f64,
    /// The range of the calibration views' angle off the board's normal, degrees.
    pub view_tilt_deg: [f64; 2],
    pub look: Look,
    pub surroundings: Surroundings,
}

impl Cell {
    /// A built-in preset by name.
    pub fn preset(name: &str) -> Result<Self> {
        let hp3 = parse_robot(Path::new("configs/robots/motoman-hp3.yaml"), HP3_YAML)?;
        let chain = hp3
            .dh
            .ok_or_else(|| Error::Preset("the HP3 file has no dh table".into()))?;
        let model = hp3.model.unwrap_or_else(|| "MOTOMAN-HP3".into());
        match name {
            "paper" => Ok(Self {
                preset: name.into(),
                width: 768,
                height: 576,
                camera: Camera {
                    intrinsics: Intrinsics {
                        fu: 1271.65,
                        fv: 1322.52,
                        u0: 346.14,
                        v0: 262.60,
                    },
                    distortion: Distortion {
                        k1: -0.12,
                        k2: 0.0,
                        p1: 0.0,
                        p2: 0.0,
                    },
                },
                target: Target {
                    rows: 7,
                    cols: 9,
                    pitch_mm: 5.0,
                    diameter_mm: 2.5,
                    markers: Some(Markers {
                        cells: vec![[0, 0], [0, 1], [1, 0]],
                        diameter_mm: 3.5,
                    }),
                    polarity: Polarity::DarkOnLight,
                },
                robot_model: model,
                chain,
                hand_eye: iso_from_rotvec(
                    Vector3::new(-0.3087, 0.2362, 3.0369),
                    Vector3::new(29.19, 5.37, 62.64),
                ),
                robot_world: iso_from_rotvec(
                    Vector3::new(std::f64::consts::PI, 0.0, 0.0),
                    Vector3::new(400.0, 0.0, -350.0),
                ),
                laser_plane: unit_plane(Vector3::new(0.628974, -0.049198, 0.775868), -79.8728),
                reference: Reference {
                    diameter_mm: 44.8614,
                    uncertainty_mm: 0.001,
                    source: Some("CMM".into()),
                },
                sphere_world_xy_mm: [120.0, -10.0],
                view_distance_mm: 103.0,
                view_tilt_deg: [15.0, 35.0],
                look: Look {
                    board_level: 215.0,
                    light_albedo: 0.95,
                    dark_albedo: 0.12,
                    table_albedo: 0.45,
                    sphere_albedo: 0.8,
                    gradient: [0.12, -0.08],
                    blur_sigma_px: 0.7,
                    sheet_sigma_mm: 0.12,
                    laser_level: 190.0,
                    ambient_factor: 0.3,
                    speckle: 0.12,
                    stripe_gradient: None,
                    vignetting: false,
                    ghost: None,
                },
                surroundings: Surroundings::default(),
            }),
            "wide" => Ok(Self {
                preset: name.into(),
                width: 1280,
                height: 1024,
                camera: Camera {
                    intrinsics: Intrinsics {
                        fu: 1805.3,
                        fv: 1802.1,
                        u0: 652.4,
                        v0: 498.7,
                    },
                    distortion: Distortion {
                        k1: -0.21,
                        k2: 0.09,
                        p1: 3.5e-4,
                        p2: -2.2e-4,
                    },
                },
                target: Target {
                    rows: 8,
                    cols: 11,
                    pitch_mm: 15.0,
                    diameter_mm: 7.0,
                    markers: Some(Markers {
                        cells: vec![[0, 0], [0, 1], [1, 0], [7, 10]],
                        diameter_mm: 10.0,
                    }),
                    polarity: Polarity::LightOnDark,
                },
                robot_model: model,
                chain,
                hand_eye: iso_from_rotvec(
                    Vector3::new(0.021, -0.034, 1.571),
                    Vector3::new(-42.0, 61.5, 88.0),
                ),
                robot_world: iso_from_rotvec(
                    Vector3::new(std::f64::consts::PI, 0.0, 0.0),
                    Vector3::new(330.0, -140.0, -420.0),
                ),
                laser_plane: unit_plane(Vector3::new(0.8, 0.03, 0.6), -240.0),
                reference: Reference {
                    diameter_mm: 38.1007,
                    uncertainty_mm: 0.0008,
                    source: Some("CMM".into()),
                },
                sphere_world_xy_mm: [-60.0, 60.0],
                view_distance_mm: 400.0,
                view_tilt_deg: [15.0, 35.0],
                look: Look {
                    board_level: 200.0,
                    light_albedo: 0.9,
                    dark_albedo: 0.08,
                    table_albedo: 0.3,
                    sphere_albedo: 0.7,
                    gradient: [-0.1, 0.15],
                    blur_sigma_px: 1.0,
                    sheet_sigma_mm: 0.25,
                    laser_level: 170.0,
                    ambient_factor: 0.2,
                    speckle: 0.15,
                    stripe_gradient: None,
                    vignetting: false,
                    ghost: None,
                },
                surroundings: Surroundings::default(),
            }),
            other => Err(Error::Preset(format!(
                "unknown preset `{other}`; known presets: {}",
                PRESETS.join(", ")
            ))),
        }
    }

    /// Centre (world frame) of a sphere of `radius_mm` resting on the table at its place.
    pub fn sphere_center_world(&self, radius_mm: f64) -> Vector3<f64> {
        Vector3::new(
            self.sphere_world_xy_mm[0],
            self.sphere_world_xy_mm[1],
            self.surroundings.table_depth_mm - radius_mm,
        )
    }

    /// The same optics on a sensor `scale` times finer per side (focal lengths, principal
    /// point and defocus blur scaled with it): larger (or smaller) images of the same scene.
    pub fn scaled(&self, scale: f64) -> Self {
        let mut cell = self.clone();
        cell.width = (f64::from(cell.width) * scale).round() as u32;
        cell.height = (f64::from(cell.height) * scale).round() as u32;
        let k = &mut cell.camera.intrinsics;
        k.fu *= scale;
        k.fv *= scale;
        // Pixel centres at integers: the image's corner (−0.5, −0.5) stays the corner.
        k.u0 = (k.u0 + 0.5) * scale - 0.5;
        k.v0 = (k.v0 + 0.5) * scale - 0.5;
        cell.look.blur_sigma_px *= scale;
        cell
    }
}

fn unit_plane(n: Vector3<f64>, d_mm: f64) -> Plane {
    let norm = n.norm();
    Plane {
        normal: n / norm,
        d_mm: d_mm / norm,
    }
}
