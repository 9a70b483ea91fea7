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
//! The two noise levels are estimated from the residuals (variance components; first from
//! the stage-wise start's), the centroid bias re-predicted, and the problem solved again until
//! both settle; the covariance is `(JᵀWJ)⁻¹` at the final weights.
//!
//! The Jacobian is exact: each block's residual is evaluated once with its derivatives by the
//! camera, a perturbation of the view's pose and the plane, and the chain rule takes the pose's
//! part to X, Z and θ0 (or the view's own pose) through each view's derivative of `A_v`,
//! computed once per linearisation. The projections' derivatives are in closed form
//! ([`camera::project_with_jacobian`], and [`camera::undistortion_jacobian`] for a stripe
//! pixel's ray); the stripe's board–laser geometry runs on dual numbers
//! ([`crate::solve::dual`]) through the same code that evaluates the residual
//! (`stripe_residual_with`). Unit tests hold the closed forms to the dual numbers through
//! [`camera::project`].
//!
//! With `kinematics: theta0` and the encoder readings of a joint-column session, the robot's
//! poses are no longer taken as given: `T_i = FK(encoder_i; θ0 + c)` with six unknown
//! corrections `c_j` (degrees, true θ0 minus the written one), each with a weak prior at zero.
//! Before solving, the Jacobian says which of them the views can tell apart from the camera,
//! X, Z and the plane ([`Identifiability`]): θ0_1 moves the whole robot about the base z axis,
//! as a rotation of Z does, and θ0_6 turns the flange about its own z axis, as a rotation of X
//! does, so those two are never identifiable; a pose set with too little motion loses others.
//! What is not identifiable is held at the written table and reported as such, never fitted.
//!
//! [`crate::handeye`] uses the same problem with the camera fixed and no stripes.

use std::cell::RefCell;

use nalgebra::{DMatrix, Point3, Vector2, Vector3};

use crate::camera::{self, Camera};
use crate::centroid_bias;
use crate::extrinsics::ViewObs;
use crate::geometry::Iso3;
use crate::kinematics::DhChain;
use crate::solve::dual::{Dual, Real, v3};
use crate::solve::lm::{self, Residuals};
use crate::solve::params::{
    CAMERA_LEN, DistortionModel, NormalParam, POSE_LEN, PoseParam, camera_fixed, camera_from,
    camera_params,
};
use crate::solve::{Memo2, same_bits};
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
    /// Kinematic parameters estimated with the rest (joint-column sessions only).
    pub kinematics: KinematicsModel,
    /// Standard deviation of the weak prior that holds each θ0 correction near the written
    /// table, degrees: far wider than what 20 poses determine (about 0.001°), so it only
    /// steadies the solve and does not decide the estimate.
    pub theta0_prior_sd_deg: f64,
    /// A θ0 correction is identifiable when at least this fraction of its effect on the
    /// observations is its own: the distance of its (scaled) Jacobian column from the span of
    /// every other estimated parameter's. Below it the correction is held, not fitted.
    pub min_independence: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            distortion: DistortionModel::K1K2P1P2,
            centroid_bias: true,
            rounds: 3,
            max_noise_px: 5.0,
            kinematics: KinematicsModel::Off,
            theta0_prior_sd_deg: 0.1,
            min_independence: 1e-3,
        }
    }
}

/// Which kinematic parameters `joint_refine` estimates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum KinematicsModel {
    /// The robot's poses through the written DH table, as given.
    #[default]
    Off,
    /// The six encoder offsets θ0 (those the views can identify).
    Theta0,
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
    /// The written DH table and each view's encoder readings (degrees), for a kinematic
    /// correction; `None` when the session has flange poses or no robot.
    pub joints: Option<(&'a DhChain, &'a [[f64; 6]])>,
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
    /// The θ0 corrections, when `kinematics` was on and the session had joint readings.
    pub kinematics: Option<KinematicFit>,
}

/// The estimated encoder offsets and what could not be estimated.
#[derive(Debug, Clone)]
pub struct KinematicFit {
    /// The table as written in session.yaml.
    pub written: DhChain,
    /// True θ0 minus the written θ0 per joint, degrees; `None` where not identifiable.
    pub theta0_correction_deg: [Option<f64>; 6],
    pub theta0_correction_sd_deg: [Option<f64>; 6],
    /// Covariance of the six corrections, degrees² (zero rows and columns where held).
    pub cov_deg2: DMatrix<f64>,
    /// Where the six corrections sit in [`Refined::full_cov`] (`None` when they come from the
    /// pose-space fit, whose covariance is `cov_deg2` alone).
    pub index: Option<usize>,
    /// Covariance of X `[rot, t]` (rows; rad, mm) with the six corrections (columns; degrees),
    /// when both come from the pose-space fit (`index` is `None`).
    pub hand_eye_cross_deg: Option<DMatrix<f64>>,
    pub identifiability: Identifiability,
    /// The encoders' noise estimated from the per-view joint corrections, degrees (`None`
    /// when the readings were taken as exact).
    pub encoder_sigma_deg: Option<f64>,
}

impl KinematicFit {
    /// The corrections the model uses: the estimate, 0 where held at the written table.
    pub fn theta0_model_deg(&self) -> [f64; 6] {
        self.theta0_correction_deg.map(|c| c.unwrap_or(0.0))
    }
}

/// What the views can determine, from the Jacobian of every observation at the start, each
/// column scaled to unit length (so that units do not matter).
#[derive(Debug, Clone, PartialEq)]
pub struct Identifiability {
    /// Numerical rank of the scaled Jacobian with all six θ0 free, and its number of columns.
    pub rank_all_free: usize,
    pub params_all_free: usize,
    /// Condition number (largest over smallest singular value) of the scaled Jacobian of
    /// what is estimated, after the unidentifiable corrections are held.
    pub condition: f64,
    /// The threshold used (`min_independence`).
    pub min_independence: f64,
    pub joints: Vec<JointIdentifiability>,
}

/// One joint's θ0 correction.
#[derive(Debug, Clone, PartialEq)]
pub struct JointIdentifiability {
    /// 1 … 6.
    pub joint: usize,
    pub identifiable: bool,
    /// The fraction of its effect on the observations that no combination of the other
    /// estimated parameters reproduces: 1 independent, 0 indistinguishable.
    pub independence: f64,
    /// The estimated parameter whose effect is most alike (|cosine| of the scaled Jacobian
    /// columns), and that cosine with its sign; after the fit, for an estimated correction,
    /// its correlation coefficient in the covariance instead.
    pub most_like: Option<(String, f64)>,
    /// Why it is held, for one that is not identifiable.
    pub reason: Option<String>,
}

/// Where each unknown sits in the parameter vector.
#[derive(Debug, Clone, Copy)]
struct Layout {
    n_views: usize,
    robot: bool,
    plane: bool,
    /// Six θ0 corrections after everything else.
    kin: bool,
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
    fn kin(&self) -> usize {
        self.plane() + if self.plane { 3 } else { 0 }
    }
    fn len(&self) -> usize {
        self.kin() + if self.kin { 6 } else { 0 }
    }

