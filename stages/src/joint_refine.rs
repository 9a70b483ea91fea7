//! Stage `joint_refine`: the one-stage calibration made exact.
//!
//! One least-squares problem over the camera (intrinsics and distortion), X = T_H←C,
//! Z = T_B←W and the laser plane, from every circle centre and every stripe point at once. With
//! a robot, no view has a pose of its own: `A_i = X⁻¹·T_i⁻¹·Z`, so the robot's poses tie the
//! views together (the model of the Cramér–Rao bound). A bench session (no robot) has a free
//! pose per view instead.
//!
//! Residuals, each whitened by its own noise:
//! - a circle: observed centroid − its predicted perspective bias − projected centre (2, px);
//! - a stripe point: its image distance to the image of the line where the laser plane cuts
//!   that view's board plane (1, px, measured across the line).
//!
//! The two noise levels are estimated from the residuals (variance components), the centroid
//! bias re-predicted, and the problem solved again until both settle; the covariance is
//! `(JᵀWJ)⁻¹` at the final weights.
//!
//! [`crate::handeye`] uses the same problem with the camera fixed and no stripes.

use nalgebra::{DMatrix, Point3, Vector2, Vector3};

use crate::camera::Camera;
use crate::centroid_bias;
use crate::extrinsics::ViewObs;
use crate::geometry::Iso3;
use crate::solve::lm::{self, Residuals};
use crate::solve::params::{
    CAMERA_LEN, DistortionModel, NormalParam, POSE_LEN, PoseParam, camera_fixed, camera_from,
    camera_params,
};
use crate::{Error, Result};

/// Parameters of `joint_refine`.
#[derive(Debug, Clone, PartialEq, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
#[schemars(rename = "JointRefineParams")]
pub struct Params {
    pub distortion: DistortionModel,
    /// Correct the perspective bias of circle centroids.
    pub centroid_bias: bool,
    /// Rounds of re-weighting and bias re-prediction.
    pub rounds: usize,
    /// Refuse a calibration whose estimated image noise (the circle or stripe residuals' σ)
    /// exceeds this, pixels: it has converged to a model that its own images contradict
    /// (mismatched images, a wrong board description), and must not be reported as good.
    pub max_noise_px: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            distortion: DistortionModel::K1K2P1P2,
            centroid_bias: true,
            rounds: 3,
            max_noise_px: 5.0,
        }
    }
}

/// What the problem is started from.
#[derive(Debug, Clone)]
pub struct Start {
    pub camera: Camera,
    /// X = T_H←C and Z = T_B←W (robot sessions).
    pub hand_eye: Option<Iso3>,
    pub robot_world: Option<Iso3>,
    /// A_i per view (bench sessions; also the start of the bias prediction).
    pub poses: Vec<Iso3>,
    /// Laser plane `n·p_c + d = 0` (normal, d_mm), when there are stripes.
    pub plane: Option<(Vector3<f64>, f64)>,
}

/// Observations.
#[derive(Debug, Clone, Copy)]
pub struct Observations<'a> {
    /// Raw circle centroids per view, with the circles' radii.
    pub views: &'a [ViewObs],
    /// Stripe centres per view, pixels (empty when the view has none).
    pub stripes: &'a [Vec<Vector2<f64>>],
    /// T_i = T_B←H per view; `None` for a bench session.
    pub robot: Option<&'a [Iso3]>,
}

