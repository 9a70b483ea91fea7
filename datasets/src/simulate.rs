//! One simulated session: poses, joint readings, images and truth, written to disk atomically
//! (`OUT/YYYY-MM-DD/<session_id>/` appears complete or not at all).

use std::fs;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ImageBuffer, Luma};
use nalgebra::{Point3, Vector3};
use rayon::prelude::*;
use robocal_core::geometry::Iso3;
use robocal_core::session::layout::FlangeLayout;
use robocal_core::session::truth::{Noise, Sphere, Truth};
use robocal_core::session::write::{
    PoseRow, ScanRow, poses_csv_in, scan_csv_in, session_yaml, truth_yaml,
};
use robocal_core::session::{Robot, RobotPose, SessionMeta, Timestamp};

use crate::preset::Cell;
use crate::render::{self, Frame, RayLut};
use crate::rng::Rng;
use crate::scene;
use crate::{Error, Result};

/// How the robot appears in poses.csv.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// Raw encoder readings and the DH table (the usual case).
    Joints,
    /// The controller's flange pose T_B←H, computed from its readings with the nominal table.
    Flange,
    /// No robot: a bench calibration of the sensor alone (no scan).
    Bench,
}

/// How the images are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    /// Lossless PNG (8 or 16 bits).
    Png,
    /// JPEG at this quality (1–100; 8 bits), as a camera that compresses writes it.
    Jpeg { quality: u8 },
}

impl ImageFormat {
    fn extension(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
            ImageFormat::Jpeg { .. } => "jpg",
        }
    }
}

/// Everything that varies between simulated sessions of one cell.
#[derive(Debug, Clone)]
pub struct Options {
    pub seed: u64,
    pub poses: usize,
    /// Scan frames across the reference sphere; 0 for no scan.
    pub scan_frames: usize,
    /// Whether stripe images are taken (without them there is no laser plane and no scan).
    pub stripe: bool,
    /// Gaussian pixel noise, grey levels on the image's own scale.
    pub pixel_sigma: f64,
    /// Gaussian noise on every written encoder reading.
    pub encoder_sigma_deg: f64,
    /// True θ0 minus the θ0 written in session.yaml.
    pub theta0_error_deg: [f64; 6],
    /// 8 or 16.
    pub bits: u8,
    pub image_format: ImageFormat,
    pub variant: Variant,
    /// How a `Flange` session writes its poses (robocal-session/2 for any but the quaternion
    /// in millimetres), as the controllers of real cells do.
    pub pose_layout: FlangeLayout,
    pub recorded_at: Timestamp,
    pub station: String,
    pub sensor: String,
    /// Default: `<station>-<date>T<HHMM>`.
    pub session_id: Option<String>,
}

impl Options {
    /// The defaults of `robocal simulate`: 8 poses, 60 scan frames, 1.5 grey levels of noise.
    pub fn new(seed: u64) -> Self {
        Self {
            seed,
            poses: 8,
            scan_frames: 60,
            stripe: true,
            pixel_sigma: 1.5,
            encoder_sigma_deg: 0.0,
            theta0_error_deg: [0.0; 6],
            bits: 8,
            image_format: ImageFormat::Png,
            variant: Variant::Joints,
            pose_layout: FlangeLayout::QUATERNION_MM,
            recorded_at: Timestamp::from_unix(1_796_090_400), // 2026-12-01T02:00:00Z
            station: "cell-1".into(),
            sensor: "ls-01".into(),
            session_id: None,
        }
    }

    pub fn session_id(&self) -> String {
        self.session_id.clone().unwrap_or_else(|| {
            let t = &self.recorded_at.text;
            // 2026-12-01T02:00:00Z → 2026-12-01T0200
            let hhmm: String = t
                .get(11..16)
                .unwrap_or("0000")
                .chars()
                .filter(char::is_ascii_digit)
                .collect();
            format!("{}-{}T{hhmm}", self.station, self.recorded_at.utc_date())
        })
    }
}