    /// A readable name of parameter `j`.
    fn name(&self, j: usize) -> String {
        const CAM: [&str; CAMERA_LEN] = ["fu", "fv", "u0", "v0", "k1", "k2", "p1", "p2"];
        const POSE: [&str; POSE_LEN] = [
            "rotation about x",
            "rotation about y",
            "rotation about z",
            "x translation",
            "y translation",
            "z translation",
        ];
        if j < CAMERA_LEN {
            return CAM[j].to_string();
        }
        if self.kin && j >= self.kin() {
            return format!("θ0_{}", j - self.kin() + 1);
        }
        if self.plane && j >= self.plane() {
            return ["plane tilt a", "plane tilt b", "plane d"][j - self.plane()].to_string();
        }
        let k = j - CAMERA_LEN;
        if self.robot {
            let which = if k < POSE_LEN { "X" } else { "Z" };
            format!("{which} {}", POSE[k % POSE_LEN])
        } else {
            format!("view {} pose {}", k / POSE_LEN, POSE[k % POSE_LEN])
        }
    }
}

/// What a residual block observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Circle,
    Stripe,
    /// The weak prior of θ0 correction `j` (0-based).
    Prior(usize),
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
    /// Block → (view, index, kind).
    blocks: Vec<(usize, usize, Kind)>,
    block_params: Vec<Vec<usize>>,
    sigma_circle: f64,
    sigma_stripe: f64,
    theta0_prior_sd_deg: f64,
    /// Per view: the parameters its pose A_v depends on (X and Z, and θ0; or its own pose).
    pose_deps: Vec<Vec<usize>>,
    /// Per view: A_v by the values of those parameters (at most X, Z and six θ0), composed
    /// once per point for all of the view's blocks.
    pose_memo: Vec<Memo2<[f64; 3 * POSE_LEN], Iso3>>,
    /// Per view and stripe centre: its undistorted point by camera parameters. A new camera
    /// (a solver's trial step) starts Newton from the base: one or two iterations instead of
    /// five.
    ray_memo: Vec<Vec<Memo2<[f64; CAMERA_LEN], Vector2<f64>>>>,
    /// Per view: A_v and its derivative by the parameters it depends on, at the point of the
    /// last linearisation ([`PoseJacobian`]).
    pose_jac: Vec<RefCell<Option<PoseJacobian>>>,
    /// Per view: its [`StripeLine`] on dual numbers at the last linearisation, by the values
    /// of the pose's parameters and the plane's.
    stripe_line: Vec<RefCell<Option<StripeLineAt<D>>>>,
    /// The same on plain values, for the residuals alone: a solver's cost at a trial step,
    /// the weights' estimate.
    stripe_line_value: Vec<RefCell<Option<StripeLineAt<f64>>>>,
    /// Per view: its stripe points' residuals on dual numbers, before whitening, at the last
    /// linearisation ([`StripeDualsAt`]).
    stripe_duals: Vec<RefCell<StripeDualsAt>>,
}

/// A view's stripe points' residuals on dual numbers (value and derivatives by the seeds,
/// before whitening), and the parameter values they were computed at: the camera's, the
/// pose's and the plane's, all they depend on. A round of the re-weighting starts where the
/// last one ended, and the information is taken there: only the weights (and the circles'
/// bias) have moved, so each stripe point's dual number is the one kept, whitened and chained
/// anew, where it cost a few thousand instructions to compute.
#[derive(Debug, Clone, Default)]
struct StripeDualsAt {
    /// The camera's parameters, the pose's ([`Problem::pose_key`]) and the plane's.
    key: Option<[f64; CAMERA_LEN + 3 * POSE_LEN + 3]>,
    /// Per stripe point: `None` not yet computed at `key`, `Some(None)` no residual there.
    values: Vec<Option<Option<D>>>,
}

/// A view's [`StripeLine`] (on dual numbers, or plain values), and the parameter values it
/// was computed at.
#[derive(Debug, Clone)]
struct StripeLineAt<T> {
    key: [f64; 3 * POSE_LEN + 3],
    line: Option<StripeLine<T>>,
}

/// Seeds of the dual numbers of a block's exact Jacobian: the camera, a perturbation
/// `δ = (ω, τ)` of the view's pose (`A' = (exp[ω]×·R, exp[ω]×·t + τ)`, in the camera frame)
/// and the laser plane's tangent coordinates and d.
const SEED_CAM: usize = 0;
const SEED_OMEGA: usize = CAMERA_LEN;
const SEED_TAU: usize = CAMERA_LEN + 3;
const SEED_PLANE: usize = CAMERA_LEN + 6;
const SEEDS: usize = CAMERA_LEN + 9;
type D = Dual<SEEDS>;

/// A view's pose and `∂δ/∂x_j` (6 rows: ω, τ) for each parameter `j` it depends on (X, Z and
/// θ0, or its own pose), by central differences of the pose composition: the chain rule takes
/// a block's derivatives by δ to those parameters, so no block is evaluated more than once.
#[derive(Debug, Clone)]
struct PoseJacobian {
    key: [f64; 3 * POSE_LEN],
    pose: Iso3,
    d_delta: [[f64; 3 * POSE_LEN]; 6],
}