/// The refined calibration and its covariance.
#[derive(Debug, Clone)]
pub struct Refined {
    pub camera: Camera,
    pub hand_eye: Option<Iso3>,
    pub robot_world: Option<Iso3>,
    /// A_i per view: predicted through the chain with a robot, free without.
    pub poses: Vec<Iso3>,
    pub plane: Option<(Vector3<f64>, f64)>,
    /// Standard deviations, same units as the estimates.
    pub camera_sd: [f64; CAMERA_LEN],
    /// X and Z: rotation (rad, about the axes of H resp. B) and translation (mm).
    pub hand_eye_sd: Option<[f64; 6]>,
    pub robot_world_sd: Option<[f64; 6]>,
    /// Plane normal tilt (rad, each of two tangent directions) and d (mm).
    pub plane_sd: Option<[f64; 3]>,
    /// Covariance of `[X rot, X t]`, `[Z rot, Z t]`, plane `[a, b, d]` (units as above).
    pub hand_eye_cov: Option<DMatrix<f64>>,
    pub plane_cov: Option<DMatrix<f64>>,
    /// Plane tangent basis the plane covariance refers to.
    pub plane_basis: Option<(Vector3<f64>, Vector3<f64>)>,
    /// Full covariance of the camera block (8 × 8).
    pub camera_cov: DMatrix<f64>,
    /// The whole covariance: camera at 0..8, X at `x_index..+6` (then Z), plane `[a, b, d]`
    /// at `plane_index..+3` (in `plane_basis`).
    pub full_cov: DMatrix<f64>,
    pub x_index: Option<usize>,
    pub plane_index: Option<usize>,
    /// Estimated noise of circle centres and stripe points, pixels.
    pub circle_sigma_px: f64,
    pub stripe_sigma_px: Option<f64>,
    /// Reprojection RMS per view and overall, pixels (bias-corrected centroids).
    pub view_rms_px: Vec<f64>,
    pub rms_px: f64,
}

/// Where each unknown sits in the parameter vector.
#[derive(Debug, Clone, Copy)]
struct Layout {
    n_views: usize,
    robot: bool,
    plane: bool,
}

impl Layout {
    fn x(&self) -> usize {
        CAMERA_LEN
    }
    fn z(&self) -> usize {
        CAMERA_LEN + POSE_LEN
    }
    fn pose(&self, v: usize) -> usize {
        CAMERA_LEN + POSE_LEN * v
    }
    fn plane(&self) -> usize {
        if self.robot {
            CAMERA_LEN + 2 * POSE_LEN
        } else {
            CAMERA_LEN + POSE_LEN * self.n_views
        }
    }
    fn len(&self) -> usize {
        self.plane() + if self.plane { 3 } else { 0 }
    }
}

struct Problem<'a> {
    layout: Layout,
    obs: Observations<'a>,
    /// Bias-corrected circle observations.
    circles: Vec<Vec<Vector2<f64>>>,
    xp: PoseParam,
    zp: PoseParam,
    posep: Vec<PoseParam>,
    np: NormalParam,
    /// Block → (view, index, is_stripe).
    blocks: Vec<(usize, usize, bool)>,
    block_params: Vec<Vec<usize>>,
    sigma_circle: f64,
    sigma_stripe: f64,
}

impl Problem<'_> {
    fn pose(&self, x: &[f64], v: usize) -> Iso3 {
        let l = &self.layout;
        if l.robot {
            let xx = self.xp.pose(&x[l.x()..l.x() + POSE_LEN]);
            let zz = self.zp.pose(&x[l.z()..l.z() + POSE_LEN]);
            let t = self.obs.robot.map(|r| r[v]).unwrap_or_else(Iso3::identity);
            xx.inverse() * t.inverse() * zz
        } else {
            let o = l.pose(v);
            self.posep[v].pose(&x[o..o + POSE_LEN])
        }
    }

    fn plane(&self, x: &[f64]) -> (Vector3<f64>, f64) {
        let o = self.layout.plane();
        (self.np.normal(Vector2::new(x[o], x[o + 1])), x[o + 2])
    }
}

/// Image distance of a stripe pixel from the image of the laser–board line (signed, px).
pub fn stripe_residual(
    camera: &Camera,
    pose_cam_world: &Iso3,
    normal: &Vector3<f64>,
    d_mm: f64,
    q: Vector2<f64>,
) -> Option<f64> {
    let ray = camera.ray(q).ok()?;
    let m = pose_cam_world.rotation * Vector3::z();
    let t = pose_cam_world.translation.vector;
    // Board plane m·p = m·t: the ray p = s·ray.
    let s = m.dot(&t) / m.dot(&ray);
    let p = ray * s;
    let l = normal.cross(&m);
    if l.norm() < 1e-9 {
        return None;
    }
    let g = m.cross(&l).normalize();
    let k = -(normal.dot(&p) + d_mm) / normal.dot(&g);
    let f = p + g * k;
    let qf = camera.project(&Point3::from(f))?;
    let qg = camera.project(&Point3::from(f + g * 1e-3))?;
    let dir = (qg - qf).normalize();
    Some((q - qf).dot(&dir))
}

