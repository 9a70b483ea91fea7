//! Stage `sphere_fit`: the reference sphere from the scan's point cloud.
//!
//! 1. **Start.** The table is removed first: the plane that random triples of points find
//!    holding the most points (when it holds a fifth of them or more). Then random samples of
//!    4 nearby points (a seed and three points drawn among those within a sphere's diameter
//!    of it) give algebraic spheres (`|p|² + D·p + E = 0`, linear); the one that
//!    explains most points within a tolerance — and, with a certificate, has about its
//!    diameter — wins. Both searches count on an even sample of a few thousand points.
//! 2. **Geometric least squares** of the radial residuals `|p − c| − r` over the inliers,
//!    with points beyond 3 robust sigmas dropped, repeated.
//! 3. **Geometry cut.** Where the sheet meets the sphere at a grazing angle, or the camera
//!    sees the surface at a grazing angle, the stripe's profile is stretched and skewed by the
//!    curvature (its light falls off with the cosine of incidence across its width), and its
//!    centre no longer marks the sheet's centre: such points are dropped, and the fit repeated.
//! 4. **The sheet's thickness.** A sheet of finite thickness draws its stripe on a ball a few
//!    hundredths of a pixel inside the centre line, always to the same side: the points lie
//!    about 1.7 σ²/R inside the surface and more (σ the sheet's Gaussian thickness). σ is
//!    measured from the profiles' widths; what correcting each point for its modelled bias
//!    would change in the fit is added to the diameter's and centre's standard deviations, not
//!    applied (`thickness`: the model's mean bias is the measured one, its pattern over the
//!    ball is not).
//! 5. **The encoders' noise** (when the calibration estimated it, and the frames have joint
//!    readings): each frame's readings are off by their own small errors, which move all of
//!    that frame's points together, by about 0.04 mm at 0.005° on the HP3. The plain fit takes
//!    that for independent point noise: its diameter scatters by several hundredths of a mm and
//!    its sds are several times too small. The last fit has each frame's six reading errors as
//!    unknowns under that prior (eliminated frame by frame), and is trimmed again.
//! 6. **Figures** (ISO 10360-style, VDI/VDE 2634): size error PS = fitted − certified diameter,
//!    form error PF = range of the radial residuals (after each frame's correction, where 5
//!    applies), RMS of the residuals; standard deviations of the centre and diameter from the
//!    fit, scaled by the Birge ratio of the frames where they disagree beyond their points'
//!    noise (a bias of the stripe on the ball that changes from frame to frame), and with the
//!    calibration's own uncertainty propagated through the scan.

use nalgebra::{Point3, Vector3};

use crate::stage::{Ctx, Stage};
use crate::vocab::scan::Sphere as Fit;
use crate::vocab::{Calibration, PointCloud, Scan};
use crate::{Error, Result};

mod encoders;
mod fit;
mod thickness;
mod uncertainty;
pub use encoders::Encoders;
pub use fit::{algebraic, fit};
use uncertainty::with_calibration_uncertainty;

/// Parameters of `sphere_fit`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "SphereFitParams")]
pub struct Params {
    /// Inlier tolerance of the start, mm.
    pub start_tolerance_mm: f64,
    /// Points beyond this many robust sigmas are dropped.
    pub trim_sigmas: f64,
    /// Random samples tried for the start.
    pub samples: usize,
    /// With a certificate, start spheres must be within this fraction of its diameter.
    pub diameter_tolerance: f64,
    /// Smallest angle between the laser sheet and the sphere's surface at a kept point, degrees.
    pub min_sheet_angle_deg: f64,
    /// Largest angle between the viewing ray and the surface normal at a kept point, degrees.
    pub max_view_angle_deg: f64,
    /// Add the laser sheet's modelled thickness effect on the ball (σ from the stripe
    /// profiles' widths) to the sphere's standard deviations; see the module docs.
    pub sheet_thickness: bool,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            start_tolerance_mm: 0.2,
            trim_sigmas: 3.0,
            samples: 500,
            diameter_tolerance: 0.1,
            min_sheet_angle_deg: 45.0,
            max_view_angle_deg: 80.0,
            sheet_thickness: true,
        }
    }
}

