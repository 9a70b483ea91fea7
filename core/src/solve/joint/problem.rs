//! The joint problem's parameter layout, its residual blocks and the caches that keep what a
//! block shares with the others of its view ([`super`] states the model).

use std::cell::RefCell;

use nalgebra::{Vector2, Vector3};

use super::{KinematicsModel, Observations, Params, Start};
use crate::camera::{self, Camera};
use crate::dual::{Dual, Real, v3};
use crate::geometry::{Iso3, Plane};
use crate::solve::lm::Residuals;
use crate::solve::params::{
    CAMERA_LEN, NormalParam, POSE_LEN, PoseParam, camera_fixed, camera_params,
};
use crate::solve::{Memo2, same_bits};
use crate::{Error, Result};

/// Where each unknown sits in the parameter vector.
#[derive(Debug, Clone, Copy)]
pub(super) struct Layout {
    pub(super) n_views: usize,
    pub(super) robot: bool,
    pub(super) plane: bool,
    /// Six θ0 corrections after everything else.
    pub(super) kin: bool,
}

impl Layout {
    pub(super) fn x(&self) -> usize {
        CAMERA_LEN
    }
    pub(super) fn z(&self) -> usize {
        CAMERA_LEN + POSE_LEN
    }
    pub(super) fn pose(&self, v: usize) -> usize {
        CAMERA_LEN + POSE_LEN * v
    }
    pub(super) fn plane(&self) -> usize {
        if self.robot {
            CAMERA_LEN + 2 * POSE_LEN
        } else {
            CAMERA_LEN + POSE_LEN * self.n_views
        }
    }
    pub(super) fn kin(&self) -> usize {
        self.plane() + if self.plane { 3 } else { 0 }
    }
    pub(super) fn len(&self) -> usize {
        self.kin() + if self.kin { 6 } else { 0 }
    }

