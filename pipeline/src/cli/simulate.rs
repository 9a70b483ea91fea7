//! `robocal simulate`: one session from a preset, or a multi-night archive from a scenario.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use robocal_core::session::Timestamp;
use robocal_core::session::layout::{FlangeLayout, LengthUnit, RotationColumns};
use robocal_datasets::preset::{Cell, PRESETS};
use robocal_datasets::scenario::Scenario;
use robocal_datasets::simulate::{Options, Variant, write_session};
use robocal_datasets::variation::{Variation, apply_all};

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum LayoutArg {
    /// x,y,z and qw,qx,qy,qz (ABB).
    Quaternion,
    /// W,P,R in degrees (FANUC, Yaskawa).
    Wpr,
    /// A,B,C in degrees (KUKA).
    Abc,
    /// A rotation vector in radians (UR).
    Rotvec,
    /// The 3×4 matrix [R | t], row by row.
    Matrix,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum VariantArg {
    /// Encoder readings and the DH table.
    Joints,
    /// The controller's flange pose (x, y, z, quaternion).
    Flange,
    /// No robot: camera and laser plane only.
    Bench,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A built-in cell: paper (Li et al. 2009) or wide.
    #[arg(long, conflicts_with = "scenario")]
    pub preset: Option<String>,
    /// A multi-night drift scenario (YAML, see configs/scenarios/).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Output root; sessions go to OUT/YYYY-MM-DD/<session_id>/.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Calibration poses.
    #[arg(long, default_value_t = 8)]
    pub poses: usize,
    /// Scan frames across the reference sphere (0: no scan).
    #[arg(long, default_value_t = 60)]
    pub scan_frames: usize,
    /// Leave out the stripe images (and so the scan).
    #[arg(long)]
    pub no_stripe: bool,
    /// Gaussian pixel noise, grey levels on the image's scale.
    #[arg(long, default_value_t = 1.5)]
    pub pixel_sigma: f64,
    /// Gaussian noise on every encoder reading, degrees.
    #[arg(long, default_value_t = 0.0)]
    pub encoder_sigma_deg: f64,
    /// True θ0 minus written θ0, six comma-separated values in degrees.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub theta0_error_deg: Option<Vec<f64>>,
    /// Image bit depth: 8 or 16.
    #[arg(long, default_value_t = 8)]
    pub bits: u8,
    #[arg(long, value_enum, default_value_t = VariantArg::Joints)]
    pub variant: VariantArg,
    /// How `--variant flange` writes the poses (docs/session-format.md, "Robot columns").
    #[arg(long, value_enum, default_value_t = LayoutArg::Quaternion)]
    pub pose_layout: LayoutArg,
    /// Flange positions in metres (`x_m,y_m,z_m`) rather than millimetres.
    #[arg(long)]
    pub metres: bool,
    /// RFC 3339 recording time (default 2026-12-01T02:00:00Z).
    #[arg(long)]
    pub recorded_at: Option<String>,
    #[arg(long, default_value = "cell-1")]
    pub station: String,
    #[arg(long, default_value = "ls-01")]
    pub sensor: String,
    /// Variations of the preset, comma-separated (light-on-dark, dim-ambient, off-board,
    /// sphere-in-view, ghost, 16-bit, jpeg, blur, noise-4x, small, large, occluder,
    /// steep-tilt, no-markers; docs/simulator.md says what each does).
    #[arg(long, value_delimiter = ',')]
    pub variation: Vec<String>,
}

pub fn run(a: Args) -> anyhow::Result<ExitCode> {
    if let Some(path) = &a.scenario {
        let scenario = Scenario::read(path)?;
        let written = scenario.write_archive(&a.out)?;
        println!(
            "wrote {} sessions of scenario {} under {}",
            written.len(),
            path.display(),
            a.out.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let Some(preset) = &a.preset else {
        bail!(
            "give --preset NAME ({}) or --scenario FILE",
            PRESETS.join(", ")
        );
    };
    let mut cell = Cell::preset(preset)?;
    let mut opts = Options::new(a.seed);
    opts.poses = a.poses;
    opts.scan_frames = a.scan_frames;
    opts.stripe = !a.no_stripe;
    opts.pixel_sigma = a.pixel_sigma;
    opts.encoder_sigma_deg = a.encoder_sigma_deg;
    if let Some(t) = &a.theta0_error_deg {
        opts.theta0_error_deg = t.as_slice().try_into().map_err(|_| {
            anyhow::anyhow!(
                "--theta0-error-deg needs six comma-separated values (degrees), got {}",
                t.len()
            )
        })?;
    }
    opts.bits = a.bits;
    opts.variant = match a.variant {
        VariantArg::Joints => Variant::Joints,
        VariantArg::Flange => Variant::Flange,
        VariantArg::Bench => Variant::Bench,
    };
    opts.pose_layout = FlangeLayout {
        rotation: match a.pose_layout {
            LayoutArg::Quaternion => RotationColumns::Quaternion,
            LayoutArg::Wpr => RotationColumns::Wpr,
            LayoutArg::Abc => RotationColumns::Abc,
            LayoutArg::Rotvec => RotationColumns::RotationVector,
            LayoutArg::Matrix => RotationColumns::Matrix,
        },
        unit: if a.metres {
            LengthUnit::Metre
        } else {
            LengthUnit::Millimetre
        },
    };
    if let Some(t) = &a.recorded_at {
        opts.recorded_at = Timestamp::parse(t)
            .map_err(anyhow::Error::msg)
            .context("--recorded-at")?;
    }
    opts.station = a.station;
    opts.sensor = a.sensor;
    let variations = a
        .variation
        .iter()
        .map(|v| Variation::parse(v))
        .collect::<Result<Vec<_>, _>>()?;
    apply_all(&variations, &mut cell, &mut opts);
    let dir = write_session(&cell, &opts, &a.out)?;
    println!("{}", dir.display());
    Ok(ExitCode::SUCCESS)
}