impl Residuals for Problem<'_> {
    fn n_params(&self) -> usize {
        self.layout.len()
    }
    fn n_blocks(&self) -> usize {
        self.blocks.len()
    }
    fn block_params(&self, b: usize) -> &[usize] {
        &self.block_params[b]
    }
    fn block_len(&self, b: usize) -> usize {
        if self.blocks[b].2 { 1 } else { 2 }
    }
    fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
        let (v, k, stripe) = self.blocks[b];
        let cam = camera_from(&x[..CAMERA_LEN]);
        let pose = self.pose(x, v);
        if stripe {
            let (n, d) = self.plane(x);
            let q = self.obs.stripes[v][k];
            out[0] = stripe_residual(&cam, &pose, &n, d, q).unwrap_or(f64::NAN) / self.sigma_stripe;
        } else {
            let w = self.obs.views[v].world_mm[k];
            let q = cam
                .project(&(pose * Point3::new(w.x, w.y, 0.0)))
                .unwrap_or(Vector2::new(f64::NAN, f64::NAN));
            let m = self.circles[v][k];
            out[0] = (q.x - m.x) / self.sigma_circle;
            out[1] = (q.y - m.y) / self.sigma_circle;
        }
    }
    fn step(&self, j: usize, xj: f64) -> f64 {
        if (4..CAMERA_LEN).contains(&j) {
            1e-7
        } else {
            1e-6 * xj.abs().max(1.0)
        }
    }
}

fn degenerate(stage: &'static str, reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage,
        reason: reason.into(),
    }
}

/// The problem, its start vector and which parameters are held.
fn build<'a>(
    obs: Observations<'a>,
    start: &Start,
    params: &Params,
    fix_camera: bool,
    stage: &'static str,
) -> Result<(Problem<'a>, Vec<f64>, Vec<bool>)> {
    let n_views = obs.views.len();
    let robot = obs.robot.is_some();
    if robot && (start.hand_eye.is_none() || start.robot_world.is_none()) {
        return Err(degenerate(
            stage,
            "a robot session needs X and Z to start from",
        ));
    }
    let use_plane = start.plane.is_some() && obs.stripes.iter().any(|s| !s.is_empty());
    let layout = Layout {
        n_views,
        robot,
        plane: use_plane,
    };
    let (xp, xx) = PoseParam::new(&start.hand_eye.unwrap_or_else(Iso3::identity));
    let (zp, zx) = PoseParam::new(&start.robot_world.unwrap_or_else(Iso3::identity));
    let mut x0 = camera_params(&start.camera).to_vec();
    let mut posep = Vec::new();
    if robot {
        x0.extend_from_slice(&xx);
        x0.extend_from_slice(&zx);
    } else {
        for p in &start.poses {
            let (pp, px) = PoseParam::new(p);
            posep.push(pp);
            x0.extend_from_slice(&px);
        }
    }
    let (n0, d0) = start.plane.unwrap_or((Vector3::z(), -100.0));
    let np = NormalParam::new(n0);
    if use_plane {
        x0.extend_from_slice(&[0.0, 0.0, d0]);
    }
    let mut blocks = Vec::new();
    let mut block_params = Vec::new();
    let cam_idx: Vec<usize> = (0..CAMERA_LEN).collect();
    for v in 0..n_views {
        let mut pose_idx: Vec<usize> = if robot {
            (layout.x()..layout.x() + 2 * POSE_LEN).collect()
        } else {
            (layout.pose(v)..layout.pose(v) + POSE_LEN).collect()
        };
        let mut base = cam_idx.clone();
        base.append(&mut pose_idx);
        for k in 0..obs.views[v].world_mm.len() {
            blocks.push((v, k, false));
            block_params.push(base.clone());
        }
        if use_plane {
            let mut sp = base.clone();
            sp.extend(layout.plane()..layout.plane() + 3);
            for k in 0..obs.stripes.get(v).map_or(0, Vec::len) {
                blocks.push((v, k, true));
                block_params.push(sp.clone());
            }
        }
    }
    let mut fixed = vec![false; layout.len()];
    let cam_fixed = camera_fixed(params.distortion);
    for j in 0..CAMERA_LEN {
        fixed[j] = fix_camera || cam_fixed[j];
    }
    let problem = Problem {
        layout,
        obs,
        circles: obs.views.iter().map(|v| v.pixel.clone()).collect(),
        xp,
        zp,
        posep,
        np,
        blocks,
        block_params,
        sigma_circle: 0.1,
        sigma_stripe: 0.1,
    };
    Ok((problem, x0, fixed))
}