    /// A readable name of parameter `j`.
    pub(super) fn name(&self, j: usize) -> String {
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
pub(super) enum Kind {
    Circle,
    Stripe,
    /// The weak prior of θ0 correction `j` (0-based).
    Prior(usize),
}

pub(super) struct Problem<'a> {
    pub(super) layout: Layout,
    pub(super) obs: Observations<'a>,
    /// Bias-corrected circle observations.
    pub(super) circles: Vec<Vec<Vector2<f64>>>,
    pub(super) xp: PoseParam,
    pub(super) zp: PoseParam,
    pub(super) posep: Vec<PoseParam>,
    pub(super) np: NormalParam,
    /// Block → (view, index, kind).
    pub(super) blocks: Vec<(usize, usize, Kind)>,
    pub(super) block_params: Vec<Vec<usize>>,
    pub(super) sigma_circle: f64,
    pub(super) sigma_stripe: f64,
    pub(super) theta0_prior_sd_deg: f64,
    /// Per view: the parameters its pose A_v depends on (X and Z, and θ0; or its own pose).
    pub(super) pose_deps: Vec<Vec<usize>>,
    /// Per view: A_v by the values of those parameters (at most X, Z and six θ0), composed
    /// once per point for all of the view's blocks.
    pub(super) pose_memo: Vec<Memo2<[f64; 3 * POSE_LEN], Iso3>>,
    /// Per view and stripe centre: its undistorted point by camera parameters. A new camera
    /// (a solver's trial step) starts Newton from the base: one or two iterations instead of
    /// five.
    pub(super) ray_memo: Vec<Vec<Memo2<[f64; CAMERA_LEN], Vector2<f64>>>>,
    /// Per view: A_v and its derivative by the parameters it depends on, at the point of the
    /// last linearisation ([`PoseJacobian`]).
    pub(super) pose_jac: Vec<RefCell<Option<PoseJacobian>>>,
    /// Per view: its [`StripeLine`] on dual numbers at the last linearisation, by the values
    /// of the pose's parameters and the plane's.
    pub(super) stripe_line: Vec<RefCell<Option<StripeLineAt<D>>>>,
    /// The same on plain values, for the residuals alone: a solver's cost at a trial step,
    /// the weights' estimate.
    pub(super) stripe_line_value: Vec<RefCell<Option<StripeLineAt<f64>>>>,
    /// Per view: its stripe points' residuals on dual numbers, before whitening, at the last
    /// linearisation ([`StripeDualsAt`]).
    pub(super) stripe_duals: Vec<RefCell<StripeDualsAt>>,
}

/// A view's stripe points' residuals on dual numbers (value and derivatives by the seeds,
/// before whitening), and the parameter values they were computed at: the camera's, the
/// pose's and the plane's, all they depend on. A round of the re-weighting starts where the
/// last one ended, and the information is taken there: only the weights (and the circles'
/// bias) have moved, so each stripe point's dual number is the one kept, whitened and chained
/// anew, where it cost a few thousand instructions to compute.
#[derive(Debug, Clone, Default)]
pub(super) struct StripeDualsAt {
    /// The camera's parameters, the pose's ([`Problem::pose_key`]) and the plane's.
    pub(super) key: Option<[f64; CAMERA_LEN + 3 * POSE_LEN + 3]>,
    /// Per stripe point: `None` not yet computed at `key`, `Some(None)` no residual there.
    pub(super) values: Vec<Option<Option<D>>>,
}

/// A view's [`StripeLine`] (on dual numbers, or plain values), and the parameter values it
/// was computed at.
#[derive(Debug, Clone)]
pub(super) struct StripeLineAt<T> {
    pub(super) key: [f64; 3 * POSE_LEN + 3],
    pub(super) line: Option<StripeLine<T>>,
}

/// Seeds of the dual numbers of a block's exact Jacobian: the camera, a perturbation
/// `δ = (ω, τ)` of the view's pose (`A' = (exp[ω]×·R, exp[ω]×·t + τ)`, in the camera frame)
/// and the laser plane's tangent coordinates and d.
pub(super) const SEED_CAM: usize = 0;
pub(super) const SEED_OMEGA: usize = CAMERA_LEN;
pub(super) const SEED_TAU: usize = CAMERA_LEN + 3;
pub(super) const SEED_PLANE: usize = CAMERA_LEN + 6;
pub(super) const SEEDS: usize = CAMERA_LEN + 9;
pub(super) type D = Dual<SEEDS>;

/// A view's pose and `∂δ/∂x_j` (6 rows: ω, τ) for each parameter `j` it depends on (X, Z and
/// θ0, or its own pose), by central differences of the pose composition: the chain rule takes
/// a block's derivatives by δ to those parameters, so no block is evaluated more than once.
#[derive(Debug, Clone)]
pub(super) struct PoseJacobian {
    pub(super) key: [f64; 3 * POSE_LEN],
    pub(super) pose: Iso3,
    pub(super) d_delta: [[f64; 3 * POSE_LEN]; 6],
}

impl Problem<'_> {
    /// Variance components: each kind's noise from its own residuals at `x`, the sum of
    /// squares shared out over the degrees of freedom (`n_free` parameters estimated). Returns
    /// the largest relative change of the two.
    pub(super) fn variance_components(&mut self, x: &[f64], n_free: usize) -> f64 {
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
    pub(super) fn pose_key(&self, x: &[f64], v: usize) -> [f64; 3 * POSE_LEN] {
        let mut key = [0.0; 3 * POSE_LEN];
        for (k, &j) in key.iter_mut().zip(&self.pose_deps[v]) {
            *k = x[j];
        }
        key
    }

    pub(super) fn pose(&self, x: &[f64], v: usize) -> Iso3 {
        self.pose_at(&self.pose_key(x, v), x, v)
    }

    /// [`Problem::pose`] where the pose's key is already known.
    pub(super) fn pose_at(&self, key: &[f64; 3 * POSE_LEN], x: &[f64], v: usize) -> Iso3 {
        self.pose_memo[v].get(*key, |_| self.compose_pose(x, v))
    }

    pub(super) fn compose_pose(&self, x: &[f64], v: usize) -> Iso3 {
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
    pub(super) fn with_pose_jacobian<R>(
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
    pub(super) fn with_stripe_line<R>(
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
    pub(super) fn line_in<T, R>(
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
    pub(super) fn stripe_dual(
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
    pub(super) fn push_priors(&mut self, fixed: &[bool]) {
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
    pub(super) fn stripe_point(
        &self,
        cam: &Camera,
        x: &[f64],
        v: usize,
        k: usize,
    ) -> Option<Vector2<f64>> {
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

    pub(super) fn plane(&self, x: &[f64]) -> Plane {
        let o = self.layout.plane();
        Plane {
            normal: self.np.normal(Vector2::new(x[o], x[o + 1])),
            d_mm: x[o + 2],
        }
    }
}

/// Image distance of a stripe pixel from the image of the laser–board line (signed, px).
pub fn stripe_residual(
    camera: &Camera,
    pose_cam_world: &Iso3,
    plane: &Plane,
    q: Vector2<f64>,
) -> Option<f64> {
    let ray = camera.ray(q).ok()?;
    let line = StripeLine::of_view(pose_cam_world, plane)?;
    stripe_residual_on(&camera_params(camera), &line, q, v3::c(&ray))
}

/// What every stripe point of a view shares in [`stripe_residual`]: the board plane
/// `m·p = m·t`, the laser plane, and the board's direction `g` across their line of
/// intersection. The Jacobian computes it once per view and linearisation on dual numbers, a
/// third of a stripe point's arithmetic.
#[derive(Debug, Clone, Copy)]
pub(super) struct StripeLine<T> {
    pub(super) m: [T; 3],
    pub(super) m_dot_t: T,
    pub(super) normal: [T; 3],
    pub(super) d_mm: T,
    pub(super) g: [T; 3],
    pub(super) normal_dot_g: T,
}

impl StripeLine<f64> {
    /// The line of the board at `pose_cam_world` (its normal `m_c` and origin `t_mm` in the
    /// camera frame) and the laser plane.
    pub(super) fn of_view(pose_cam_world: &Iso3, plane: &Plane) -> Option<Self> {
        let m = pose_cam_world.rotation * Vector3::z();
        let t = pose_cam_world.translation.vector;
        Self::new(v3::c(&m), v3::c(&t), v3::c(&plane.normal), plane.d_mm)
    }
}

impl<T: Real> StripeLine<T> {
    /// `None` when the laser plane is parallel to the board (no line).
    pub(super) fn new(m: [T; 3], t: [T; 3], normal: [T; 3], d_mm: T) -> Option<Self> {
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
pub(super) fn stripe_residual_on<T: Real>(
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
pub(super) fn stripe_residual_dual(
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
pub(super) fn camera_slot(by_camera: &[f64; CAMERA_LEN], s: usize) -> f64 {
    if (SEED_CAM..SEED_CAM + CAMERA_LEN).contains(&s) {
        by_camera[s - SEED_CAM]
    } else {
        0.0
    }
}

/// The stripe residual's geometry, with the camera's projection `project` (`None` behind it).
pub(super) fn stripe_residual_with<T: Real>(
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

pub(super) fn degenerate(stage: &'static str, reason: impl Into<String>) -> Error {
    Error::Degenerate {
        stage,
        reason: reason.into(),
    }
}

/// The problem, its start vector and which parameters are held.
pub(super) fn build<'a>(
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
    let Plane {
        normal: n0,
        d_mm: d0,
    } = start.plane.unwrap_or(Plane {
        normal: Vector3::z(),
        d_mm: -100.0,
    });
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
