//! Solving the joint problem: rounds of re-weighting and bias re-prediction, then the
//! covariance at the final weights; and the Cramér–Rao bound at a given truth.

use super::identifiability::identify;
use super::problem::{build, degenerate};
use super::{
    Bound, HandEyeEstimate, KinematicFit, Observations, Params, PlaneEstimate, Refined, Start,
};
use crate::Result;
use crate::centroid_bias;
use crate::geometry::Iso3;
use crate::solve::lm::{self, Residuals};
use crate::solve::params::{CAMERA_LEN, POSE_LEN, camera_from};
use crate::solve::pose::reprojection_rms;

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
    let hand_eye = robot.then(|| {
        let l = &problem.layout;
        HandEyeEstimate {
            x: problem.xp.pose(&x[l.x()..l.x() + POSE_LEN]),
            z: problem.zp.pose(&x[l.z()..l.z() + POSE_LEN]),
            x_sd: block6(l.x()),
            z_sd: block6(l.z()),
            cov: cov.view((l.x(), l.x()), (12, 12)).into_owned(),
            index: Some(l.x()),
        }
    });
    let plane = use_plane.then(|| {
        let o = problem.layout.plane();
        PlaneEstimate {
            plane: problem.plane(&x),
            sd: [sd(o), sd(o + 1), sd(o + 2)],
            cov: cov.fixed_view::<3, 3>(o, o).into_owned(),
            basis: (problem.np.e1, problem.np.e2),
            index: o,
        }
    });
    let (view_rms_px, rms_px) = reprojection_rms(&camera, &poses, obs.views, &problem.circles);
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
        camera_sd,
        camera_cov: cov.view((0, 0), (CAMERA_LEN, CAMERA_LEN)).into_owned(),
        hand_eye,
        poses,
        plane,
        full_cov: cov.clone(),
        circle_sigma_px: problem.sigma_circle,
        stripe_sigma_px: use_plane.then_some(problem.sigma_stripe),
        view_rms_px,
        rms_px,
        kinematics,
    })
}
