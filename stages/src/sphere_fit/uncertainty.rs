//! The calibration's own uncertainty, propagated through the scan into the sphere's.

use nalgebra::{DMatrix, Point3};

use robocal_core::kinematics::point_jacobian;
use robocal_core::point_model::{self, PointModel, THETA_LEN, response, sensitivity};
use robocal_core::solve::joint::{HandEyeEstimate, Refined};

use crate::vocab::Scan;

/// Adds the calibration's own uncertainty to the sphere's, which the fit alone would
/// understate: `Cov = G·Σ·Gᵀ + Cov_fit`, over the camera, X, the laser plane and the θ0
/// corrections where they were estimated. Where one fit gave them all (the one-stage problem),
/// Σ has their correlations; after the pose-space fit, the camera and the plane come from the
/// images and X and θ0 from the views' poses, and the two groups are taken as independent.
pub(super) fn with_calibration_uncertainty(mut scan: Scan, refined: &Refined) -> Scan {
    let (Some(hand_eye), Some(plane)) = (&refined.hand_eye, &refined.plane) else {
        return scan;
    };
    let Some(sigma) = calibration_covariance(refined, hand_eye, plane.index) else {
        return scan;
    };
    let x = hand_eye.x;
    let kept = scan.kept_observations(&x);
    let (e1, e2) = plane.basis;
    let np = robocal_core::solve::params::NormalParam {
        n0: plane.plane.normal,
        e1,
        e2,
    };
    let theta = point_model::theta(&refined.camera, plane.plane.d_mm);
    let Some(model) = PointModel::new(&x, &np, &theta) else {
        return scan;
    };
    let Some((g, _)) = sensitivity(&model, &kept, &scan.sphere.center_mm) else {
        return scan;
    };
    let g = if sigma.nrows() > THETA_LEN {
        let Some(gc) = theta0_response(&scan) else {
            return scan;
        };
        let mut both = DMatrix::zeros(4, THETA_LEN + 6);
        both.columns_mut(0, THETA_LEN).copy_from(&g);
        both.columns_mut(THETA_LEN, 6).copy_from(&gc);
        both
    } else {
        g
    };
    let cal = &g * sigma * g.transpose();
    let s = &mut scan.sphere;
    for k in 0..3 {
        s.center_sd_mm[k] = (s.center_sd_mm[k].powi(2) + cal[(k, k)].max(0.0)).sqrt();
    }
    s.diameter_sd_mm = (s.diameter_sd_mm.powi(2) + 4.0 * cal[(3, 3)].max(0.0)).sqrt();
    scan
}

/// The covariance of `[camera (8), X (6), plane (3)]` (the order of θ, `THETA_LEN`), then
/// the six θ0 corrections (degrees) when the calibration estimated them; `None` without X's.
pub(super) fn calibration_covariance(
    r: &Refined,
    hand_eye: &HandEyeEstimate,
    plane_index: usize,
) -> Option<DMatrix<f64>> {
    let full = &r.full_cov;
    let kin = r.kinematics.as_ref();
    if let Some(xi) = hand_eye.index {
        let mut idx: Vec<usize> = (0..8)
            .chain(xi..xi + 6)
            .chain(plane_index..plane_index + 3)
            .collect();
        if let Some(k0) = kin.and_then(|k| k.index) {
            idx.extend(k0..k0 + 6);
        }
        return Some(DMatrix::from_fn(idx.len(), idx.len(), |a, b| {
            full[(idx[a], idx[b])]
        }));
    }
    // X (and θ0) from the pose-space fit; the camera and the plane from the images.
    let xz = &hand_eye.cov;
    let theta0 = kin
        .filter(|k| k.index.is_none())
        .and_then(|k| Some((&k.cov_deg2, k.hand_eye_cross_deg.as_ref()?)));
    let len = THETA_LEN + if theta0.is_some() { 6 } else { 0 };
    let mut s = DMatrix::zeros(len, len);
    let from: Vec<usize> = (0..8).chain(plane_index..plane_index + 3).collect();
    let to: Vec<usize> = (0..8).chain(14..17).collect();
    for (a, &fa) in from.iter().enumerate() {
        for (b, &fb) in from.iter().enumerate() {
            s[(to[a], to[b])] = full[(fa, fb)];
        }
    }
    s.view_mut((8, 8), (6, 6))
        .copy_from(&xz.view((0, 0), (6, 6)));
    if let Some((c, cross)) = theta0 {
        let t0 = THETA_LEN;
        s.view_mut((t0, t0), (6, 6)).copy_from(c);
        s.view_mut((8, t0), (6, 6)).copy_from(cross);
        s.view_mut((t0, 8), (6, 6)).copy_from(&cross.transpose());
    }
    Some(s)
}

/// `G_c = ∂(centre, radius)/∂c` (4 × 6, per degree) for the θ0 corrections: a kept point
/// moves by `∂p/∂c_j = −(π/180)·ω_j × (p − o_j)` (θ = reading − θ0) with its frame's joint
/// axes. `None` when a frame has no joint readings.
pub(super) fn theta0_response(scan: &Scan) -> Option<DMatrix<f64>> {
    let mut at: Vec<(Point3<f64>, usize)> = Vec::new();
    for (f, frame) in scan.points.iter().enumerate() {
        at.extend(frame.base_mm.iter().map(|&p| (p, f)));
    }
    let c = scan.sphere.center_mm;
    let kept = &scan.sphere.kept;
    let mut normals = Vec::with_capacity(kept.len());
    let mut dr = DMatrix::zeros(kept.len(), 6);
    for (row, &k) in kept.iter().enumerate() {
        let (p, f) = *at.get(k)?;
        let axes = scan.points[f].joint_axes?;
        let n = (p - c).normalize();
        let jac = point_jacobian(&axes, &p.coords);
        for j in 0..6 {
            dr[(row, j)] = -n.dot(&jac.column(j));
        }
        normals.push(n);
    }
    Some(response(&normals, &dr)?.0)
}
