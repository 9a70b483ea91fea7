//! Plane-to-image homographies (normalised DLT) and null vectors.

use nalgebra::{DMatrix, DVector, Matrix3, Vector2, Vector3};

/// The unit vector `x` minimising `|A·x|`: the right singular vector of the smallest singular
/// value, and the ratio of the smallest to the second-smallest singular value (near 0 for a
/// well-determined null space, near 1 for a degenerate one).
// `svd(false, true)` always returns Vᵀ: the expect cannot fire.
#[allow(clippy::expect_used)]
pub fn null_vector(a: &DMatrix<f64>) -> (DVector<f64>, f64) {
    let n = a.ncols();
    let a = if a.nrows() < n {
        let mut p = DMatrix::zeros(n, n);
        p.view_mut((0, 0), (a.nrows(), n)).copy_from(a);
        p
    } else {
        a.clone()
    };
    let svd = a.svd(false, true);
    let vt = svd.v_t.expect("requested V");
    let s = &svd.singular_values;
    let mut order: Vec<usize> = (0..s.len()).collect();
    order.sort_by(|&i, &j| s[i].total_cmp(&s[j]));
    let ratio = if order.len() > 1 {
        s[order[0]] / s[order[1]].max(f64::MIN_POSITIVE)
    } else {
        0.0
    };
    (vt.row(order[0]).transpose(), ratio)
}

/// Similarity that moves points to zero mean and mean distance √2 (Hartley normalisation).
fn normaliser(p: &[Vector2<f64>]) -> Matrix3<f64> {
    let n = p.len() as f64;
    let mean = p.iter().sum::<Vector2<f64>>() / n;
    let d = p.iter().map(|q| (q - mean).norm()).sum::<f64>() / n;
    let s = if d > 0.0 { 2f64.sqrt() / d } else { 1.0 };
    Matrix3::new(s, 0.0, -s * mean.x, 0.0, s, -s * mean.y, 0.0, 0.0, 1.0)
}

/// The homography `H` with `dst ~ H·src` from four or more correspondences, by the normalised
/// direct linear transform; scaled so that `H[(2,2)]` is positive and `|H| = 1` (Frobenius).
/// `None` if the points are degenerate (fewer than four, or collinear).
pub fn homography(src: &[Vector2<f64>], dst: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    if src.len() < 4 || src.len() != dst.len() || collinear(src) || collinear(dst) {
        return None;
    }
    let ts = normaliser(src);
    let td = normaliser(dst);
    let mut a = DMatrix::zeros(2 * src.len(), 9);
    for (k, (s, d)) in src.iter().zip(dst).enumerate() {
        let s = ts * Vector3::new(s.x, s.y, 1.0);
        let d = td * Vector3::new(d.x, d.y, 1.0);
        let (x, y, w) = (s.x, s.y, s.z);
        let (u, v, q) = (d.x, d.y, d.z);
        let r0 = [0.0, 0.0, 0.0, -q * x, -q * y, -q * w, v * x, v * y, v * w];
        let r1 = [q * x, q * y, q * w, 0.0, 0.0, 0.0, -u * x, -u * y, -u * w];
        for c in 0..9 {
            a[(2 * k, c)] = r0[c];
            a[(2 * k + 1, c)] = r1[c];
        }
    }
    let (h, ratio) = null_vector(&a);
    if !(ratio < 0.5) || h.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let hn = Matrix3::from_row_slice(h.as_slice());
    let h = td.try_inverse()? * hn * ts;
    let scale = h.norm();
    if scale == 0.0 {
        return None;
    }
    let h = h / scale;
    Some(if h[(2, 2)] < 0.0 { -h } else { h })
}

/// True when the points lie (nearly) on one line: the spread across the best line is below
/// 1e-6 of the spread along it.
pub fn collinear(p: &[Vector2<f64>]) -> bool {
    let n = p.len() as f64;
    let mean = p.iter().sum::<Vector2<f64>>() / n;
    let cov = p
        .iter()
        .map(|q| (q - mean) * (q - mean).transpose())
        .sum::<nalgebra::Matrix2<f64>>();
    let e = cov.symmetric_eigenvalues();
    let (lo, hi) = (e.min(), e.max());
    !(hi > 0.0) || lo < 1e-12 * hi
}

/// Applies a homography to a point.
pub fn apply(h: &Matrix3<f64>, p: Vector2<f64>) -> Vector2<f64> {
    let q = h * Vector3::new(p.x, p.y, 1.0);
    Vector2::new(q.x / q.z, q.y / q.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_homography() {
        let h = Matrix3::new(1.2, 0.1, 30.0, -0.05, 0.9, 12.0, 1e-4, -2e-4, 1.0);
        let src: Vec<Vector2<f64>> = (0..20)
            .map(|k| Vector2::new((k % 5) as f64 * 10.0, (k / 5) as f64 * 10.0))
            .collect();
        let dst: Vec<Vector2<f64>> = src.iter().map(|&p| apply(&h, p)).collect();
        let est = homography(&src, &dst).expect("non-degenerate");
        for (s, d) in src.iter().zip(&dst) {
            // Exact data: 1e-9 px is double precision after normalisation.
            assert!((apply(&est, *s) - d).norm() < 1e-9);
        }
        let line: Vec<Vector2<f64>> = (0..6)
            .map(|k| Vector2::new(k as f64, 2.0 * k as f64))
            .collect();
        assert!(homography(&line, &line).is_none(), "collinear points");
    }
}
