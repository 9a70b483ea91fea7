//! Numerical tools shared by the stages: the least-squares solver, homographies, and the
//! parameter layouts the solvers use for cameras and rigid transforms.

pub mod homography;
pub mod lm;
pub mod params;

/// Robust sigma of residuals: 1.4826 × their median absolute value (the standard deviation,
/// for Gaussian residuals, that outliers do not inflate); 0 for none.
pub fn robust_sigma(r: &[f64]) -> f64 {
    let mut a: Vec<f64> = r.iter().map(|x| x.abs()).collect();
    a.sort_by(f64::total_cmp);
    1.4826 * a.get(a.len() / 2).copied().unwrap_or(0.0)
}