/// The geometry a scan point was measured with (base frame), and its stripe profile's spread.
#[derive(Debug, Clone, Copy)]
pub struct Seen {
    pub camera_mm: Point3<f64>,
    pub sheet_normal: Vector3<f64>,
    /// The camera's rotation, base → camera frame, and its focal lengths (px): the local scale
    /// of the image the sheet's thickness model needs.
    pub rot_cam_base: nalgebra::UnitQuaternion<f64>,
    pub focal_px: [f64; 2],
    /// The profile's variance across the stripe, px² (NaN where not measured).
    pub spread_px2: f64,
}

fn degenerate(reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage: SphereFit::KIND,
        reason: reason.into(),
    }
}
fn rms_of(res: &[f64]) -> f64 {
    (res.iter().map(|r| r * r).sum::<f64>() / res.len() as f64).sqrt()
}

/// The fit of centre `c` and radius `r` with variances `var(j)` of (c, r) and the residuals
/// of the `kept` points.
fn figures(
    c: Point3<f64>,
    r: f64,
    var: impl Fn(usize) -> f64,
    res: &[f64],
    certified_mm: Option<f64>,
    kept: Vec<usize>,
    points: usize,
) -> Fit {
    let pf =
        res.iter().copied().fold(f64::MIN, f64::max) - res.iter().copied().fold(f64::MAX, f64::min);
    let sd = |j: usize| var(j).max(0.0).sqrt();
    let diameter = 2.0 * r;
    Fit {
        center_mm: c,
        diameter_mm: diameter,
        center_sd_mm: [sd(0), sd(1), sd(2)],
        diameter_sd_mm: 2.0 * sd(3),
        ps_mm: certified_mm.map(|d| diameter - d),
        pf_mm: pf,
        rms_mm: rms_of(res),
        inliers: kept.len(),
        kept,
        points,
        sheet: None,
    }
}

/// How much more the scan frames disagree about the sphere than their points' noise explains:
/// the Birge ratio √(χ²/(F − 1)) of the frames' mean radial residuals, each against its
/// standard error σ/√n_f (σ the kept points' RMS residual). About 1 when the points scatter
/// independently about one sphere; above it when a bias changes from frame to frame (the
/// stripe's profile skewed by the ball's shading where blur widens it, a second reflection),
/// which the fit's own standard deviations, computed as if the points were independent, do
/// not hold. `None` with fewer than 3 frames.
fn frame_consistency(points: &[Point3<f64>], frame_of: &[usize], sphere: &Fit) -> Option<f64> {
    let r = sphere.diameter_mm / 2.0;
    let mut per_frame: std::collections::BTreeMap<usize, (f64, usize)> = Default::default();
    let mut ss = 0.0;
    for &k in &sphere.kept {
        let res = (points.get(k)? - sphere.center_mm).norm() - r;
        let e = per_frame.entry(*frame_of.get(k)?).or_default();
        e.0 += res;
        e.1 += 1;
        ss += res * res;
    }
    let n = sphere.kept.len() as f64;
    let frames = per_frame.len();
    if frames < 3 || n < 10.0 {
        return None;
    }
    let var = ss / n;
    let chi2: f64 = per_frame
        .values()
        .map(|&(sum, m)| {
            let mean = sum / m as f64;
            mean * mean * m as f64 / var
        })
        .sum();
    // One degree of freedom goes to the radius (the residuals' overall mean is zero).
    Some((chi2 / (frames - 1) as f64).sqrt())
}

crate::inputs! {
    /// Input of `sphere_fit`: the scan's points and, for the uncertainty it adds, the
    /// calibration they were measured with.
    pub struct Inputs<'a> {
        pub points: &'a PointCloud,
        pub calibration: Option<&'a Calibration>,
    }
}