impl Problem<'_> {
    /// Variance components: each kind's noise from its own residuals at `x`, the sum of
    /// squares shared out over the degrees of freedom (`n_free` parameters estimated). Returns
    /// the largest relative change of the two.
    fn variance_components(&mut self, x: &[f64], n_free: usize) -> f64 {
        let before = (self.sigma_circle, self.sigma_stripe);
        let (mut ssr_c, mut n_c, mut ssr_s, mut n_s) = (0.0, 0usize, 0.0, 0usize);
        let mut buf = [0.0; 2];
        for b in 0..self.blocks.len() {
            let len = self.block_len(b);
            self.eval(b, x, &mut buf[..len]);
            match self.blocks[b].2 {
                Kind::Stripe => {
                    ssr_s += buf[0] * buf[0] * self.sigma_stripe.powi(2);
                    n_s += 1;
                }
                Kind::Circle => {
                    ssr_c += (buf[0] * buf[0] + buf[1] * buf[1]) * self.sigma_circle.powi(2);
                    n_c += 2;
                }
                Kind::Prior(_) => {}
            }
        }
        let n_total = (n_c + n_s) as f64;
        let dof = (n_total - n_free as f64).max(1.0);
        let inflate = n_total / dof;
        if n_c > 0 {
            self.sigma_circle = (ssr_c / n_c as f64 * inflate).sqrt().max(1e-6);
        }
        if n_s > 0 {
            self.sigma_stripe = (ssr_s / n_s as f64 * inflate).sqrt().max(1e-6);
        }
        ((self.sigma_circle / before.0 - 1.0).abs()).max((self.sigma_stripe / before.1 - 1.0).abs())
    }

    /// The values at `x` of the parameters view `v`'s pose depends on (zeros after them).
    fn pose_key(&self, x: &[f64], v: usize) -> [f64; 3 * POSE_LEN] {
        let mut key = [0.0; 3 * POSE_LEN];
        for (k, &j) in key.iter_mut().zip(&self.pose_deps[v]) {
            *k = x[j];
        }
        key
    }

    fn pose(&self, x: &[f64], v: usize) -> Iso3 {
        self.pose_at(&self.pose_key(x, v), x, v)
    }

    /// [`Problem::pose`] where the pose's key is already known.
    fn pose_at(&self, key: &[f64; 3 * POSE_LEN], x: &[f64], v: usize) -> Iso3 {
        self.pose_memo[v].get(*key, |_| self.compose_pose(x, v))
    }

    fn compose_pose(&self, x: &[f64], v: usize) -> Iso3 {
        let l = &self.layout;
        if l.robot {
            let xx = self.xp.pose(&x[l.x()..l.x() + POSE_LEN]);
            let zz = self.zp.pose(&x[l.z()..l.z() + POSE_LEN]);
            let t = match self.obs.joints {
                Some((chain, q)) if l.kin => {
                    let k = l.kin();
                    let c = [x[k], x[k + 1], x[k + 2], x[k + 3], x[k + 4], x[k + 5]];
                    chain.with_theta0_offsets(&c).pose_base_flange(&q[v])
                }
                _ => self.obs.robot.map(|r| r[v]).unwrap_or_else(Iso3::identity),
            };
            xx.inverse() * t.inverse() * zz
        } else {
            let o = l.pose(v);
            self.posep[v].pose(&x[o..o + POSE_LEN])
        }
    }

    /// The view's [`PoseJacobian`] at `x`, computed once per linearisation; `key` is the
    /// pose's ([`Problem::pose_key`]), which a block computes once for all it asks.
    fn with_pose_jacobian<R>(
        &self,
        key: &[f64; 3 * POSE_LEN],
        x: &[f64],
        v: usize,
        f: impl FnOnce(&PoseJacobian) -> R,
    ) -> R {
        let deps = &self.pose_deps[v];
        let mut cell = self.pose_jac[v].borrow_mut();
        if let Some(c) = cell.as_ref().filter(|c| same_bits(&c.key, key)) {
            return f(c);
        }
        let pose = self.pose_at(key, x, v);
        let rot_inv = pose.rotation.inverse();
        let delta = |a: &Iso3| {
            let rot = a.rotation * rot_inv;
            let tau = a.translation.vector - rot * pose.translation.vector;
            let w = rot.scaled_axis();
            [w.x, w.y, w.z, tau.x, tau.y, tau.z]
        };
        let mut d_delta = [[0.0; 3 * POSE_LEN]; 6];
        let mut xw = x.to_vec();
        for (i, &j) in deps.iter().enumerate() {
            let h = self.step(j, x[j]);
            xw[j] = x[j] + h;
            let plus = delta(&self.compose_pose(&xw, v));
            xw[j] = x[j] - h;
            let minus = delta(&self.compose_pose(&xw, v));
            xw[j] = x[j];
            for (row, (p, m)) in d_delta.iter_mut().zip(plus.iter().zip(&minus)) {
                row[i] = (p - m) / (2.0 * h);
            }
        }
        f(cell.insert(PoseJacobian {
            key: *key,
            pose,
            d_delta,
        }))
    }

    /// `with` applied to view `v`'s [`StripeLine`] on dual numbers at `x`, which `make` gives
    /// once for all of the view's stripe points while the pose's and the plane's parameters
    /// stay as they are; `None` where there is no line. The line is lent where it is kept, not
    /// copied out: on 17 dual slots it is 1.7 kB, and a linearisation reads it once for each
    /// of a session's thousands of stripe points.
    fn with_stripe_line<R>(
        &self,
        pose_key: &[f64; 3 * POSE_LEN],
        x: &[f64],
        v: usize,
        make: impl FnOnce() -> Option<StripeLine<D>>,
        with: impl FnOnce(&StripeLine<D>) -> Option<R>,
    ) -> Option<R> {
        self.line_in(&self.stripe_line[v], pose_key, x, make, with)
    }

    /// `with` applied to the line `cell` keeps for a view, made anew by `make` when the pose's
    /// parameters (`pose_key`, [`Problem::pose_key`]) or the plane's have moved.
    fn line_in<T, R>(
        &self,
        cell: &RefCell<Option<StripeLineAt<T>>>,
        pose_key: &[f64; 3 * POSE_LEN],
        x: &[f64],
        make: impl FnOnce() -> Option<StripeLine<T>>,
        with: impl FnOnce(&StripeLine<T>) -> Option<R>,
    ) -> Option<R> {
        let mut key = [0.0; 3 * POSE_LEN + 3];
        key[..3 * POSE_LEN].copy_from_slice(pose_key);
        let o = self.layout.plane();
        key[3 * POSE_LEN..].copy_from_slice(&x[o..o + 3]);
        let mut cell = cell.borrow_mut();
        if let Some(c) = cell.as_ref().filter(|c| same_bits(&c.key, &key)) {
            return c.line.as_ref().and_then(with);
        }
        let line = make();
        cell.insert(StripeLineAt { key, line })
            .line
            .as_ref()
            .and_then(with)
    }

    /// Stripe point `k` of view `v` on dual numbers at `x` ([`StripeDualsAt`]): the one kept
    /// where the camera, the pose's parameters (`pose_key`) and the plane are as they were,
    /// else `make`'s.
    fn stripe_dual(
        &self,
        pose_key: &[f64; 3 * POSE_LEN],
        x: &[f64],
        v: usize,
        k: usize,
        make: impl FnOnce() -> Option<D>,
    ) -> Option<D> {
        let o = self.layout.plane();
        let mut key = [0.0; CAMERA_LEN + 3 * POSE_LEN + 3];
        let (camera, rest) = key.split_at_mut(CAMERA_LEN);
        let (pose, plane) = rest.split_at_mut(3 * POSE_LEN);
        camera.copy_from_slice(&x[..CAMERA_LEN]);
        pose.copy_from_slice(pose_key);
        plane.copy_from_slice(&x[o..o + 3]);
        let mut cell = self.stripe_duals[v].borrow_mut();
        let at = &mut *cell;
        if !at.key.is_some_and(|k| same_bits(&k, &key)) {
            at.key = Some(key);
            at.values.clear();
            at.values.resize(self.obs.stripes[v].len(), None);
        }
        let slot = at.values.get_mut(k)?;
        if let Some(value) = *slot {
            return value;
        }
        // `make` reads the other caches, never this one.
        let value = make();
        *slot = Some(value);
        value
    }

    /// Weak priors at the written table on the θ0 corrections that are estimated (not
    /// `fixed`).
    fn push_priors(&mut self, fixed: &[bool]) {
        if !self.layout.kin {
            return;
        }
        let k0 = self.layout.kin();
        for j in 0..6 {
            if !fixed[k0 + j] {
                self.blocks.push((0, 0, Kind::Prior(j)));
                self.block_params.push(vec![k0 + j]);
            }
        }
    }

    /// Stripe centre `k` of view `v` undistorted (normalised coordinates) by the camera at `x`,
    /// kept per camera ([`Problem::ray_memo`]); NaN where undistortion fails (the model folds
    /// over there), `None` for a centre without a memo.
    fn stripe_point(&self, cam: &Camera, x: &[f64], v: usize, k: usize) -> Option<Vector2<f64>> {
        let memo = self.ray_memo[v].get(k)?;
        let q = self.obs.stripes[v][k];
        let mut key = [0.0; CAMERA_LEN];
        key.copy_from_slice(&x[..CAMERA_LEN]);
        Some(memo.get(key, |base| {
            let d = cam.pixel_to_distorted(q);
            cam.distortion
                .undistort_from(d, base.filter(|b| b.x.is_finite()).unwrap_or(d))
                .unwrap_or(Vector2::new(f64::NAN, f64::NAN))
        }))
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
    stripe_residual_of_ray(camera, pose_cam_world, normal, d_mm, q, camera.ray(q).ok()?)
}

