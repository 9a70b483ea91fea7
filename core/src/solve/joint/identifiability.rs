//! Which θ0 corrections the views determine: the Jacobian's columns scaled to unit length,
//! each correction's independent part of its effect, the least independent held in turn.

use nalgebra::DMatrix;

use super::problem::{Problem, build, degenerate};
use super::{Identifiability, JointIdentifiability, KinematicsModel, Observations, Params, Start};
use crate::Result;
use crate::solve::lm;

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
pub(super) fn identify(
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