crate::outputs! {
    /// Output of `sphere_fit`: the scan with its sphere.
    pub struct Outputs {
        pub sphere: Scan,
    }
}

/// Stage `sphere_fit`.
pub struct SphereFit;

impl Stage for SphereFit {
    const KIND: &'static str = "sphere_fit";
    const SUMMARY: &'static str = "sphere by RANSAC and geometric least squares; PS, PF, RMS with uncertainty (the calibration's own included when given)";
    type Params = Params;
    type Inputs<'a> = Inputs<'a>;
    type Outputs = Outputs;

    fn run(ctx: &Ctx<'_>, params: &Params, i: Inputs<'_>) -> Result<Outputs> {
        let certified_mm = ctx.session.meta.reference.as_ref().map(|r| r.diameter_mm);
        Ok(Outputs {
            sphere: scan(i.points, i.calibration, certified_mm, params)?,
        })
    }
}

/// The sphere of a scan's point cloud; with the calibration, its uncertainty includes the
/// calibration's own.
pub fn scan(
    cloud: &PointCloud,
    calibration: Option<&Calibration>,
    certified_mm: Option<f64>,
    params: &Params,
) -> Result<Scan> {
    let all: Vec<Point3<f64>> = cloud
        .points
        .iter()
        .flat_map(|p| p.base_mm.iter().copied())
        .collect();
    // The camera's focal lengths (px), for the sheet's thickness model; a scan without a
    // calibration is fitted without it.
    let focal_px = calibration.map_or([f64::NAN; 2], |c| {
        let k = &c.refined.camera.intrinsics;
        [k.fu, k.fv]
    });
    // Each point's geometry, and its spread where the stripe stage measured it (one per point).
    let seen: Vec<Seen> = cloud
        .points
        .iter()
        .flat_map(|f| {
            let spread = (f.spread_px2.len() == f.base_mm.len()).then_some(&f.spread_px2);
            (0..f.base_mm.len()).map(move |k| Seen {
                camera_mm: f.camera_base_mm,
                sheet_normal: f.sheet_normal_base,
                rot_cam_base: f.pose_base_cam.rotation.inverse(),
                focal_px,
                spread_px2: spread.map_or(f64::NAN, |s| s[k]),
            })
        })
        .collect();
    // The encoders' noise, as the calibration estimated it, moves each frame's points
    // together; with the frames' joint axes the fit models it.
    let sigma_deg = calibration
        .and_then(|c| c.refined.kinematics.as_ref())
        .and_then(|k| k.encoder_sigma_deg)
        .filter(|s| *s > 0.0);
    let axes: Option<Vec<_>> = cloud.points.iter().map(|f| f.joint_axes).collect();
    let frame_of: Vec<usize> = cloud
        .points
        .iter()
        .enumerate()
        .flat_map(|(k, f)| std::iter::repeat_n(k, f.base_mm.len()))
        .collect();
    let encoders = match (sigma_deg, &axes) {
        (Some(sigma_deg), Some(axes)) => Some(Encoders {
            sigma_deg,
            frame_of: &frame_of,
            axes,
        }),
        _ => None,
    };
    let mut sphere = fit(&all, Some(&seen), certified_mm, params, encoders.as_ref())?;
    if encoders.is_none() {
        // Frames that disagree beyond their noise: the fit's sds, which take every point as
        // independent, are scaled by the Birge ratio (where the encoders are modelled, the
        // frames' own corrections take that disagreement instead).
        if let Some(b) = frame_consistency(&all, &frame_of, &sphere).filter(|b| *b > 1.0) {
            sphere.diameter_sd_mm *= b;
            for s in &mut sphere.center_sd_mm {
                *s *= b;
            }
        }
    }
    let scan = Scan {
        frames: cloud.frames,
        frames_without_stripe: cloud.frames_without_stripe.clone(),
        points: cloud.points.clone(),
        sphere,
    };
    Ok(match calibration {
        Some(c) => with_calibration_uncertainty(scan, &c.refined),
        None => scan,
    })
}
