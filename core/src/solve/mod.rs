//! The solvers the stages share: Levenberg–Marquardt over residual blocks ([`lm`]),
//! homographies, the parameter layouts of cameras and
//! rigid transforms ([`params`]), one view's board pose ([`pose`]), the joint problem of
//! camera, X, Z, laser plane and θ0 ([`joint`]), and the pose-space θ0 fit
//! ([`kinematics_fit`]); and robust order statistics.

use std::cell::Cell;

pub mod homography;
pub mod joint;
pub mod kinematics_fit;
pub mod lm;
pub mod params;
pub mod pose;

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
    let n = v.len();
    if k >= n {
        return None;
    }
    // Whole grey levels or their differences (a scan frame's noise, a board image's levels):
    // counted, not moved, at any rank.
    if n >= TAIL_MIN_LEN
        && let Some(x) = counted_order_statistic(v, k)
    {
        return Some(x);
    }
    // A percentile near either end (the detectors' 1%, 99% and 99.95%) of many values of any
    // kind: the few values beyond it, kept in a heap.
    let beyond = k.min(n - 1 - k);
    if n >= TAIL_MIN_LEN && beyond <= n / TAIL_FRACTION {
        return Some(tail_order_statistic(v, k));
    }
    // Many values of any kind (a difference of floats): bracketed from a sample first.
    if n >= TAIL_MIN_LEN
        && let Some(x) = bracketed_order_statistic(v, k)
    {
        return Some(x);
    }
    if n <= SMALL_LEN {
        return Some(small_order_statistic(v, k));
    }
    let (_, x, _) = v.select_nth_unstable_by(k, f64::total_cmp);
    Some(*x)
}

/// [`order_statistic`] sorts up to this many values' keys on the stack.
const SMALL_LEN: usize = 32;

/// The `k`-th smallest of at most [`SMALL_LEN`] values: their `total_cmp` keys sorted as
/// integers, on the stack. For a dozen values (a scan profile's neighbours' variances, one
/// median a profile, 69 000 a session) that took 92–116 ns a median in a micro-benchmark,
/// against 136–167 ns for a selection by `total_cmp` in a vector of its own: an integer
/// comparison is one instruction where `total_cmp` derives both keys first. The keys are
/// `total_cmp`'s order, so the value is the selection's to the bit.
fn small_order_statistic(v: &[f64], k: usize) -> f64 {
    let mut keys = [0i64; SMALL_LEN];
    let keys = &mut keys[..v.len()];
    for (key, &x) in keys.iter_mut().zip(v) {
        *key = total_key(x);
    }
    keys.sort_unstable();
    from_total_key(keys[k])
}

/// The `k`-th smallest of `v` from a bracket (Floyd and Rivest's idea): the keys of an evenly
/// spaced sample of √n values, sorted, give two bounds that rank `k` lies between with a
/// margin of 3 standard deviations of the sample's rank; one pass counts the values below the
/// lower bound and gathers those inside (a few percent), and a selection among those gives the
/// answer. `None` when rank `k` falls outside the bracket after all (then the caller selects
/// among all values). Keys are `total_cmp`'s order, so the result is its selection's, to the
/// bit.
fn bracketed_order_statistic(v: &[f64], k: usize) -> Option<f64> {
    let n = v.len();
    let m = (n as f64).sqrt() as usize;
    let every = n / m;
    let mut sample: Vec<i64> = v.iter().step_by(every).map(|&x| total_key(x)).collect();
    sample.sort_unstable();
    let m = sample.len();
    // The rank of the k-th value among the sample's, and 3 sd of it (binomial).
    let at = k as f64 / n as f64 * m as f64;
    let p = k as f64 / n as f64;
    let margin = 3.0 * (m as f64 * p * (1.0 - p)).sqrt() + 2.0;
    // Near an end the bracket is open on that side.
    let lo = if at - margin >= 1.0 {
        sample[(at - margin) as usize]
    } else {
        i64::MIN
    };
    let hi = if at + margin < (m - 1) as f64 {
        sample[(at + margin) as usize]
    } else {
        i64::MAX
    };
    // One pass: the count below the bracket and the values inside it, in order. Which side
    // of the bounds a value falls is a coin toss near them, so the pass does not branch on it:
    // each run of 64 values is written to a buffer as it comes, a value's slot kept (the
    // count moved past it) only when it is inside, and the kept ones appended.
    const RUN: usize = 64;
    let mut below = 0usize;
    let mut inside: Vec<f64> = Vec::with_capacity(4 * (margin as usize + 1) * every);
    let mut kept = [0.0f64; RUN];
    for run in v.chunks(RUN) {
        let mut n_kept = 0usize;
        for &x in run {
            let q = total_key(x);
            below += usize::from(q < lo);
            // At most the values before this one were kept: the slot is in the buffer.
            kept[n_kept] = x;
            n_kept += usize::from((q >= lo) & (q <= hi));
        }
        inside.extend_from_slice(&kept[..n_kept]);
    }
    if k < below || k - below >= inside.len() {
        return None;
    }
    let (_, x, _) = inside.select_nth_unstable_by(k - below, f64::total_cmp);
    Some(*x)
}