/// The Cramér–Rao bound of the joint model at `truth`: the covariance `(JᵀWJ)⁻¹` of the
/// estimates for circle centres with noise `sigma_circle_px` (each coordinate) and stripe
/// centres with noise `sigma_stripe_px` (across the stripe), observed where `obs` says.
pub fn bound(
    obs: Observations<'_>,
    truth: &Start,
    params: &Params,
    sigma_circle_px: f64,
    sigma_stripe_px: f64,
) -> Result<Bound> {
    let (mut problem, x0, fixed) = build(obs, truth, params, false, "bound")?;
    problem.sigma_circle = sigma_circle_px;
    problem.sigma_stripe = sigma_stripe_px;
    let s = lm::solve(
        &problem,
        &x0,
        &fixed,
        &lm::Options {
            max_iterations: 0,
            ..Default::default()
        },
    )
    .map_err(|e| degenerate("bound", format!("singular at the truth ({e:?})")))?;
    let n = problem.n_params();
    let cov = s
        .covariance_unit(n)
        .ok_or_else(|| degenerate("bound", "singular information matrix"))?;
    let l = problem.layout;
    Ok(Bound {
        x_index: l.robot.then(|| l.x()),
        plane_index: l.plane.then(|| l.plane()),
        full_cov: cov.clone(),
        camera_cov: cov.view((0, 0), (CAMERA_LEN, CAMERA_LEN)).into_owned(),
        hand_eye_cov: l
            .robot
            .then(|| cov.view((l.x(), l.x()), (12, 12)).into_owned()),
        plane_cov: l
            .plane
            .then(|| cov.view((l.plane(), l.plane()), (3, 3)).into_owned()),
        plane_basis: l.plane.then_some((problem.np.e1, problem.np.e2)),
    })
}

/// Covariances of the bound, laid out as in [`Refined`].
#[derive(Debug, Clone)]
pub struct Bound {
    /// The whole covariance; the camera at 0..8, X at `x_index..+6` (then Z), the plane
    /// `[a, b, d]` at `plane_index..+3`.
    pub full_cov: DMatrix<f64>,
    pub x_index: Option<usize>,
    pub plane_index: Option<usize>,
    pub camera_cov: DMatrix<f64>,
    /// `[X rot, X t, Z rot, Z t]`.
    pub hand_eye_cov: Option<DMatrix<f64>>,
    /// `[a, b, d]` in `plane_basis`.
    pub plane_cov: Option<DMatrix<f64>>,
    pub plane_basis: Option<(Vector3<f64>, Vector3<f64>)>,
}

