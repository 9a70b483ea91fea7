//! Variations: what real cells vary in, applied to a preset and a session's options, so that
//! what passes here passes on sessions the project's own presets never made. Each states its
//! physics; docs/simulator.md lists them, and `robocal simulate --variation a,b` combines them.

use nalgebra::Vector3;
use robocal_core::session::Polarity;

use crate::preset::{Cell, Ghost};
use crate::simulate::{ImageFormat, Options};
use crate::{Error, Result};

/// One way a cell or a session departs from its preset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variation {
    LightOnDark,
    DimAmbient,
    OffBoard,
    SphereInView,
    Ghost,
    Bits16,
    Jpeg,
    Blur,
    Noise4,
    Small,
    Large,
    Occluder,
    SteepTilt,
    NoMarkers,
}

/// Every variation, in the order docs/simulator.md lists them.
pub const VARIATIONS: &[Variation] = &[
    Variation::LightOnDark,
    Variation::DimAmbient,
    Variation::OffBoard,
    Variation::SphereInView,
    Variation::Ghost,
    Variation::Bits16,
    Variation::Jpeg,
    Variation::Blur,
    Variation::Noise4,
    Variation::Small,
    Variation::Large,
    Variation::Occluder,
    Variation::SteepTilt,
    Variation::NoMarkers,
];

impl Variation {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Variation::LightOnDark => "light-on-dark",
            Variation::DimAmbient => "dim-ambient",
            Variation::OffBoard => "off-board",
            Variation::SphereInView => "sphere-in-view",
            Variation::Ghost => "ghost",
            Variation::Bits16 => "16-bit",
            Variation::Jpeg => "jpeg",
            Variation::Blur => "blur",
            Variation::Noise4 => "noise-4x",
            Variation::Small => "small",
            Variation::Large => "large",
            Variation::Occluder => "occluder",
            Variation::SteepTilt => "steep-tilt",
            Variation::NoMarkers => "no-markers",
        }
    }

    /// What it does to the light and the scene.
    pub fn physics(self) -> &'static str {
        match self {
            Variation::LightOnDark => {
                "bright circles (albedo 0.92) on a dark plate (0.06); the laser's exposure set for the dark plate (2.5 × the preset's level), so the stripe saturates over the circles it meets near head-on"
            }
            Variation::DimAmbient => {
                "stripe and scan images taken with the room's lights dimmed: the ambient light at 15% of the preset's share, falling off from the other side of the image"
            }
            Variation::OffBoard => {
                "the board on a plate whose face is 15% of the viewing distance above the table: the stripe runs past the board onto the table at that depth, with the plate's shadow beside it"
            }
            Variation::SphereInView => {
                "the reference sphere stands beside the board in the calibration views: it hides part of the table, and the stripe runs onto it in the views whose sheet passes it"
            }
            Variation::Ghost => {
                "a second, weaker laser sheet (30% of the irradiance) parallel to the plane at 3% of the viewing distance: a reflection in the projector's window"
            }
            Variation::Bits16 => "16-bit images (the 8-bit levels × 257, then the noise)",
            Variation::Jpeg => {
                "every image a JPEG at quality 92, as a camera that compresses writes it: block artefacts and ringing at edges"
            }
            Variation::Blur => {
                "defocus blur three times the preset's, and natural vignetting (cos⁴ of the field angle) on the ambient light and the laser alike"
            }
            Variation::Noise4 => "four times the preset's pixel noise",
            Variation::Small => {
                "the same optics on a sensor half as fine per side (focal lengths, principal point and blur scaled)"
            }
            Variation::Large => "the same optics on a sensor 1.5 times as fine per side",
            Variation::Occluder => {
                "a ball (0.8 pitch in radius) on a stand in front of the board, over its bottom edge, at 10% of the viewing distance: it hides circles in some views and catches the laser"
            }
            Variation::SteepTilt => {
                "calibration views 45–60° off the board's normal (the presets: 15–35°): circles foreshortened to ellipses of 1.4–2 : 1"
            }
            Variation::NoMarkers => {
                "every circle of the board alike (no markers; robocal-session/2): its labels known up to the grid's half turn, resolved per view from the robot"
            }
        }
    }

    /// The variation of this name.
    pub fn parse(name: &str) -> Result<Self> {
        VARIATIONS
            .iter()
            .copied()
            .find(|v| v.name() == name)
            .ok_or_else(|| {
                Error::Preset(format!(
                    "unknown variation `{name}`; known: {}",
                    VARIATIONS
                        .iter()
                        .map(|v| v.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })
    }

    /// Applies it to a cell and a session's options.
    pub fn apply(self, cell: &mut Cell, opts: &mut Options) {
        let look = &mut cell.look;
        let view = cell.view_distance_mm;
        let t = &cell.target;
        match self {
            Variation::LightOnDark => {
                cell.target.polarity = Polarity::LightOnDark;
                look.light_albedo = 0.92;
                look.dark_albedo = 0.06;
                look.laser_level *= 2.5;
            }
            Variation::DimAmbient => {
                look.ambient_factor *= 0.15;
                let g = look.gradient;
                look.stripe_gradient = Some([-g[1] * 1.5, g[0] * 1.5]);
            }
            Variation::OffBoard => cell.surroundings.table_depth_mm = 0.15 * view,
            Variation::SphereInView => {
                // Beside the board's left edge, halfway down it, just off the plate.
                let r = cell.reference.diameter_mm / 2.0;
                let margin = crate::render::BOARD_MARGIN_PITCHES * t.pitch_mm;
                cell.sphere_world_xy_mm = [
                    -margin - r - 0.5 * t.pitch_mm,
                    f64::from(t.rows - 1) * t.pitch_mm / 2.0,
                ];
                cell.surroundings.sphere_in_view = true;
            }
            Variation::Ghost => {
                look.ghost = Some(Ghost {
                    offset_mm: 0.03 * view,
                    gain: 0.3,
                });
            }
            Variation::Bits16 => opts.bits = 16,
            Variation::Jpeg => opts.image_format = ImageFormat::Jpeg { quality: 92 },
            Variation::Blur => {
                look.blur_sigma_px *= 3.0;
                look.vignetting = true;
            }
            Variation::Noise4 => opts.pixel_sigma *= 4.0,
            Variation::Small => *cell = cell.scaled(0.5),
            Variation::Large => *cell = cell.scaled(1.5),
            Variation::Occluder => {
                // Over the board's bottom edge, halfway along it (away from the markers).
                let (x, y) = (
                    f64::from(t.cols / 2) * t.pitch_mm,
                    f64::from(t.rows - 2) * t.pitch_mm,
                );
                cell.surroundings.occluder =
                    Some((Vector3::new(x, y, -0.1 * view), 0.8 * t.pitch_mm));
            }
            Variation::SteepTilt => cell.view_tilt_deg = [45.0, 60.0],
            Variation::NoMarkers => cell.target.markers = None,
        }
    }
}

/// Applies variations in turn.
pub fn apply_all(variations: &[Variation], cell: &mut Cell, opts: &mut Options) {
    for v in variations {
        v.apply(cell, opts);
    }
}
