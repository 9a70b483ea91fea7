//! Numerical tools shared by the stages: the least-squares solver, homographies, and the
//! parameter layouts the solvers use for cameras and rigid transforms.

use std::cell::Cell;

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

/// A memo for what every block of a group computes from the same `N` parameters (a view's
/// pose from X, Z and θ0): the value at a base point, and at each one-parameter perturbation
/// of it. A finite-difference Jacobian evaluates the group's blocks at the base and at the same
/// `N` perturbations, so each is computed once per linearisation instead of once per block.
/// Any other point (a solver's trial step) goes to a last-value slot, which becomes the base
/// when it is used again.
#[derive(Debug)]
pub struct PerturbationMemo<const N: usize, V: Copy> {
    base: Cell<Option<([f64; N], V)>>,
    last: Cell<Option<([f64; N], V)>>,
    /// Per parameter: its perturbed value and the value there (relative to `base`).
    single: [Cell<Option<(f64, V)>>; N],
}

impl<const N: usize, V: Copy> Default for PerturbationMemo<N, V> {
    fn default() -> Self {
        Self {
            base: Cell::new(None),
            last: Cell::new(None),
            single: std::array::from_fn(|_| Cell::new(None)),
        }
    }
}

impl<const N: usize, V: Copy> PerturbationMemo<N, V> {
    /// The value at `key`, computed by `f` on a miss.
    pub fn get(&self, key: &[f64; N], f: impl FnOnce() -> V) -> V {
        if let Some((base, v)) = self.base.get() {
            let mut differs = (0..N).filter(|&i| base[i].to_bits() != key[i].to_bits());
            match (differs.next(), differs.next()) {
                (None, _) => return v,
                (Some(i), None) => {
                    if let Some((x, v)) = self.single[i].get()
                        && x.to_bits() == key[i].to_bits()
                    {
                        return v;
                    }
                    let v = f();
                    self.single[i].set(Some((key[i], v)));
                    return v;
                }
                _ => {}
            }
        }
        if let Some((k, v)) = self.last.get()
            && k.iter().zip(key).all(|(a, b)| a.to_bits() == b.to_bits())
        {
            // Used twice: the solver's new iterate.
            self.base.set(Some((k, v)));
            self.last.set(None);
            for s in &self.single {
                s.set(None);
            }
            return v;
        }
        let v = f();
        if self.base.get().is_none() {
            self.base.set(Some((*key, v)));
        } else {
            self.last.set(Some((*key, v)));
        }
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

    /// What a finite-difference Jacobian does to a group's memo: the base, then one parameter
    /// perturbed at a time, over several blocks; then a trial step, taken.
    #[test]
    fn perturbation_memo_computes_each_point_once() {
        let memo: PerturbationMemo<3, f64> = PerturbationMemo::default();
        let calls = Cell::new(0);
        let f = |x: &[f64; 3]| {
            calls.set(calls.get() + 1);
            x[0] + 10.0 * x[1] + 100.0 * x[2]
        };
        let base = [1.0, 2.0, 3.0];
        for _block in 0..5 {
            assert_eq!(memo.get(&base, || f(&base)), 321.0);
            for i in 0..3 {
                let mut p = base;
                p[i] += 1e-6;
                assert_eq!(memo.get(&p, || f(&p)), f(&p));
            }
        }
        // 1 base + 3 perturbations computed by the memo; the asserts' own 15 calls.
        assert_eq!(calls.get(), 4 + 15);
        // A trial step (two parameters move): computed, not the base until used again.
        let trial = [1.5, 2.5, 3.0];
        calls.set(0);
        assert_eq!(memo.get(&trial, || f(&trial)), 276.5 + 50.0);
        assert_eq!(memo.get(&base, || f(&base)), 321.0);
        assert_eq!(memo.get(&trial, || f(&trial)), 326.5);
        assert_eq!(calls.get(), 1);
        // Now the base: its perturbations are new.
        let mut p = trial;
        p[2] += 1e-6;
        assert_eq!(memo.get(&p, || f(&p)), f(&p));
        assert_eq!(calls.get(), 3);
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