/// Solves the joint problem. `fix_camera` keeps the camera at its start (the hand–eye
/// refinement); stripes are used when `start.plane` is given.
pub fn refine(
    obs: Observations<'_>,
    start: &Start,
    params: &Params,
    fix_camera: bool,
    stage: &'static str,
) -> Result<Refined> {
    let n_views = obs.views.len();
    let robot = obs.robot.is_some();
    let (mut problem, x0, fixed) = build(obs, start, params, fix_camera, stage)?;
    let use_plane = problem.layout.plane;
    let mut x = x0;
    for _round in 0..params.rounds.max(1) {
        if params.centroid_bias {
            let cam = camera_from(&x[..CAMERA_LEN]);
            for v in 0..n_views {
                let pose = problem.pose(&x, v);
                centroid_bias::correct_view(&cam, &pose, &obs.views[v], &mut problem.circles[v]);
            }
        }
        let s = lm::solve(&problem, &x, &fixed, &lm::Options::default()).map_err(|e| {
            degenerate(
                stage,
                format!("the problem is not determined by these views ({e:?})"),
            )
        })?;
        x = s.x.clone();
        // Variance components: each kind's noise from its own residuals.
        let (mut ssr_c, mut n_c, mut ssr_s, mut n_s) = (0.0, 0usize, 0.0, 0usize);
        let mut buf = [0.0; 2];
        for b in 0..problem.blocks.len() {
            let len = problem.block_len(b);
            problem.eval(b, &x, &mut buf[..len]);
            if problem.blocks[b].2 {
                ssr_s += buf[0] * buf[0] * problem.sigma_stripe.powi(2);
                n_s += 1;
            } else {
                ssr_c += (buf[0] * buf[0] + buf[1] * buf[1]) * problem.sigma_circle.powi(2);
                n_c += 2;
            }
        }
        let n_total = (n_c + n_s) as f64;
        let dof = (n_total - s.n_free as f64).max(1.0);
        let inflate = n_total / dof;
        if n_c > 0 {
            problem.sigma_circle = (ssr_c / n_c as f64 * inflate).sqrt().max(1e-6);
        }
        if n_s > 0 {
            problem.sigma_stripe = (ssr_s / n_s as f64 * inflate).sqrt().max(1e-6);
        }
    }
    // Information at the final weights.
    let s = lm::solve(
        &problem,
        &x,
        &fixed,
        &lm::Options {
            max_iterations: 1,
            ..Default::default()
        },
    )
    .map_err(|e| degenerate(stage, format!("singular at the solution ({e:?})")))?;
    x = s.x.clone();
    let n = problem.n_params();
    let cov = s
        .covariance_unit(n)
        .ok_or_else(|| degenerate(stage, "singular information matrix at the solution"))?;
    let sd = |j: usize| cov[(j, j)].max(0.0).sqrt();
    let camera = camera_from(&x[..CAMERA_LEN]);
    let mut camera_sd = [0.0; CAMERA_LEN];
    for (j, v) in camera_sd.iter_mut().enumerate() {
        *v = sd(j);
    }
    let poses: Vec<Iso3> = (0..n_views).map(|v| problem.pose(&x, v)).collect();
    let block6 = |o: usize| {
        let mut a = [0.0; 6];
        for (k, v) in a.iter_mut().enumerate() {
            *v = sd(o + k);
        }
        a
    };
    let (hand_eye, robot_world, hand_eye_sd, robot_world_sd, hand_eye_cov) = if robot {
        let l = &problem.layout;
        (
            Some(problem.xp.pose(&x[l.x()..l.x() + POSE_LEN])),
            Some(problem.zp.pose(&x[l.z()..l.z() + POSE_LEN])),
            Some(block6(l.x())),
            Some(block6(l.z())),
            Some(cov.view((l.x(), l.x()), (12, 12)).into_owned()),
        )
    } else {
        (None, None, None, None, None)
    };
    let (plane, plane_sd, plane_cov, plane_basis) = if use_plane {
        let o = problem.layout.plane();
        (
            Some(problem.plane(&x)),
            Some([sd(o), sd(o + 1), sd(o + 2)]),
            Some(cov.view((o, o), (3, 3)).into_owned()),
            Some((problem.np.e1, problem.np.e2)),
        )
    } else {
        (None, None, None, None)
    };
    let (view_rms_px, rms_px) =
        crate::extrinsics::reprojection_rms(&camera, &poses, obs.views, &problem.circles);
    Ok(Refined {
        camera,
        hand_eye,
        robot_world,
        poses,
        plane,
        camera_sd,
        hand_eye_sd,
        robot_world_sd,
        plane_sd,
        hand_eye_cov,
        plane_cov,
        plane_basis,
        camera_cov: cov.view((0, 0), (CAMERA_LEN, CAMERA_LEN)).into_owned(),
        x_index: robot.then(|| problem.layout.x()),
        plane_index: use_plane.then(|| problem.layout.plane()),
        full_cov: cov.clone(),
        circle_sigma_px: problem.sigma_circle,
        stripe_sigma_px: use_plane.then_some(problem.sigma_stripe),
        view_rms_px,
        rms_px,
    })
}

