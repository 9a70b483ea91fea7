//! Numerical tools shared by the stages: the least-squares solver, homographies, and the
//! parameter layouts the solvers use for cameras and rigid transforms.

use std::cell::Cell;

pub mod dual;
pub mod homography;
pub mod lm;
pub mod params;

/// Robust sigma of residuals: 1.4826 × their median absolute value (the standard deviation,
/// for Gaussian residuals, that outliers do not inflate); 0 for none.
pub fn robust_sigma(r: &[f64]) -> f64 {
    let mut a: Vec<f64> = r.iter().map(|x| x.abs()).collect();
    let k = a.len() / 2;
    1.4826 * order_statistic(&mut a, k).unwrap_or(0.0)
}

/// The `k`-th smallest value (0-based; NaN sorts last), what `v` sorted would hold at `k`, in
/// linear time (the detectors take medians and percentiles of whole images); `None` when
/// `k` is out of range. `v` is left partly reordered.
pub fn order_statistic(v: &mut [f64], k: usize) -> Option<f64> {
    if k >= v.len() {
        return None;
    }
    let (_, x, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    Some(*x)
}

/// A two-entry memo for what a residual computes from a few parameters (a view's pose from X
/// and Z, a pixel's ray from the camera). A finite-difference Jacobian perturbs one parameter
/// at a time, so most of a block's evaluations share those few parameters' base values: the
/// base lives in slot 0, the latest other value in slot 1, and a value used twice from slot 1
/// becomes the base (a new iterate of the solver).
#[derive(Debug, Default)]
pub struct Memo2<K: Copy + PartialEq, V: Copy>([Cell<Option<(K, V)>>; 2]);

impl<K: Copy + PartialEq, V: Copy> Memo2<K, V> {
    /// The value at `key`, computed by `f` on a miss; `f` is given the base value, a start for
    /// an iterative computation.
    pub fn get(&self, key: K, f: impl FnOnce(Option<V>) -> V) -> V {
        let [base, last] = &self.0;
        if let Some((k, v)) = base.get()
            && k == key
        {
            return v;
        }
        if let Some((k, v)) = last.get()
            && k == key
        {
            base.swap(last);
            return v;
        }
        let v = f(base.get().map(|(_, v)| v));
        last.set(Some((key, v)));
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn order_statistic_is_the_sorted_value() {
        let v: Vec<f64> = (0..101).map(|k| ((k * 37) % 101) as f64).collect();
        for k in [0, 1, 50, 99, 100] {
            assert_eq!(order_statistic(&mut v.clone(), k), Some(k as f64));
        }
        assert_eq!(order_statistic(&mut [], 0), None);
        assert_eq!(
            order_statistic(&mut [1.0, f64::NAN, 0.0], 2).map(f64::is_nan),
            Some(true)
        );
    }

    #[test]
    fn memo2_keeps_the_value_used_most() {
        let memo: Memo2<u32, u32> = Memo2::default();
        let calls = Cell::new(0);
        let f = |k: u32| {
            calls.set(calls.get() + 1);
            k * 2
        };
        assert_eq!(memo.get(1, |_| f(1)), 2);
        assert_eq!(memo.get(1, |_| f(1)), 2); // promoted to the base
        for k in 2..6 {
            assert_eq!(memo.get(k, |base| f(k) + base.map_or(100, |_| 0)), k * 2);
            assert_eq!(memo.get(1, |_| f(1)), 2);
        }
        assert_eq!(calls.get(), 5);
    }
}