/// [`stripe_residual`] with the pixel's viewing ray already known.
fn stripe_residual_of_ray(
    camera: &Camera,
    pose_cam_world: &Iso3,
    normal: &Vector3<f64>,
    d_mm: f64,
    q: Vector2<f64>,
    ray: Vector3<f64>,
) -> Option<f64> {
    let line = StripeLine::of_view(pose_cam_world, normal, d_mm)?;
    stripe_residual_on(&camera_params(camera), &line, q, v3::c(&ray))
}

/// What every stripe point of a view shares in [`stripe_residual`]: the board plane
/// `m·p = m·t`, the laser plane, and the board's direction `g` across their line of
/// intersection. The Jacobian computes it once per view and linearisation on dual numbers, a
/// third of a stripe point's arithmetic.
#[derive(Debug, Clone, Copy)]
struct StripeLine<T> {
    m: [T; 3],
    m_dot_t: T,
    normal: [T; 3],
    d_mm: T,
    g: [T; 3],
    normal_dot_g: T,
}

impl StripeLine<f64> {
    /// The line of the board at `pose_cam_world` (its normal `m_c` and origin `t_mm` in the
    /// camera frame) and the laser plane `n·p + d = 0`.
    fn of_view(pose_cam_world: &Iso3, normal: &Vector3<f64>, d_mm: f64) -> Option<Self> {
        let m = pose_cam_world.rotation * Vector3::z();
        let t = pose_cam_world.translation.vector;
        Self::new(v3::c(&m), v3::c(&t), v3::c(normal), d_mm)
    }
}

impl<T: Real> StripeLine<T> {
    /// `None` when the laser plane is parallel to the board (no line).
    fn new(m: [T; 3], t: [T; 3], normal: [T; 3], d_mm: T) -> Option<Self> {
        let m_dot_t = v3::dot(m, t);
        let l = v3::cross(normal, m);
        if v3::norm(l).value() < 1e-9 {
            return None;
        }
        let g = v3::normalize(v3::cross(m, l));
        Some(Self {
            m,
            m_dot_t,
            normal,
            d_mm,
            g,
            normal_dot_g: v3::dot(normal, g),
        })
    }
}

/// The stripe residual over any [`Real`] (f64, or dual numbers for the Jacobian) on a view's
/// [`StripeLine`]: camera parameters as [`camera_params`], the pixel `q` and its viewing ray.
fn stripe_residual_on<T: Real>(
    cam: &[T; CAMERA_LEN],
    line: &StripeLine<T>,
    q: Vector2<f64>,
    ray: [T; 3],
) -> Option<T> {
    stripe_residual_with(line, q, ray, |p| camera::project(cam, p))
}

/// [`stripe_residual_on`] on dual numbers whose camera slots are the camera's parameters `c`
/// (seeded at [`SEED_CAM`]): the two projections' derivatives in closed form
/// ([`camera::project_with_jacobian`]) chained to the point's, where [`camera::project`] on
/// dual numbers carries every slot through the distortion. The same derivatives in another
/// order (unit-tested against the dual numbers).
fn stripe_residual_dual(
    c: &[f64; CAMERA_LEN],
    line: &StripeLine<D>,
    q: Vector2<f64>,
    ray: [D; 3],
) -> Option<D> {
    stripe_residual_with(line, q, ray, |p| {
        let (v, dc, dp) = camera::project_with_jacobian(c, &Vector3::new(p[0].v, p[1].v, p[2].v))?;
        Some(std::array::from_fn(|i| D {
            v: v[i],
            d: std::array::from_fn(|s| {
                camera_slot(&dc[i], s)
                    + dp[i][0] * p[0].d[s]
                    + dp[i][1] * p[1].d[s]
                    + dp[i][2] * p[2].d[s]
            }),
        }))
    })
}

/// A derivative by the camera's parameters (`by_camera`, in [`camera_params`] order) at dual slot
/// `s`: 0 outside the camera's slots.
fn camera_slot(by_camera: &[f64; CAMERA_LEN], s: usize) -> f64 {
    if (SEED_CAM..SEED_CAM + CAMERA_LEN).contains(&s) {
        by_camera[s - SEED_CAM]
    } else {
        0.0
    }
}