/// The quality gate: image noise far above what a camera gives means the model is wrong.
fn check_noise(r: &Refined, params: &Params) -> Result<()> {
    let limit = params.max_noise_px;
    let worst = [
        ("circle", Some(r.circle_sigma_px)),
        ("stripe", r.stripe_sigma_px),
    ]
    .into_iter()
    .filter_map(|(what, s)| s.map(|s| (what, s)))
    .find(|(_, s)| !(s.is_finite() && *s <= limit));
    match worst {
        Some((what, sigma)) => Err(Error::Degenerate {
            stage: "joint_refine",
            reason: format!(
                "the calibration converged to a model its images contradict: the {what} residuals' σ is {sigma:.2} px, beyond the limit of {limit} px (max_noise_px); are images swapped between poses, or is the board described wrongly?"
            ),
        }),
        None => Ok(()),
    }
}

/// Stage `joint_refine`.
pub struct JointRefine;

/// Input of `joint_refine`: the observations and the start (the separate stages' results).
pub struct Input<'a> {
    pub observations: Observations<'a>,
    pub start: &'a Start,
}

impl crate::stage::Stage for JointRefine {
    const KIND: &'static str = "joint_refine";
    type Params = Params;
    type Input<'a> = Input<'a>;
    type Output = Refined;
    fn run(params: &Params, i: Input<'_>) -> Result<Refined> {
        refine(i.observations, i.start, params, false, "joint_refine")
    }
}

pub const INFO: crate::stage::KindInfo = crate::stage::KindInfo {
    kind: "joint_refine",
    summary: "one least-squares problem over camera, X, Z and laser plane, with covariance; the session's calibration",
    inputs: &[
        crate::stage::port("views", "Views"),
        crate::stage::port("camera", "Camera"),
        crate::stage::port("poses", "Poses"),
        crate::stage::optional("stripes", "StripeCentres"),
        crate::stage::optional("plane", "LaserPlane"),
        crate::stage::optional("robot", "RobotPoses"),
        crate::stage::optional("hand_eye", "HandEye"),
    ],
    outputs: &[crate::stage::port("calibration", "Calibration")],
    check: crate::stage::check::<Params>,
    schema: crate::stage::schema::<Params>,
    run: node,
};

fn node(
    ctx: &crate::flow::Ctx<'_>,
    params: &serde_json::Value,
    inputs: &crate::flow::Inputs<'_>,
) -> Result<Vec<crate::flow::Value>> {
    use crate::flow::Value;
    let params: Params = crate::stage::params(params)?;
    let separate = Separate {
        views: inputs.get("views", Value::as_views)?,
        camera: inputs.get("camera", Value::as_camera)?,
        poses: inputs.get("poses", Value::as_poses)?,
        stripes: inputs.opt("stripes", Value::as_stripe_centres),
        plane: inputs.opt("plane", Value::as_laser_plane),
        robot: inputs.opt("robot", Value::as_robot_poses),
        hand_eye: inputs.opt("hand_eye", Value::as_hand_eye),
    };
    Ok(vec![Value::Calibration(std::sync::Arc::new(calibration(
        &ctx.session.meta.session_id,
        &separate,
        &params,
    )?))])
}

/// The separate stages' results a session's calibration starts from.
pub struct Separate<'a> {
    pub views: &'a crate::flow::Views,
    pub camera: &'a crate::intrinsics::Estimate,
    /// Each view's own A_i.
    pub poses: &'a crate::flow::Poses,
    pub stripes: Option<&'a crate::flow::StripeCentres>,
    pub plane: Option<&'a crate::laser_plane::Fit>,
    /// Used with `hand_eye` only: X and Z need a start.
    pub robot: Option<&'a crate::flow::RobotPoses>,
    pub hand_eye: Option<&'a crate::handeye::Output>,
}