/// The `k`-th smallest of `v` by counting, when every value is a whole number from +0 to
/// below 2¹⁶ and the counts are no more than the values: one pass checks that (stopping at the
/// first block that fails), a second counts each value's occurrences, and the counts' running
/// sum passes `k` at the answer. `None` where the values are not such numbers. A whole number
/// of `f64` has one bit pattern (−0 is refused), so the result is the selection's to the bit.
///
/// A value `x` is read through `x + 2⁵²`, whose low mantissa bits are `x` itself when `x` is a
/// whole number below 2⁵²: additions and bit operations that vectorise, where a float-to-integer
/// conversion is a dozen instructions of range checks.
fn counted_order_statistic(v: &[f64], k: usize) -> Option<f64> {
    const BLOCK: usize = 1024;
    const BINS: u64 = 1 << 16;
    const SHIFT: f64 = 4_503_599_627_370_496.0; // 2⁵²
    let shift_bits = SHIFT.to_bits();
    // The bits of `x + 2⁵²` less those of 2⁵²: `x` for a whole number in [+0, 2⁵²); a
    // negative number or −0 lands below 2⁵² (a smaller exponent) and a number beyond on a
    // larger one, both far outside the bins; infinities and NaNs likewise.
    let key = |x: f64| (x + SHIFT).to_bits().wrapping_sub(shift_bits);
    // Every key or'ed together: no key beyond it, and below twice the largest.
    let mut keys = 0u64;
    for block in v.chunks(BLOCK) {
        // Zero unless some value is not a whole number: `x + 2⁵² − 2⁵²` is `x` rounded to one.
        let mut fraction = 0u64;
        for &x in block {
            fraction |= ((x + SHIFT) - SHIFT).to_bits() ^ x.to_bits();
            keys |= key(x);
        }
        if fraction != 0 || keys >= BINS {
            return None;
        }
    }
    let bins = usize::try_from(keys).ok()? + 1;
    if bins > v.len() {
        return None;
    }
    // Four counts a value, one for each of four consecutive positions: where values repeat (a
    // frame's noise differences are mostly a few small numbers) each increment of a single
    // count would wait for the one before it on the same memory.
    let mut counts = vec![[0u32; 4]; bins];
    let mut count = |lane: usize, x: f64| {
        if let Some(c) = usize::try_from(key(x)).ok().and_then(|i| counts.get_mut(i)) {
            c[lane] += 1;
        }
    };
    let mut quads = v.chunks_exact(4);
    for quad in &mut quads {
        for (lane, &x) in quad.iter().enumerate() {
            count(lane, x);
        }
    }
    for &x in quads.remainder() {
        count(0, x);
    }
    let mut below = 0usize;
    for (value, c) in counts.iter().enumerate() {
        below += c.iter().map(|&n| n as usize).sum::<usize>();
        if below > k {
            return Some(value as f64);
        }
    }
    None
}

