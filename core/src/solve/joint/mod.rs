//! The joint problem: the one-stage calibration made exact.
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
//! ([`crate::dual`]) through the same code that evaluates the residual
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
//! The stage `joint_refine` solves it with everything free; the stage `handeye` with the camera
//! fixed and no stripes; `robocal evaluate` takes its Cramér–Rao bound at a simulator's truth.
//!
//! - [`problem`]: the parameter layout, the residuals' model and its caches;
//! - [`jacobian`]: the residuals and their exact Jacobian, for the solver;
//! - [`refine`]: the solve with its re-weighting rounds, the covariance, and the bound;
//! - [`identifiability`]: which θ0 corrections the views determine.

use nalgebra::{DMatrix, Matrix2, Matrix3, Vector2, Vector3};

use crate::camera::Camera;
use crate::geometry::{Iso3, Plane, rotvec_sd};
use crate::kinematics::DhChain;
use crate::observation::ViewObs;
use crate::solve::params::{CAMERA_LEN, DistortionModel, POSE_LEN};

mod identifiability;
mod jacobian;
mod problem;
mod refine;

pub use identifiability::identifiability;
pub use jacobian::{jacobian_discrepancy, kept_duals_agree};
pub use problem::stripe_residual;
pub use refine::{bound, refine};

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
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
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
    /// The laser plane in the camera frame, when there are stripes.
    pub plane: Option<Plane>,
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
    /// Standard deviations, same units as the estimates.
    pub camera_sd: [f64; CAMERA_LEN],
    /// Full covariance of the camera block (8 × 8).
    pub camera_cov: DMatrix<f64>,
    /// X and Z (robot sessions).
    pub hand_eye: Option<HandEyeEstimate>,
    /// A_i per view: predicted through the chain with a robot, free without.
    pub poses: Vec<Iso3>,
    /// The laser plane (sessions with stripes).
    pub plane: Option<PlaneEstimate>,
    /// The whole covariance: camera at 0..8, X at [`HandEyeEstimate::index`] (then Z), the
    /// plane `[a, b, d]` at [`PlaneEstimate::index`].
    pub full_cov: DMatrix<f64>,
    /// Estimated noise of circle centres and stripe points, pixels.
    pub circle_sigma_px: f64,
    pub stripe_sigma_px: Option<f64>,
    /// Reprojection RMS per view and overall, pixels (bias-corrected centroids).
    pub view_rms_px: Vec<f64>,
    pub rms_px: f64,
    /// The θ0 corrections, when `kinematics` was on and the session had joint readings.
    pub kinematics: Option<KinematicFit>,
}

/// X = T_H←C and Z = T_B←W with their uncertainty.
#[derive(Debug, Clone)]
pub struct HandEyeEstimate {
    pub x: Iso3,
    pub z: Iso3,
    /// Rotation (rad, about the axes of H resp. B) and translation (mm) of X and of Z.
    pub x_sd: [f64; 6],
    pub z_sd: [f64; 6],
    /// Covariance of `[X rot, X t, Z rot, Z t]` (12 × 12, units as above).
    pub cov: DMatrix<f64>,
    /// Where X sits in [`Refined::full_cov`] (Z follows); `None` when X and Z come from a
    /// pose-space fit, which the joint covariance does not describe.
    pub index: Option<usize>,
}

impl HandEyeEstimate {
    /// The standard deviations of X's rotation vector (radians).
    pub fn x_rotvec_sd(&self) -> [f64; 3] {
        rotvec_sd(&self.x.rotation, &self.rotation_cov(0))
    }

    /// The standard deviations of Z's rotation vector (radians).
    pub fn z_rotvec_sd(&self) -> [f64; 3] {
        rotvec_sd(&self.z.rotation, &self.rotation_cov(POSE_LEN))
    }

    fn rotation_cov(&self, at: usize) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self.cov[(at + i, at + j)])
    }
}

/// The laser plane `n·p_c + d = 0` with its uncertainty: the normal moves by `a·e1 + b·e2` for
/// tilts `(a, b)` (radians) about the two axes across it.
#[derive(Debug, Clone)]
pub struct PlaneEstimate {
    pub plane: Plane,
    /// Standard deviations of the tilts `a`, `b` (rad) and of `d` (mm).
    pub sd: [f64; 3],
    /// Covariance of `[a, b, d]`.
    pub cov: Matrix3<f64>,
    /// The tangent directions `(e1, e2)` of the tilts.
    pub basis: (Vector3<f64>, Vector3<f64>),
    /// Where `[a, b, d]` sits in [`Refined::full_cov`].
    pub index: usize,
}

impl PlaneEstimate {
    /// The covariance of the tilts `(a, b)`, rad².
    pub fn tilt_cov(&self) -> Matrix2<f64> {
        Matrix2::new(
            self.cov[(0, 0)],
            self.cov[(0, 1)],
            self.cov[(1, 0)],
            self.cov[(1, 1)],
        )
    }

    /// The standard deviations of the normal's three components.
    pub fn normal_sd(&self) -> [f64; 3] {
        let c = self.tilt_cov();
        let (e1, e2) = self.basis;
        std::array::from_fn(|j| {
            let g = Vector2::new(e1[j], e2[j]);
            (g.transpose() * c * g)[(0, 0)].max(0.0).sqrt()
        })
    }

    /// The standard deviation of the normal's tilt in any direction, rad (√ of the tilts'
    /// covariance's trace).
    pub fn tilt_sd_rad(&self) -> f64 {
        self.tilt_cov().trace().max(0.0).sqrt()
    }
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