/// The session's calibration: the joint refinement from the separate results — unless the
/// robot is too inaccurate for the one-stage model, when the camera and the plane come from
/// the images alone and X, Z from the pose-space fit of `handeye`.
pub fn calibration(
    session_id: &str,
    s: &Separate<'_>,
    params: &Params,
) -> Result<crate::calibrate::Calibration> {
    let views = &s.views.views;
    let mut warnings = s.views.warnings.clone();
    if let Some(st) = s.stripes {
        crate::flow::add_warnings(&mut warnings, st.warnings.iter().cloned());
    }
    // The plane's kept stripe centres are what the joint model sees.
    let stripes: Vec<Vec<Vector2<f64>>> = match s.plane {
        Some(f) => f.kept.clone(),
        None => vec![Vec::new(); views.len()],
    };
    let (robot, hand_eye) = match (s.robot, s.hand_eye) {
        (Some(r), Some(h)) => (Some(r.for_views(views, "joint_refine")?), Some(h)),
        _ => (None, None),
    };
    let start = Start {
        camera: s.camera.camera,
        hand_eye: hand_eye.and_then(|h| h.refined.hand_eye),
        robot_world: hand_eye.and_then(|h| h.refined.robot_world),
        poses: s.poses.0.clone(),
        plane: s.plane.map(|f| (f.normal, f.d_mm)),
    };
    let robot_inaccurate = hand_eye.is_some_and(|h| h.robot_inaccurate);
    let refined = match hand_eye {
        Some(h) if h.robot_inaccurate => {
            warnings.push(format!(
                "handeye: the robot's poses disagree with the images ({:.3} px RMS through the robot against {:.3} px for the camera alone); the camera and laser plane come from the images alone, X and Z are fitted in pose space, and the one-stage joint refinement is not used",
                h.chain_rms_px, s.camera.rms_px
            ));
            // The joint model without the robot (a free pose per view), then X and Z from
            // the pose-space fit.
            let mut r = refine(
                Observations {
                    views,
                    stripes: &stripes,
                    robot: None,
                },
                &start,
                params,
                false,
                "joint_refine",
            )?;
            r.hand_eye = h.refined.hand_eye;
            r.robot_world = h.refined.robot_world;
            r.hand_eye_sd = h.refined.hand_eye_sd;
            r.robot_world_sd = h.refined.robot_world_sd;
            r.hand_eye_cov = h.refined.hand_eye_cov.clone();
            r.x_index = None;
            r
        }
        _ => refine(
            Observations {
                views,
                stripes: &stripes,
                robot: robot.as_deref(),
            },
            &start,
            params,
            false,
            "joint_refine",
        )?,
    };
    check_noise(&refined, params)?;
    let mut poses = s.views.poses.clone();
    for (k, p) in poses
        .iter_mut()
        .filter(|p| p.rejected.is_none())
        .enumerate()
    {
        p.own_pose_cam_world = s.poses.0.get(k).copied();
        p.pose_cam_world = refined.poses.get(k).copied();
        p.reprojection_rms_px = refined.view_rms_px.get(k).copied();
        match s.stripes.and_then(|st| st.by_index.get(&p.pose)) {
            Some(Ok(c)) => p.stripe_points = c.len(),
            Some(Err(e)) => p.stripe_problem = Some(e.clone()),
            None => {}
        }
    }
    Ok(crate::calibrate::Calibration {
        session_id: session_id.to_string(),
        camera_alone: s.camera.clone(),
        linear: hand_eye.map(|h| h.linear),
        hand_eye_stage: hand_eye.map(|h| h.refined.clone()),
        robot_inaccurate,
        plane_alone: s.plane.cloned(),
        refined,
        scan: None,
        poses,
        warnings,
        views: views.clone(),
        stripes,
        robot,
    })
}