/// [`order_statistic`] keeps the values beyond a percentile in a heap from this many values on…
const TAIL_MIN_LEN: usize = 4096;
/// …when they are at most this fraction of them (1/64: 1.6%).
const TAIL_FRACTION: usize = 64;

/// Sorts `v` in `f64::total_cmp`'s order: its keys as integers ([`total_key`]), sorted
/// unstably, and back. Values equal under `total_cmp` are equal bits, so the result is a
/// stable sort's by `total_cmp` to the bit, where comparing keys is one instruction and
/// `total_cmp` derives both first (a circle's ring of a few hundred levels, 500 a session).
pub fn sort_total(v: &mut [f64]) {
    let mut keys: Vec<i64> = v.iter().map(|&x| total_key(x)).collect();
    keys.sort_unstable();
    for (x, k) in v.iter_mut().zip(keys) {
        *x = from_total_key(k);
    }
}

/// `f64::total_cmp`'s order as integers: the bits, with all but the sign flipped for negative
/// values ([`from_total_key`] undoes it).
#[inline]
fn total_key(x: f64) -> i64 {
    flip_negative(x.to_bits() as i64)
}

/// The value whose [`total_key`] is `key`.
#[inline]
fn from_total_key(key: i64) -> f64 {
    f64::from_bits(flip_negative(key) as u64)
}

/// All bits but the sign flipped when the sign is set: its own inverse.
#[inline]
fn flip_negative(x: i64) -> i64 {
    x ^ (((x >> 63) as u64) >> 1) as i64
}

/// The `k`-th smallest of `v` by a heap of the `t + 1` values at the near end, `t` = the
/// number of values beyond rank `k` on that side. A value enters only when it beats the heap's
/// worst, which a few thousand values out of hundreds of thousands do; one comparison for the
/// rest, where a selection moves every value several times. Values equal under
/// `f64::total_cmp` are equal bits, so the result is the selection's to the bit.
fn tail_order_statistic(v: &[f64], k: usize) -> f64 {
    use std::collections::BinaryHeap;
    let n = v.len();
    // Keys oriented so that the heap (a max-heap) holds the smallest keys: for the lower
    // tail the keys themselves, for the upper tail their negation (bitwise not keeps the
    // order reversed without overflow).
    let upper = k > n - 1 - k;
    let orient = |x: f64| {
        let key = total_key(x);
        if upper { !key } else { key }
    };
    let keep = if upper { n - k } else { k + 1 };
    let mut heap: BinaryHeap<i64> = v[..keep].iter().map(|&x| orient(x)).collect();
    let mut worst = heap.peek().copied().unwrap_or(i64::MAX);
    let value = |worst: i64| from_total_key(if upper { !worst } else { worst });
    // The heap's worst as a value: a run of values all beyond it in the float order (above it
    // for the lower tail, below for the upper) has keys all beyond its key, and none would
    // enter. That test is a comparison a value, which vectorises; it fails on a NaN bound or
    // value and on ±0 against ∓0, and such a run is read key by key.
    let mut bound = value(worst);
    for run in v[keep..].chunks(32) {
        let beyond = if upper {
            run.iter().fold(true, |all, &x| all & (x < bound))
        } else {
            run.iter().fold(true, |all, &x| all & (x > bound))
        };
        if beyond {
            continue;
        }
        for &x in run {
            let key = orient(x);
            if key < worst {
                heap.pop();
                heap.push(key);
                worst = heap.peek().copied().unwrap_or(i64::MAX);
                bound = value(worst);
            }
        }
    }
    value(worst)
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

/// Whether two runs of values are the same values, bit for bit (a memo's or a cache's test:
/// `==` would take −0 for 0 and refuse NaN).
pub(crate) fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(a, b)| a.to_bits() == b.to_bits())
}