/// One image to render.
enum Shot {
    Board(Iso3),
    Stripe(Iso3),
    Scan(Iso3),
}

/// The geometry of a simulated session, before any image is rendered.
pub struct Plan {
    pub meta: SessionMeta,
    pub truth: Truth,
    /// True T_C←W of every calibration pose.
    pub views: Vec<Iso3>,
    /// True T_C←W of every scan frame.
    pub scan_views: Vec<Iso3>,
    pub pose_rows: Vec<PoseRow>,
    pub scan_rows: Vec<ScanRow>,
    /// True sphere centre in the world frame, and radius (with a scan, or where the sphere
    /// stands in the calibration views).
    pub sphere_world: Option<(Vector3<f64>, f64)>,
}

/// Plans a session: camera poses, joint readings, truth.
pub fn plan(cell: &Cell, opts: &Options) -> Result<Plan> {
    if opts.bits != 8 && opts.bits != 16 {
        return Err(Error::Preset(format!(
            "bit depth must be 8 or 16, not {}",
            opts.bits
        )));
    }
    if let ImageFormat::Jpeg { quality } = opts.image_format
        && (opts.bits != 8 || !(1..=100).contains(&quality))
    {
        return Err(Error::Preset(format!(
            "JPEG images are 8-bit, at a quality of 1 to 100 (asked: {} bits, quality {quality})",
            opts.bits
        )));
    }
    let mut rng = Rng::new(opts.seed, 0);
    let robot = opts.variant != Variant::Bench;
    let chain_true = cell.chain.with_theta0_offsets(&opts.theta0_error_deg);
    // A view the robot cannot reach is not a view a cell records.
    let reachable = |pose_cam_world: &Iso3| {
        !robot || {
            let pose_base_flange =
                cell.robot_world * pose_cam_world.inverse() * cell.hand_eye.inverse();
            scene::joints_for(&chain_true, &pose_base_flange, None).is_ok()
        }
    };
    let views = scene::calibration_views(cell, opts.poses, &mut rng, &reachable)?;
    let scan = robot && opts.stripe && opts.scan_frames > 0;
    let x = &cell.hand_eye;
    let z = &cell.robot_world;
    let mut enc_rng = Rng::new(opts.seed, 1);

    // The sphere as it truly is: within its certificate's uncertainty of the certified size.
    let radius =
        (cell.reference.diameter_mm + cell.reference.uncertainty_mm * rng.range(-0.5, 0.5)) / 2.0;
    let sphere_centre_w = cell.sphere_center_world(radius);
    let scan_views = if scan {
        scene::scan_views(cell, &sphere_centre_w, radius, opts.scan_frames)
    } else {
        vec![]
    };

    // Joint readings: IK on the true robot, then encoder noise on what is written.
    let mut previous: Option<[f64; 6]> = None;
    let mut robot_state = |pose_cam_world: &Iso3| -> Result<Option<RobotPose>> {
        if !robot {
            return Ok(None);
        }
        let pose_base_flange = z * pose_cam_world.inverse() * x.inverse();
        let q = scene::joints_for(&chain_true, &pose_base_flange, previous.as_ref())?;
        previous = Some(q);
        let written: [f64; 6] =
            std::array::from_fn(|i| q[i] + opts.encoder_sigma_deg * enc_rng.normal());
        Ok(Some(match opts.variant {
            Variant::Flange => RobotPose::Flange(cell.chain.pose_base_flange(&written)),
            _ => RobotPose::Joints(written),
        }))
    };
    let ext = opts.image_format.extension();
    let mut pose_rows = Vec::with_capacity(views.len());
    for (i, v) in views.iter().enumerate() {
        pose_rows.push(PoseRow {
            robot: robot_state(v)?,
            board_image: format!("board/pose_{i:03}.{ext}"),
            stripe_image: opts.stripe.then(|| format!("stripe/pose_{i:03}.{ext}")),
        });
    }
    let mut scan_rows = Vec::with_capacity(scan_views.len());
    for (k, v) in scan_views.iter().enumerate() {
        if let Some(r) = robot_state(v)? {
            scan_rows.push(ScanRow {
                robot: r,
                image: format!("scan/frame_{k:04}.{ext}"),
            });
        }
    }

    let meta = SessionMeta {
        // A board without markers on a robot, or a pose layout of version 2, needs /2.
        format_version: if robot && cell.target.markers.is_none()
            || opts.variant == Variant::Flange && opts.pose_layout.since_version() > 1
        {
            2
        } else {
            1
        },
        session_id: opts.session_id(),
        recorded_at: opts.recorded_at.clone(),
        station: opts.station.clone(),
        sensor: opts.sensor.clone(),
        width: cell.width,
        height: cell.height,
        robot: robot.then(|| Robot {
            model: Some(cell.robot_model.clone()),
            dh: (opts.variant == Variant::Joints).then_some(cell.chain),
        }),
        target: cell.target.clone(),
        reference: scan.then(|| cell.reference.clone()),
    };
    let truth = Truth {
        camera: cell.camera,
        hand_eye: robot.then_some(*x),
        robot_world: robot.then_some(*z),
        laser_plane: opts.stripe.then_some(cell.laser_plane),
        sphere: scan.then(|| Sphere {
            center_base_mm: (z * Point3::from(sphere_centre_w)).coords,
            diameter_mm: 2.0 * radius,
        }),
        theta0_error_deg: (opts.variant == Variant::Joints).then_some(opts.theta0_error_deg),
        noise: Noise {
            pixel_sigma: opts.pixel_sigma,
            encoder_sigma_deg: if robot { opts.encoder_sigma_deg } else { 0.0 },
        },
    };
    Ok(Plan {
        meta,
        truth,
        views,
        scan_views,
        pose_rows,
        scan_rows,
        sphere_world: (scan || cell.surroundings.sphere_in_view)
            .then_some((sphere_centre_w, radius)),
    })
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Renders a planned session into `dir` (which must exist and be empty).
fn render_into(cell: &Cell, opts: &Options, plan: &Plan, dir: &Path) -> Result<()> {
    let lut = RayLut::new(&cell.camera, cell.width, cell.height)?;
    let mut shots: Vec<(Shot, String)> = Vec::new();
    for (v, row) in plan.views.iter().zip(&plan.pose_rows) {
        shots.push((Shot::Board(*v), row.board_image.clone()));
        if let Some(s) = &row.stripe_image {
            shots.push((Shot::Stripe(*v), s.clone()));
        }
    }
    for (v, row) in plan.scan_views.iter().zip(&plan.scan_rows) {
        shots.push((Shot::Scan(*v), row.image.clone()));
    }
    for sub in ["board", "stripe", "scan"] {
        fs::create_dir_all(dir.join(sub)).map_err(io(dir))?;
    }
    // The reference sphere in the calibration views, where it stands in them.
    let balls: Vec<render::Ball> = match plan.sphere_world {
        Some((c, r)) if cell.surroundings.sphere_in_view => vec![(c, r, cell.look.sphere_albedo)],
        _ => Vec::new(),
    };
    shots
        .par_iter()
        .enumerate()
        .try_for_each(|(k, (shot, rel))| -> Result<()> {
            let mut rng = Rng::new(opts.seed, 1000 + k as u64);
            let frame = match shot {
                Shot::Board(pose) => render::board_image(cell, &lut, pose, &balls),
                Shot::Stripe(pose) => {
                    let (mut total, laser) = render::stripe_image(cell, &lut, pose, &balls);
                    render::add_speckle(&mut total, &laser, cell.look.speckle, &mut rng);
                    total
                }
                Shot::Scan(pose) => {
                    let (centre, radius) = plan.sphere_world.unwrap_or((Vector3::zeros(), 1.0));
                    let (mut total, laser) = render::scan_image(cell, &lut, pose, &centre, radius);
                    render::add_speckle(&mut total, &laser, cell.look.speckle, &mut rng);
                    total
                }
            };
            let frame = render::blur(&frame, cell.look.blur_sigma_px);
            write_image(&dir.join(rel), &frame, opts, &mut rng)
        })?;
    let files = [
        ("session.yaml", session_yaml(&plan.meta)),
        ("poses.csv", poses_csv_in(&plan.pose_rows, opts.pose_layout)),
        ("truth.yaml", truth_yaml(&plan.truth)),
    ];
    for (name, text) in files {
        fs::write(dir.join(name), text).map_err(io(&dir.join(name)))?;
    }
    if !plan.scan_rows.is_empty() {
        fs::write(
            dir.join("scan.csv"),
            scan_csv_in(&plan.scan_rows, opts.pose_layout),
        )
        .map_err(io(&dir.join("scan.csv")))?;
    }
    Ok(())
}

fn write_image(path: &Path, frame: &Frame, opts: &Options, rng: &mut Rng) -> Result<()> {
    let bits = opts.bits;
    let px = render::quantise(frame, opts.pixel_sigma, bits, rng);
    let (w, h) = (frame.width as u32, frame.height as u32);
    let file = fs::File::create(path).map_err(io(path))?;
    let img_err = |source| Error::Image {
        path: path.to_path_buf(),
        source,
    };
    if let ImageFormat::Jpeg { quality } = opts.image_format {
        let bytes: Vec<u8> = px.into_iter().map(|x| x.min(255) as u8).collect();
        let img: ImageBuffer<Luma<u8>, Vec<u8>> = ImageBuffer::from_raw(w, h, bytes)
            .ok_or_else(|| Error::Preset("image buffer size".into()))?;
        let enc = JpegEncoder::new_with_quality(BufWriter::new(file), quality);
        return img.write_with_encoder(enc).map_err(img_err);
    }
    let enc =
        PngEncoder::new_with_quality(BufWriter::new(file), CompressionType::Fast, FilterType::Sub);
    if bits == 16 {
        let img: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_raw(w, h, px)
            .ok_or_else(|| Error::Preset("image buffer size".into()))?;
        img.write_with_encoder(enc).map_err(img_err)
    } else {
        let bytes: Vec<u8> = px.into_iter().map(|x| x.min(255) as u8).collect();
        let img: ImageBuffer<Luma<u8>, Vec<u8>> = ImageBuffer::from_raw(w, h, bytes)
            .ok_or_else(|| Error::Preset("image buffer size".into()))?;
        img.write_with_encoder(enc).map_err(img_err)
    }
}

/// Simulates one session under `out_root/YYYY-MM-DD/<session_id>/` and returns its path. The
/// session is rendered into a hidden temporary directory beside it and renamed into place, so
/// it appears complete or not at all; an existing session of the same id is replaced.
pub fn write_session(cell: &Cell, opts: &Options, out_root: &Path) -> Result<PathBuf> {
    let plan = plan(cell, opts)?;
    let day = out_root.join(plan.meta.recorded_at.utc_date());
    fs::create_dir_all(&day).map_err(io(&day))?;
    let id = &plan.meta.session_id;
    let final_dir = day.join(id);
    let tmp = day.join(format!(".{id}.tmp-{}", std::process::id()));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
    }
    fs::create_dir(&tmp).map_err(io(&tmp))?;
    if let Err(e) = render_into(cell, opts, &plan, &tmp) {
        let _ = fs::remove_dir_all(&tmp);
        return Err(e);
    }
    if final_dir.exists() {
        let old = day.join(format!(".{id}.old-{}", std::process::id()));
        fs::rename(&final_dir, &old).map_err(io(&final_dir))?;
        fs::rename(&tmp, &final_dir).map_err(io(&final_dir))?;
        fs::remove_dir_all(&old).map_err(io(&old))?;
    } else {
        fs::rename(&tmp, &final_dir).map_err(io(&final_dir))?;
    }
    Ok(final_dir)
}