/// The stripe residual's geometry, with the camera's projection `project` (`None` behind it).
fn stripe_residual_with<T: Real>(
    line: &StripeLine<T>,
    q: Vector2<f64>,
    ray: [T; 3],
    project: impl Fn([T; 3]) -> Option<[T; 2]>,
) -> Option<T> {
    let StripeLine {
        m,
        m_dot_t,
        normal,
        d_mm,
        g,
        normal_dot_g,
    } = *line;
    // Board plane m·p = m·t: the ray p = s·ray.
    let s = m_dot_t / v3::dot(m, ray);
    let p = v3::scale(ray, s);
    // The foot of p on the laser–board line, along the board's direction g across the line.
    let k = -(v3::dot(normal, p) + d_mm) / normal_dot_g;
    let f = v3::add(p, v3::scale(g, k));
    let qf = project(f)?;
    let qg = project(v3::add(f, v3::scale(g, T::c(1e-3))))?;
    let dir = [qg[0] - qf[0], qg[1] - qf[1]];
    let len = (dir[0] * dir[0] + dir[1] * dir[1]).sqrt();
    Some(((T::c(q.x) - qf[0]) * dir[0] + (T::c(q.y) - qf[1]) * dir[1]) / len)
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
        if self.blocks[b].2 == Kind::Circle {
            2
        } else {
            1
        }
    }
    fn eval(&self, b: usize, x: &[f64], out: &mut [f64]) {
        let (v, k, kind) = self.blocks[b];
        if let Kind::Prior(j) = kind {
            out[0] = x[self.layout.kin() + j] / self.theta0_prior_sd_deg;
            return;
        }
        let cam = camera_from(&x[..CAMERA_LEN]);
        if kind == Kind::Stripe {
            let q = self.obs.stripes[v][k];
            let Some(nrm) = self.stripe_point(&cam, x, v, k) else {
                out[0] = f64::NAN;
                return;
            };
            let ray = Vector3::new(nrm.x, nrm.y, 1.0);
            // `stripe_residual_of_ray`, its line kept for the view.
            let pose_key = self.pose_key(x, v);
            let make = || {
                let (n, d) = self.plane(x);
                StripeLine::of_view(&self.pose_at(&pose_key, x, v), &n, d)
            };
            let params = camera_params(&cam);
            let r = self.line_in(&self.stripe_line_value[v], &pose_key, x, make, |line| {
                stripe_residual_on(&params, line, q, v3::c(&ray))
            });
            out[0] = r.unwrap_or(f64::NAN) / self.sigma_stripe;
        } else {
            let pose = self.pose(x, v);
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

    /// The residuals and their exact derivatives: the model on dual numbers, seeded by the
    /// camera, the view's pose perturbation and the plane ([`SEEDS`]), then the chain rule
    /// through the view's [`PoseJacobian`]. One evaluation of the block where forward
    /// differences took one per parameter (24 for a stripe point).
    fn eval_jacobian(&self, b: usize, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> bool {
        let (v, k, kind) = self.blocks[b];
        if let Kind::Prior(j) = kind {
            r[0] = x[self.layout.kin() + j] / self.theta0_prior_sd_deg;
            jac[0] = 1.0 / self.theta0_prior_sd_deg;
            return true;
        }
        let cam = camera_from(&x[..CAMERA_LEN]);
        let omega: [D; 3] = std::array::from_fn(|i| D::var(0.0, SEED_OMEGA + i));
        let tau: [D; 3] = std::array::from_fn(|i| D::var(0.0, SEED_TAU + i));
        // A point (or direction, without τ) of the camera frame under the perturbation δ.
        let moved = |p: &Vector3<f64>, with_tau: bool| {
            let p = v3::c::<D>(p);
            let q = v3::add(p, v3::cross(omega, p));
            if with_tau { v3::add(q, tau) } else { q }
        };
        // The pose's key, built once for every cache the block asks.
        let pose_key = self.pose_key(x, v);
        let pose = || self.with_pose_jacobian(&pose_key, x, v, |pj| pj.pose);
        // The block's residuals (one or two) before whitening.
        let (values, sigma): (Option<([D; 2], usize)>, f64) = if kind == Kind::Circle {
            let w = self.obs.views[v].world_mm[k];
            let p = (pose() * Point3::new(w.x, w.y, 0.0)).coords;
            let m = self.circles[v][k];
            let mut c = [0.0; CAMERA_LEN];
            c.copy_from_slice(&x[..CAMERA_LEN]);
            // The pixel's derivatives in closed form, by the camera and by the point; the
            // point moves by δ as p + ω × p + τ, so ∂p/∂ω = −[p]× and ∂p/∂τ = I.
            let q = camera::project_with_jacobian(&c, &p).map(|(q, dc, dp)| {
                let dp_domega = -p.cross_matrix();
                let residual = |i: usize, observed: f64| D {
                    v: q[i] - observed,
                    d: std::array::from_fn(|s| match s {
                        SEED_CAM..SEED_OMEGA => dc[i][s - SEED_CAM],
                        SEED_OMEGA..SEED_TAU => (0..3)
                            .map(|j| dp[i][j] * dp_domega[(j, s - SEED_OMEGA)])
                            .sum(),
                        SEED_TAU..SEED_PLANE => dp[i][s - SEED_TAU],
                        _ => 0.0,
                    }),
                };
                ([residual(0, m.x), residual(1, m.y)], 2)
            });
            (q, self.sigma_circle)
        } else {
            let value = self.stripe_dual(&pose_key, x, v, k, || {
                let q = self.obs.stripes[v][k];
                let mut key = [0.0; CAMERA_LEN];
                key.copy_from_slice(&x[..CAMERA_LEN]);
                let nrm = self.stripe_point(&cam, x, v, k);
                nrm.filter(|n| n.x.is_finite()).and_then(|nrm| {
                    // The ray's derivative by the camera, from the undistortion's implicit
                    // equation distort(n; k) = ((q − c)/f): one Newton step from the solution
                    // (its value stays the solution), the equation's derivatives in closed
                    // form; they are the camera's slots alone.
                    let j_inv = cam.distortion.jacobian(nrm).try_inverse()?;
                    let de = camera::undistortion_jacobian(&key, q, nrm);
                    let ray_xy: [D; 2] = std::array::from_fn(|i| D {
                        v: nrm[i],
                        d: std::array::from_fn(|s| {
                            -(j_inv[(i, 0)] * camera_slot(&de[0], s)
                                + j_inv[(i, 1)] * camera_slot(&de[1], s))
                        }),
                    });
                    let ray = [ray_xy[0], ray_xy[1], D::c(1.0)];
                    let make = || {
                        let o = self.layout.plane();
                        let ab = [D::var(x[o], SEED_PLANE), D::var(x[o + 1], SEED_PLANE + 1)];
                        let normal = self.np.normal_model(ab[0], ab[1]);
                        let d_mm = D::var(x[o + 2], SEED_PLANE + 2);
                        let pose = pose();
                        let m = moved(&(pose.rotation * Vector3::z()), false);
                        let t = moved(&pose.translation.vector, true);
                        StripeLine::new(m, t, normal, d_mm)
                    };
                    self.with_stripe_line(&pose_key, x, v, make, |line| {
                        stripe_residual_dual(&key, line, q, ray)
                    })
                })
            });
            (value.map(|r| ([r, D::c(0.0)], 1)), self.sigma_stripe)
        };
        let params = &self.block_params[b];
        let n_res = r.len();
        let Some((values, len)) = values else {
            r.fill(f64::NAN);
            jac.fill(0.0);
            return true;
        };
        // The block's parameters are the camera's, the pose's dependencies, then the plane's:
        // each range filled by its own loop (one loop testing which range each is in took a
        // mispredicted branch at every boundary, a few a residual).
        let n_pose = self.pose_deps[v].len();
        let cam_end = CAMERA_LEN.min(params.len());
        let pose_end = (CAMERA_LEN + n_pose).min(params.len());
        self.with_pose_jacobian(&pose_key, x, v, |pj| {
            for (i, val) in values[..len].iter().enumerate() {
                r[i] = val.v / sigma;
                let g = val.d.map(|x| x / sigma);
                for kk in 0..cam_end {
                    jac[kk * n_res + i] = g[SEED_CAM + kk];
                }
                for kk in cam_end..pose_end {
                    let c = kk - CAMERA_LEN;
                    jac[kk * n_res + i] =
                        (0..6).map(|l| g[SEED_OMEGA + l] * pj.d_delta[l][c]).sum();
                }
                for kk in pose_end..params.len() {
                    jac[kk * n_res + i] = g[SEED_PLANE + kk - CAMERA_LEN - n_pose];
                }
            }
        });
        true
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
    let kin = params.kinematics == KinematicsModel::Theta0 && robot && obs.joints.is_some();
    if let Some((_, q)) = obs.joints.filter(|_| kin)
        && q.len() != n_views
    {
        return Err(degenerate(
            stage,
            format!("{} views but {} sets of encoder readings", n_views, q.len()),
        ));
    }
    let layout = Layout {
        n_views,
        robot,
        plane: use_plane,
        kin,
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
    if kin {
        x0.extend_from_slice(&[0.0; 6]);
    }
    let mut blocks = Vec::new();
    let mut block_params = Vec::new();
    let mut pose_deps = Vec::new();
    let cam_idx: Vec<usize> = (0..CAMERA_LEN).collect();
    for v in 0..n_views {
        let mut pose_idx: Vec<usize> = if robot {
            (layout.x()..layout.x() + 2 * POSE_LEN)
                .chain(if kin {
                    layout.kin()..layout.len()
                } else {
                    0..0
                })
                .collect()
        } else {
            (layout.pose(v)..layout.pose(v) + POSE_LEN).collect()
        };
        pose_deps.push(pose_idx.clone());
        let mut base = cam_idx.clone();
        base.append(&mut pose_idx);
        for k in 0..obs.views[v].world_mm.len() {
            blocks.push((v, k, Kind::Circle));
            block_params.push(base.clone());
        }
        if use_plane {
            let mut sp = base.clone();
            sp.extend(layout.plane()..layout.plane() + 3);
            for k in 0..obs.stripes.get(v).map_or(0, Vec::len) {
                blocks.push((v, k, Kind::Stripe));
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
        theta0_prior_sd_deg: params.theta0_prior_sd_deg,
        pose_memo: pose_deps.iter().map(|_| Memo2::default()).collect(),
        pose_deps,
        ray_memo: obs
            .stripes
            .iter()
            .map(|s| s.iter().map(|_| Memo2::default()).collect())
            .collect(),
        pose_jac: (0..n_views).map(|_| RefCell::new(None)).collect(),
        stripe_line: (0..n_views).map(|_| RefCell::new(None)).collect(),
        stripe_line_value: (0..n_views).map(|_| RefCell::new(None)).collect(),
        stripe_duals: (0..n_views).map(|_| RefCell::default()).collect(),
    };
    Ok((problem, x0, fixed))
}

/// [`lm::jacobian_discrepancy`] of the problem `refine` would solve, at its start: the check
/// that the dual-number Jacobian is the model's.
pub fn jacobian_discrepancy(obs: Observations<'_>, start: &Start, params: &Params) -> Result<f64> {
    let (mut problem, x0, fixed) = build(obs, start, params, false, "joint_refine")?;
    problem.push_priors(&fixed);
    Ok(lm::jacobian_discrepancy(&problem, &x0))
}

/// Whether a linearisation from the kept stripe points' dual numbers ([`StripeDualsAt`]) is a
/// fresh problem's to the bit (`JᵀJ`, `Jᵀr` and the cost), at the start of the problem `refine`
/// would solve and under weights other than those of the linearisation that kept them; false
/// also when nothing was kept. The check that a round's reuse changes nothing, for tests, as
/// [`jacobian_discrepancy`] is.
pub fn kept_duals_agree(obs: Observations<'_>, start: &Start, params: &Params) -> Result<bool> {
    let (mut kept, x0, fixed) = build(obs, start, params, false, "joint_refine")?;
    let (mut fresh, _, _) = build(obs, start, params, false, "joint_refine")?;
    kept.push_priors(&fixed);
    fresh.push_priors(&fixed);
    let (slot, free) = lm::slots(kept.n_params(), &fixed);
    let bits = lm::linearisation_bits;
    lm::linearise(&kept, &x0, &slot, free.len());
    for p in [&mut kept, &mut fresh] {
        p.sigma_circle *= 0.6;
        p.sigma_stripe *= 1.7;
    }
    let again = bits(lm::linearise(&kept, &x0, &slot, free.len()));
    let anew = bits(lm::linearise(&fresh, &x0, &slot, free.len()));
    let any_kept = kept
        .stripe_duals
        .iter()
        .any(|c| c.borrow().values.iter().any(Option::is_some));
    Ok(any_kept && again == anew)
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
    let cov = lm::covariance_at(&problem, &x0, &fixed)
        .map_err(|e| degenerate("bound", format!("singular at the truth ({e:?})")))?;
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
    let (mut problem, x0, mut fixed) = build(obs, start, params, fix_camera, stage)?;
    let use_plane = problem.layout.plane;
    let identifiability = if problem.layout.kin {
        let id = identify(&problem, &x0, &mut fixed, params.min_independence);
        problem.push_priors(&fixed);
        Some(id)
    } else {
        None
    };
    let mut x = x0;
    let mut reweighted = 0.0;
    for round in 0..params.rounds.max(1) {
        if params.centroid_bias {
            let cam = camera_from(&x[..CAMERA_LEN]);
            for v in 0..n_views {
                let pose = problem.pose(&x, v);
                centroid_bias::correct_view(&cam, &pose, &obs.views[v], &mut problem.circles[v]);
            }
        }
        // The first round starts from weights the stage-wise estimates' own residuals give
        // (after this bias correction), not from a guess: then the weights the rounds settle
        // on are near from the start, and each round has less to move.
        if round == 0 {
            problem.variance_components(&x, fixed.iter().filter(|f| !**f).count());
        }
        // A round before the last only feeds the next round's bias prediction and weights.
        let opts = lm::Options::for_round(round + 1 >= params.rounds.max(1));
        let s = lm::solve(&problem, &x, &fixed, &opts).map_err(|e| {
            degenerate(
                stage,
                format!("the problem is not determined by these views ({e:?})"),
            )
        })?;
        x = s.x.clone();
        reweighted = problem.variance_components(&x, s.n_free);
    }
    // Information at the final weights. The rounds settle the weights: on a real session the
    // last one changes them by about 1e-8, and a step under them would move the estimate by
    // some 1e-5 of its sds, so the information is taken at the last round's solution, one
    // linearisation. Where they still moved (exact data: the noise falls to its floor), one
    // step is taken under them first.
    let s = lm::solve(
        &problem,
        &x,
        &fixed,
        &lm::Options {
            max_iterations: usize::from(reweighted > 1e-3),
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
    let kinematics = match (identifiability, obs.joints) {
        (Some(mut id), Some((written, _))) => {
            let k0 = problem.layout.kin();
            let held = |j: usize| fixed[k0 + j];
            for (j, ji) in id.joints.iter_mut().enumerate() {
                if held(j) {
                    continue;
                }
                // The estimated parameter it is most correlated with, in the covariance.
                let a = k0 + j;
                ji.most_like = (0..n)
                    .filter(|&b| b != a && cov[(b, b)] > 0.0 && cov[(a, a)] > 0.0)
                    .map(|b| (b, cov[(a, b)] / (cov[(a, a)] * cov[(b, b)]).sqrt()))
                    .max_by(|p, q| p.1.abs().total_cmp(&q.1.abs()))
                    .map(|(b, r)| (problem.layout.name(b), r));
            }
            Some(KinematicFit {
                written: *written,
                theta0_correction_deg: std::array::from_fn(|j| (!held(j)).then(|| x[k0 + j])),
                theta0_correction_sd_deg: std::array::from_fn(|j| (!held(j)).then(|| sd(k0 + j))),
                cov_deg2: cov.view((k0, k0), (6, 6)).into_owned(),
                index: Some(k0),
                hand_eye_cross_deg: None,
                identifiability: id,
                encoder_sigma_deg: None,
            })
        }
        _ => None,
    };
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
        kinematics,
    })
}

/// Which θ0 corrections the views of `obs` (with encoder readings) determine, at `start`, and
/// which are held (`true`).
pub fn identifiability(
    obs: Observations<'_>,
    start: &Start,
    params: &Params,
) -> Result<(Identifiability, [bool; 6])> {
    let params = Params {
        kinematics: KinematicsModel::Theta0,
        ..params.clone()
    };
    let (problem, x0, mut fixed) = build(obs, start, &params, false, "joint_refine")?;
    if !problem.layout.kin {
        return Err(degenerate(
            "joint_refine",
            "θ0 needs a robot session with encoder readings",
        ));
    }
    let id = identify(&problem, &x0, &mut fixed, params.min_independence);
    let k0 = problem.layout.kin();
    Ok((id, std::array::from_fn(|j| fixed[k0 + j])))
}

/// Decides which θ0 corrections the observations determine, from the Jacobian at `x`, and
/// holds the others (`fixed`). Greedy: the correction with the least independent effect is
/// held while it is below `min_independence`, then the rest are measured again without it.
fn identify(
    problem: &Problem<'_>,
    x: &[f64],
    fixed: &mut [bool],
    min_independence: f64,
) -> Identifiability {
    let l = problem.layout;
    let (info, free) = lm::information(problem, x, fixed);
    let n = free.len();
    // Unit-length columns: the Gram matrix of the scaled Jacobian, i.e. cosines.
    let d: Vec<f64> = (0..n).map(|k| info[(k, k)].max(0.0).sqrt()).collect();
    let gram = DMatrix::from_fn(n, n, |i, j| {
        if d[i] > 0.0 && d[j] > 0.0 {
            info[(i, j)] / (d[i] * d[j])
        } else {
            0.0
        }
    });
    let kin_slot: Vec<usize> = (0..6)
        .filter_map(|j| free.iter().position(|&f| f == l.kin() + j))
        .collect();
    let eigenvalues = |active: &[bool]| {
        let idx: Vec<usize> = (0..n).filter(|&k| active[k]).collect();
        let sub = DMatrix::from_fn(idx.len(), idx.len(), |a, b| gram[(idx[a], idx[b])]);
        sub.symmetric_eigenvalues()
    };
    let mut active = vec![true; n];
    let eig = eigenvalues(&active);
    let max = eig.max();
    let rank_all_free = eig.iter().filter(|&&e| e > 1e-12 * max).count();
    let mut independence = [0.0; 6];
    loop {
        let mut worst: Option<(usize, f64)> = None;
        for &k in kin_slot.iter().filter(|&&k| active[k]) {
            let rho = independent_part(&gram, &active, k);
            independence[free[k] - l.kin()] = rho;
            if worst.is_none_or(|w| rho < w.1) {
                worst = Some((k, rho));
            }
        }
        match worst {
            Some((k, rho)) if rho < min_independence => active[k] = false,
            _ => break,
        }
    }
    let eig = eigenvalues(&active);
    let condition = (eig.max() / eig.min().max(f64::MIN_POSITIVE))
        .max(0.0)
        .sqrt();
    let joints = (0..6)
        .map(|j| {
            let Some(&k) = kin_slot.iter().find(|&&k| free[k] == l.kin() + j) else {
                return JointIdentifiability {
                    joint: j + 1,
                    identifiable: false,
                    independence: 0.0,
                    most_like: None,
                    reason: Some("held by the configuration".into()),
                };
            };
            let most_like = (0..n)
                .filter(|&b| b != k && active[b])
                .max_by(|&p, &q| gram[(k, p)].abs().total_cmp(&gram[(k, q)].abs()))
                .map(|b| (l.name(free[b]), gram[(k, b)]));
            let identifiable = active[k];
            let rho = independence[j];
            let reason = (!identifiable).then(|| {
                let like = most_like
                    .as_ref()
                    .map(|(name, c)| format!(", most like {name} (cosine {c:+.4})"))
                    .unwrap_or_default();
                format!(
                    "θ0_{}: the other parameters reproduce its effect on the images but for a fraction {rho:.1e} (below {min_independence}){like}; held at the written table",
                    j + 1
                )
            });
            if !identifiable {
                fixed[free[k]] = true;
            }
            JointIdentifiability {
                joint: j + 1,
                identifiable,
                independence: rho,
                most_like,
                reason,
            }
        })
        .collect();
    Identifiability {
        rank_all_free,
        params_all_free: n,
        condition,
        min_independence,
        joints,
    }
}

/// `√(1 − R²)` of unit column `k` on the other active columns of the Gram matrix `gram`:
/// the length of what remains of it after projection onto their span (pseudo-inverse, so a
/// degenerate set of others is handled).
fn independent_part(gram: &DMatrix<f64>, active: &[bool], k: usize) -> f64 {
    let others: Vec<usize> = (0..gram.nrows()).filter(|&b| b != k && active[b]).collect();
    let m = others.len();
    let s_oo = DMatrix::from_fn(m, m, |a, b| gram[(others[a], others[b])]);
    let s_ok = nalgebra::DVector::from_fn(m, |a, _| gram[(others[a], k)]);
    let eig = s_oo.symmetric_eigen();
    let max = eig.eigenvalues.max();
    let mut proj = 0.0;
    for (e, v) in eig.eigenvalues.iter().zip(eig.eigenvectors.column_iter()) {
        if *e > 1e-12 * max {
            proj += v.dot(&s_ok).powi(2) / e;
        }
    }
    (gram[(k, k)] - proj).max(0.0).sqrt()
}

/// The calibration with θ0 estimated. The camera, the plane and each view's pose come from
/// the images alone first; X, Z and the identifiable corrections are fitted to those poses in
/// pose space with the encoders' noise estimated ([`crate::kinematics_fit`]). If the corrected
/// robot then agrees with the images within their noise (χ² per degree of freedom of the exact
/// readings within `max_rms_ratio²` of 1), the one-stage model with θ0 gives the final
/// calibration; otherwise the encoder noise dominates and the pose-space result stands, with
/// the camera and plane from the images alone.
fn kinematic(
    obs: &Observations<'_>,
    start: &Start,
    h: &crate::handeye::Output,
    params: &Params,
    warnings: &mut Vec<String>,
) -> Result<Refined> {
    let Some((chain, q)) = obs.joints else {
        return Err(degenerate("joint_refine", "θ0 needs encoder readings"));
    };
    let bench_obs = Observations {
        robot: None,
        joints: None,
        ..*obs
    };
    let mut bench = refine(bench_obs, start, params, false, "joint_refine")?;
    let xz = (
        h.refined.hand_eye.unwrap_or_else(Iso3::identity),
        h.refined.robot_world.unwrap_or_else(Iso3::identity),
    );
    let id_start = Start {
        camera: bench.camera,
        hand_eye: Some(xz.0),
        robot_world: Some(xz.1),
        poses: bench.poses.clone(),
        plane: bench.plane,
    };
    let (id, held) = identifiability(*obs, &id_start, params)?;
    let view_cov: Vec<nalgebra::Matrix6<f64>> = (0..bench.poses.len())
        .map(|v| {
            let o = CAMERA_LEN + POSE_LEN * v;
            nalgebra::Matrix6::from_fn(|a, b| bench.full_cov[(o + a, o + b)])
        })
        .collect();
    let ps = crate::kinematics_fit::fit(chain, q, &bench.poses, &view_cov, xz, held)?;
    let limit = h.max_rms_ratio * h.max_rms_ratio;
    if ps.exact_chi2_per_dof <= limit {
        let start = Start {
            hand_eye: Some(ps.hand_eye),
            robot_world: Some(ps.robot_world),
            camera: bench.camera,
            plane: bench.plane,
            poses: bench.poses.clone(),
        };
        let mut r = refine(*obs, &start, params, false, "joint_refine")?;
        if let Some(k) = &mut r.kinematics {
            k.encoder_sigma_deg = Some(ps.encoder_sigma_deg);
        }
        return Ok(r);
    }
    warnings.push(format!(
        "joint_refine: the encoders' noise (estimated {:.4}°) moves the views {:.1}× beyond the images' own noise even with θ0 corrected, so the camera and laser plane come from the images alone and X, Z and θ0 from the views' poses with that noise modelled",
        ps.encoder_sigma_deg,
        ps.exact_chi2_per_dof.sqrt()
    ));
    let sd = |k: usize| ps.cov[(k, k)].max(0.0).sqrt();
    let six = |o: usize| -> [f64; 6] { std::array::from_fn(|k| sd(o + k)) };
    bench.hand_eye = Some(ps.hand_eye);
    bench.robot_world = Some(ps.robot_world);
    bench.hand_eye_sd = Some(six(0));
    bench.robot_world_sd = Some(six(6));
    bench.hand_eye_cov = Some(ps.cov.view((0, 0), (12, 12)).into_owned());
    bench.x_index = None;
    bench.kinematics = Some(KinematicFit {
        written: *chain,
        theta0_correction_deg: std::array::from_fn(|j| {
            (!held[j]).then_some(ps.theta0_correction_deg[j])
        }),
        theta0_correction_sd_deg: std::array::from_fn(|j| (!held[j]).then(|| sd(12 + j))),
        cov_deg2: ps.cov.view((12, 12), (6, 6)).into_owned(),
        index: None,
        hand_eye_cross_deg: Some(ps.cov.view((0, 12), (6, 6)).into_owned()),
        identifiability: id,
        encoder_sigma_deg: Some(ps.encoder_sigma_deg),
    });
    Ok(bench)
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
    let kinematics = params.kinematics != KinematicsModel::Off;
    let joints = s
        .robot
        .filter(|_| kinematics && hand_eye.is_some())
        .and_then(|r| Some((r.joints.as_ref()?.chain, r.joints_for_views(views)?)));
    if kinematics && joints.is_none() {
        warnings.push(
            "joint_refine: kinematics is on, but the session has no encoder readings for every view (flange poses, or no robot): θ0 is not estimated".into(),
        );
    }
    let start = Start {
        camera: s.camera.camera,
        hand_eye: hand_eye.and_then(|h| h.refined.hand_eye),
        robot_world: hand_eye.and_then(|h| h.refined.robot_world),
        poses: s.poses.0.clone(),
        plane: s.plane.map(|f| (f.normal, f.d_mm)),
    };
    let mut robot_inaccurate = hand_eye.is_some_and(|h| h.robot_inaccurate);
    let refined = match hand_eye {
        // With the encoder offsets estimated, the one-stage model is the point: a robot that
        // disagreed with the images through the written table may agree once corrected.
        Some(h) if let Some((chain, q)) = &joints => {
            robot_inaccurate = false;
            kinematic(
                &Observations {
                    views,
                    stripes: &stripes,
                    robot: robot.as_deref(),
                    joints: Some((chain, q.as_slice())),
                },
                &start,
                h,
                params,
                &mut warnings,
            )?
        }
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
                    joints: None,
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
                joints: None,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_form_stripe_projections_are_the_dual_numbers() {
        // The stripe residual with its two projections in closed form against the same
        // residual on dual numbers through `camera::project`, every slot seeded (the camera's
        // eight, the line's from the pose and plane slots, the ray's from the camera's):
        // value and derivatives to 1e-9 of the largest. The same arithmetic in another
        // order, but the residual's direction is the difference of two projections 1e-3 mm
        // apart: rounding of ~1e-16 in pixels of ~1e3 grows to ~1e-10 there. A wrong chain is
        // off by O(1).
        let c = [1271.65, 1322.52, 346.14, 262.6, -0.35, 0.12, -2e-3, 1.5e-3];
        let cam_d: [D; CAMERA_LEN] = std::array::from_fn(|i| D::var(c[i], SEED_CAM + i));
        let var3 = |v: [f64; 3], seed: usize| -> [D; 3] {
            std::array::from_fn(|i| D::var(v[i], seed + i))
        };
        // The board tilted 20° about x and 6° about y, 300 mm ahead; the laser plane
        // crossing it.
        let (sin, cos) = 20f64.to_radians().sin_cos();
        let (sin_y, cos_y) = 6f64.to_radians().sin_cos();
        let m = var3([sin_y * cos, -sin, cos_y * cos], SEED_OMEGA);
        let t = var3([5.0, -3.0, 300.0], SEED_TAU);
        let normal = v3::normalize([
            D::var(0.94, SEED_PLANE),
            D::var(0.05, SEED_PLANE + 1),
            D::c(-0.34),
        ]);
        let line = StripeLine::new(m, t, normal, D::var(12.0, SEED_PLANE + 2)).expect("a line");
        let mut checked = 0;
        for (qx, qy) in [
            (120.0, 80.0),
            (346.0, 262.0),
            (610.0, 420.0),
            (400.0, 100.0),
        ] {
            let q = Vector2::new(qx, qy);
            // A ray near the pixel's with a derivative in every camera slot.
            let ray: [D; 3] = [
                (D::c(q.x + 3.0) - cam_d[2]) / cam_d[0] * (D::c(1.0) + cam_d[4] * D::c(0.1)),
                (D::c(q.y - 2.0) - cam_d[3]) / cam_d[1] + cam_d[5] * cam_d[6] + cam_d[7],
                D::c(1.0),
            ];
            let want = stripe_residual_on(&cam_d, &line, q, ray).expect("in front");
            let got = stripe_residual_dual(&c, &line, q, ray).expect("in front");
            let scale = want.d.iter().fold(want.v.abs(), |m, v| m.max(v.abs()));
            assert!(
                (got.v - want.v).abs() <= 1e-9 * scale,
                "value {} vs {}",
                got.v,
                want.v
            );
            for (s, (a, b)) in got.d.iter().zip(&want.d).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-9 * scale,
                    "pixel {q:?}, slot {s}: {a} vs {b}"
                );
            }
            assert!(
                want.d.iter().all(|d| *d != 0.0),
                "every slot moves the residual"
            );
            checked += 1;
        }
        assert_eq!(checked, 4);
    }
}