/// A small deterministic generator (xorshift64): the next value on each call, the same on
/// every machine. For tests and test data; not for anything a result depends on.
pub fn xorshift(seed: u64) -> impl FnMut() -> u64 {
    let mut state = seed;
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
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

    /// Data that selections get wrong: noise of both signs, few distinct values (ties),
    /// sorted and reversed runs, constant data, noise with ±0, infinities and NaNs of both
    /// signs, and ±0 at one end.
    fn hard_cases(n: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut next = xorshift(seed);
        let noise: Vec<f64> = (0..n)
            .map(|_| (next() % 1_000_000) as f64 / 7.0 - 5e4)
            .collect();
        let levels: Vec<f64> = (0..n).map(|_| (next() % 5) as f64).collect();
        let sorted: Vec<f64> = (0..n).map(|k| k as f64).collect();
        let reversed: Vec<f64> = sorted.iter().rev().copied().collect();
        let constant = vec![3.5; n];
        let mut special = noise.clone();
        for (k, x) in special.iter_mut().enumerate().step_by(97) {
            *x = [
                0.0,
                -0.0,
                f64::NAN,
                -f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ][k % 6];
        }
        // ±0 mixed at the low end, 2% of the values: −0 sorts below +0.
        let zeros: Vec<f64> = (0..n)
            .map(|k| match k % 100 {
                0 => 0.0,
                1 => -0.0,
                _ => 1.0 + (next() % 1000) as f64,
            })
            .collect();
        vec![noise, levels, sorted, reversed, constant, special, zeros]
    }

    #[test]
    fn tail_percentiles_are_the_selected_value() {
        // Long enough for the heap: both tails at and inside the 1/64 limit, of noise, of few
        // distinct values (ties), of sorted and reversed runs (every value enters the heap),
        // of constant data, with ±0, infinities and NaNs of both signs: to the bit what a
        // full selection gives.
        let n = 20_000;
        let cases = hard_cases(n, 5);
        let limit = n / TAIL_FRACTION;
        for data in &cases {
            for k in [0, 1, 57, limit, n - 1 - limit, n - 58, n - 2, n - 1] {
                let want = *data.clone().select_nth_unstable_by(k, f64::total_cmp).1;
                let got = order_statistic(&mut data.clone(), k).expect("k in range");
                assert_eq!(got.to_bits(), want.to_bits(), "k {k}");
                assert_eq!(
                    tail_order_statistic(data, k).to_bits(),
                    want.to_bits(),
                    "k {k}"
                );
            }
        }
        for x in [
            0.0,
            -0.0,
            1.5,
            -1.5,
            f64::MAX,
            f64::MIN,
            f64::NAN,
            -f64::NAN,
        ] {
            assert_eq!(from_total_key(total_key(x)).to_bits(), x.to_bits());
        }
    }

    #[test]
    fn counted_percentiles_are_the_selected_value() {
        // Whole numbers (grey levels, their differences): counted, to the bit what a full
        // selection gives; anything else (a fraction, −0, a NaN, a negative or too large a
        // value, in the first block or the last) refused by the count and still selected.
        let mut next = xorshift(11);
        // Not a multiple of the four counts a value: the last value is counted on its own.
        let n = 9_001;
        let levels: Vec<f64> = (0..n).map(|_| (next() % 256) as f64).collect();
        let few: Vec<f64> = (0..n).map(|_| (next() % 3) as f64).collect();
        let wide: Vec<f64> = (0..n).map(|_| (next() % (n as u64 / 2)) as f64).collect();
        for data in [&levels, &few, &wide] {
            for k in [0, 200, n / 4, n / 2, n - 201, n - 1] {
                let want = *data.clone().select_nth_unstable_by(k, f64::total_cmp).1;
                let got = counted_order_statistic(data, k).expect("whole numbers");
                assert_eq!(got.to_bits(), want.to_bits(), "k {k}");
                let got = order_statistic(&mut data.clone(), k).expect("k in range");
                assert_eq!(got.to_bits(), want.to_bits(), "k {k}");
            }
        }
        for bad in [
            0.5,
            -0.0,
            f64::NAN,
            -f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -1.0,
            65_536.0,
            (n + 1) as f64,
            4_503_599_627_370_497.0,
            1e300,
        ] {
            for at in [3, n - 2] {
                let mut data = levels.clone();
                data[at] = bad;
                assert_eq!(counted_order_statistic(&data, n / 2), None, "{bad} at {at}");
                let want = *data.clone().select_nth_unstable_by(n / 2, f64::total_cmp).1;
                let got = order_statistic(&mut data, n / 2).expect("k in range");
                assert_eq!(got.to_bits(), want.to_bits(), "{bad} at {at}");
            }
        }
    }

    /// `n` values for the order tests: a third of them the awkward ones (±0, NaNs of both
    /// signs, infinities, a subnormal, ties at ±1.5 and 2), the rest multiples of 0.37 with
    /// ties.
    fn awkward(next: &mut impl FnMut() -> u64, n: usize) -> Vec<f64> {
        let pool = [
            0.0,
            -0.0,
            1.5,
            -1.5,
            2.0,
            f64::NAN,
            -f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e-310,
        ];
        (0..n)
            .map(|_| match next() % 3 {
                0 => pool[(next() % pool.len() as u64) as usize],
                _ => (next() % 1000) as f64 * 0.37 - 150.0,
            })
            .collect()
    }

    #[test]
    fn small_selection_is_the_selected_value() {
        // Every rank of every length up to the sorted keys' limit, on values with ties, ±0,
        // NaNs of both signs and infinities: to the bit what a full selection gives.
        let mut next = xorshift(43);
        for n in 1..=SMALL_LEN {
            for _ in 0..20 {
                let data = awkward(&mut next, n);
                for k in 0..n {
                    let want = *data.clone().select_nth_unstable_by(k, f64::total_cmp).1;
                    let got = order_statistic(&mut data.clone(), k).expect("k in range");
                    assert_eq!(got.to_bits(), want.to_bits(), "n {n}, k {k}");
                }
            }
        }
    }

    #[test]
    fn sort_by_keys_is_the_stable_sort_to_the_bit() {
        // Ties, ±0, NaNs of both signs, infinities and subnormals, lengths 0 to 700.
        let mut next = xorshift(47);
        for n in [0, 1, 2, 3, 17, 64, 367, 700] {
            let data = awkward(&mut next, n);
            let mut want = data.clone();
            want.sort_by(f64::total_cmp);
            let mut got = data;
            sort_total(&mut got);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "n {n}");
        }
    }

    #[test]
    fn bracketed_selection_is_the_selected_value() {
        // The hard cases (sorted and reversed runs: the sample's even spacing meets the data's
        // order) and a narrow cluster with far outliers: where the bracket holds rank k, to
        // the bit what a full selection gives; `order_statistic` always.
        let n = 30_011;
        let mut cases = hard_cases(n, 31);
        let mut next = xorshift(37);
        cases.push(
            (0..n)
                .map(|k| match k % 1000 {
                    0 => 1e300,
                    1 => -1e-300,
                    _ => 1.0 + (next() % 1_000_000) as f64 * 1e-15,
                })
                .collect(),
        );
        let mut bracketed = 0;
        for data in &cases {
            for k in [0, 500, n / 3, n / 2, n - 501, n - 1] {
                let want = *data.clone().select_nth_unstable_by(k, f64::total_cmp).1;
                let got = order_statistic(&mut data.clone(), k).expect("k in range");
                assert_eq!(got.to_bits(), want.to_bits(), "k {k}");
                if let Some(got) = bracketed_order_statistic(data, k) {
                    assert_eq!(got.to_bits(), want.to_bits(), "k {k}");
                    bracketed += 1;
                }
            }
        }
        // The bracket holds the rank nearly always: the test exercises it, not the fallback.
        let tried = cases.len() * 6;
        assert!(bracketed + 4 >= tried, "{bracketed} of {tried} bracketed");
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
