//! The detectors, on one parameter's series: nights in time order, `t` in days since the first
//! night, `x` in the parameter's unit. Nothing here knows about tables or stations.
//!
//! - **Noise scale** [`noise_scale`]: night-to-night scatter from the first differences
//!   (median absolute deviation, then an outlier-trimmed RMS), never below the reported
//!   standard deviations: a step or a trend does not inflate it, and a lucky sample cannot make
//!   it smaller than the calibration's own uncertainty.
//! - **Steps** [`steps`]: at every night `k`, the nights before and after it (a window of `w`
//!   each side) are detrended with one Theil–Sen slope common to both sides, and the level
//!   change is the difference of the two sides' medians. Its standard error includes the slope's,
//!   so a slow drift is not taken for a step. Runs of nights over the threshold are one event,
//!   located at the split that minimises the absolute residuals of the two-level fit.
//! - **Trend** [`trend`]: Theil–Sen slope (median of pairwise slopes) and Mann–Kendall's S, both
//!   pooled over the segments between steps, so that a step is not taken for a trend.

use std::f64::consts::PI;

/// -1, 0 or 1 (`f64::signum` gives 1 for 0, which would count ties as increases).
pub fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The median of `v` (NaN when empty). Sorts `v`.
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The median of an iterator's values.
fn median_of(it: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = it.collect();
    median(&mut v)
}

/// 1.4826 × MAD estimates σ for normal data.
const MAD_TO_SIGMA: f64 = 1.482_602_218_505_602;

/// Night-to-night noise σ of `x`, in its unit: from the first differences, robustly, and at
/// least `reported_sd` (the median of the nights' own standard deviations, 0 if none).
pub fn noise_scale(x: &[f64], reported_sd: f64) -> f64 {
    let d: Vec<f64> = x.windows(2).map(|w| w[1] - w[0]).collect();
    if d.len() < 2 {
        return reported_sd;
    }
    let mut dd = d.clone();
    let m = median(&mut dd);
    let mad = MAD_TO_SIGMA * median_of(d.iter().map(|v| (v - m).abs()));
    // Trim what is beyond 4 MADs (a step, an outlier) and take the RMS of the rest: more
    // efficient than the MAD alone, so fewer false alarms from an underestimated noise.
    let kept: Vec<f64> = d
        .iter()
        .copied()
        .filter(|v| (v - m).abs() <= 4.0 * mad.max(f64::MIN_POSITIVE))
        .collect();
    let scatter = if kept.len() >= 2 {
        let mean = kept.iter().sum::<f64>() / kept.len() as f64;
        let var = kept.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (kept.len() - 1) as f64;
        // A difference of two nights has twice a night's variance.
        (var / 2.0).sqrt()
    } else {
        mad / 2f64.sqrt()
    };
    scatter.max(reported_sd)
}

/// The Theil–Sen slope of the pairs within the same segment (`seg[i]` is point i's segment),
/// and the least-squares variance factor Σ(t − t̄_segment)² that its standard error scales with.
fn pooled_slope(t: &[f64], x: &[f64], seg: &[usize]) -> Option<(f64, f64)> {
    let mut slopes = Vec::new();
    for i in 0..t.len() {
        for j in i + 1..t.len() {
            if seg[i] == seg[j] && t[j] != t[i] {
                slopes.push((x[j] - x[i]) / (t[j] - t[i]));
            }
        }
    }
    if slopes.is_empty() {
        return None;
    }
    let mut sxx = 0.0;
    let mut ids: Vec<usize> = seg.to_vec();
    ids.dedup();
    for s in ids {
        let ts: Vec<f64> = (0..t.len())
            .filter(|&i| seg[i] == s)
            .map(|i| t[i])
            .collect();
        let mean = ts.iter().sum::<f64>() / ts.len() as f64;
        sxx += ts.iter().map(|v| (v - mean).powi(2)).sum::<f64>();
    }
    Some((median(&mut slopes), sxx))
}

/// The step detector's settings (`drift.step` of the config).
#[derive(Debug, Clone, Copy)]
pub struct StepSpec {
    pub window: usize,
    pub min_nights: usize,
    pub threshold: f64,
}

/// A level change that starts at night `index`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub index: usize,
    /// After minus before, in the parameter's unit.
    pub magnitude: f64,
    /// `magnitude` over its standard error.
    pub z: f64,
}

/// The level change at split `k` (nights `lo..k` against `k..hi`): (change, its standard
/// error, sum of absolute residuals of the two-level fit).
fn split(
    t: &[f64],
    x: &[f64],
    lo: usize,
    k: usize,
    hi: usize,
    sigma: f64,
) -> Option<(f64, f64, f64)> {
    let (t, x) = (&t[lo..hi], &x[lo..hi]);
    let k = k - lo;
    let seg: Vec<usize> = (0..t.len()).map(|i| usize::from(i >= k)).collect();
    let (b, sxx) = pooled_slope(t, x, &seg)?;
    let r: Vec<f64> = t.iter().zip(x).map(|(t, x)| x - b * t).collect();
    let before = median_of(r[..k].iter().copied());
    let after = median_of(r[k..].iter().copied());
    let (nb, na) = (k as f64, (r.len() - k) as f64);
    let mean_t = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let lever = mean_t(&t[k..]) - mean_t(&t[..k]);
    // A median's variance is π/2 times the mean's; Theil–Sen's slope about 1.1 times OLS's.
    let var_level = sigma * sigma * PI / 2.0 * (1.0 / nb + 1.0 / na);
    let var_slope = if sxx > 0.0 {
        1.1 * sigma * sigma / sxx
    } else {
        0.0
    };
    let se = (var_level + var_slope * lever * lever).sqrt();
    let l1 = r[..k].iter().map(|v| (v - before).abs()).sum::<f64>()
        + r[k..].iter().map(|v| (v - after).abs()).sum::<f64>();
    Some((after - before, se, l1))
}

/// Every step in the series, in time order. `sigma` is the noise scale ([`noise_scale`]).
pub fn steps(t: &[f64], x: &[f64], sigma: f64, spec: StepSpec) -> Vec<Step> {
    let n = x.len();
    let w = spec.window.max(spec.min_nights);
    if n < 2 * spec.min_nights || sigma <= 0.0 || !sigma.is_finite() {
        return Vec::new();
    }
    // z at each candidate split.
    let mut z = vec![0.0; n];
    for (k, zk) in z
        .iter_mut()
        .enumerate()
        .take(n - spec.min_nights + 1)
        .skip(spec.min_nights)
    {
        let (lo, hi) = (k.saturating_sub(w), (k + w).min(n));
        if let Some((c, se, _)) = split(t, x, lo, k, hi, sigma) {
            *zk = c / se;
        }
    }
    // The largest z first: its step is located by the best two-level fit among the splits of
    // its window, and the nights within a window of it are not tried again.
    let mut out = Vec::new();
    while let Some((m, _)) = z
        .iter()
        .copied()
        .enumerate()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .filter(|(_, zm)| zm.abs() >= spec.threshold)
    {
        let (lo, hi) = (m.saturating_sub(w), (m + w).min(n));
        let best = (lo + spec.min_nights.min(m - lo)..=hi.saturating_sub(spec.min_nights).max(m))
            .filter(|&j| j > lo && j < hi)
            .filter_map(|j| split(t, x, lo, j, hi, sigma).map(|(_, _, l1)| (j, l1)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(m, |(j, _)| j);
        let (blo, bhi) = (best.saturating_sub(w), (best + w).min(n));
        if let Some((c, se, _)) = split(t, x, blo, best, bhi, sigma) {
            out.push(Step {
                index: best,
                magnitude: c,
                z: c / se,
            });
        }
        for (k, zk) in z.iter_mut().enumerate() {
            if k + w > best && k < best + w {
                *zk = 0.0;
            }
        }
    }
    out.sort_by_key(|s| s.index);
    out
}

/// A monotonic trend.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trend {
    /// Theil–Sen slope, the parameter's unit per day.
    pub slope_per_day: f64,
    /// The intercept of the first segment at t = 0 (for drawing the fit).
    pub intercept: f64,
    /// Mann–Kendall z: S over its standard deviation, continuity-corrected.
    pub z: f64,
    pub nights: usize,
}

/// The trend of the series with the steps at `steps` (night indices) taken out.
pub fn trend(t: &[f64], x: &[f64], steps: &[usize]) -> Option<Trend> {
    let n = x.len();
    let seg: Vec<usize> = (0..n)
        .map(|i| steps.iter().filter(|&&s| s <= i).count())
        .collect();
    let (slope, _) = pooled_slope(t, x, &seg)?;
    // Mann–Kendall, summed over segments (their S are independent).
    let mut s = 0.0;
    let mut var = 0.0;
    let mut start = 0;
    while start < n {
        let mut end = start;
        while end < n && seg[end] == seg[start] {
            end += 1;
        }
        let m = (end - start) as f64;
        for i in start..end {
            for j in i + 1..end {
                s += sign(x[j] - x[i]) * sign(t[j] - t[i]);
            }
        }
        var += m * (m - 1.0) * (2.0 * m + 5.0) / 18.0;
        start = end;
    }
    let z = if var > 0.0 {
        (s - sign(s)) / var.sqrt()
    } else {
        0.0
    };
    let first = seg.iter().filter(|&&g| g == 0).count();
    let intercept = median_of((0..first).map(|i| x[i] - slope * t[i]));
    Some(Trend {
        slope_per_day: slope,
        intercept,
        z,
        nights: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic N(0, 1) stream (Box–Muller on an LCG): the tests need no rand crate.
    fn normals(seed: u64, n: usize) -> Vec<f64> {
        let mut s = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
        let mut u = || {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| (-2.0 * u().ln()).sqrt() * (2.0 * PI * u()).cos())
            .collect()
    }

    const SPEC: StepSpec = StepSpec {
        window: 5,
        min_nights: 3,
        threshold: 6.0,
    };

    fn days(n: usize) -> Vec<f64> {
        (0..n).map(|i| i as f64).collect()
    }

    #[test]
    fn exact_step_and_exact_trend() {
        let t = days(30);
        // A step of 0.3 on night 15 on top of a slope of 0.01 per day, no noise: the step is
        // found on its night with its size, and the trend with the steps out is the slope.
        let x: Vec<f64> = t
            .iter()
            .map(|&d| 10.0 + 0.01 * d + if d >= 15.0 { 0.3 } else { 0.0 })
            .collect();
        let s = steps(&t, &x, 1e-6, SPEC);
        assert_eq!(s.len(), 1, "{s:?}");
        assert_eq!(s[0].index, 15);
        assert!((s[0].magnitude - 0.3).abs() < 1e-9, "{s:?}");
        let tr = trend(&t, &x, &[15]).expect("trend");
        assert!((tr.slope_per_day - 0.01).abs() < 1e-12, "{tr:?}");
        assert!((tr.intercept - 10.0).abs() < 1e-9, "{tr:?}");
    }

    #[test]
    fn noisy_step_is_located_on_its_night() {
        // A 15 σ step among unit noise, over 20 seeds. The level change's standard error with
        // the common slope on a 5 + 5 window is about 1.4 σ, so z ≈ 11, well over the threshold
        // of 6. Always on its night (misplacing it by one night adds about 15 to the two-level
        // fit's absolute residuals, far beyond the noise), its size within 4 standard errors.
        for seed in 0..20 {
            let t = days(30);
            let e = normals(seed, 30);
            let x: Vec<f64> = (0..30)
                .map(|i| e[i] + if i >= 12 { 15.0 } else { 0.0 })
                .collect();
            let sigma = noise_scale(&x, 0.0);
            assert!((0.6..1.6).contains(&sigma), "seed {seed}: σ {sigma}");
            let s = steps(&t, &x, sigma, SPEC);
            assert_eq!(s.len(), 1, "seed {seed}: {s:?}");
            assert_eq!(s[0].index, 12, "seed {seed}: {s:?}");
            assert!(
                (s[0].magnitude - 15.0).abs() < 4.0 * s[0].magnitude / s[0].z,
                "seed {seed}: {s:?}"
            );
        }
    }

    #[test]
    fn noise_and_slow_drift_give_no_step() {
        // Pure unit noise, and the same with a drift of 0.3 σ a night (9 σ over the series,
        // which a two-sample test without the common slope would call a step): no step on
        // any of 50 seeds; the drift is a trend, the noise is not.
        let t = days(30);
        for seed in 100..150 {
            let e = normals(seed, 30);
            for slope in [0.0, 0.3] {
                let x: Vec<f64> = (0..30).map(|i| e[i] + slope * i as f64).collect();
                let sigma = noise_scale(&x, 0.0);
                assert!(
                    steps(&t, &x, sigma, SPEC).is_empty(),
                    "seed {seed} slope {slope}"
                );
                let tr = trend(&t, &x, &[]).expect("trend");
                if slope > 0.0 {
                    assert!(tr.z > 4.0, "seed {seed}: {tr:?}");
                    // Theil–Sen's sd on 30 nights of unit noise is about 0.02 a night.
                    assert!(
                        (tr.slope_per_day - slope).abs() < 0.1,
                        "seed {seed}: {tr:?}"
                    );
                } else {
                    assert!(tr.z.abs() < 4.0, "seed {seed}: {tr:?}");
                }
            }
        }
    }

    #[test]
    fn a_step_is_not_a_trend() {
        // Once the step is taken out, a flat series with a step has no trend left.
        let t = days(30);
        let e = normals(7, 30);
        let x: Vec<f64> = (0..30)
            .map(|i| e[i] + if i >= 15 { 30.0 } else { 0.0 })
            .collect();
        let with = trend(&t, &x, &[]).expect("trend");
        assert!(with.z > 4.0, "{with:?}");
        let s = steps(&t, &x, noise_scale(&x, 0.0), SPEC);
        let idx: Vec<usize> = s.iter().map(|s| s.index).collect();
        assert_eq!(idx, vec![15]);
        let without = trend(&t, &x, &idx).expect("trend");
        assert!(without.z.abs() < 4.0, "{without:?}");
    }

    #[test]
    fn noise_scale_ignores_steps_and_respects_reported_sd() {
        let e = normals(3, 40);
        let x: Vec<f64> = (0..40)
            .map(|i| 2.0 * e[i] + if i >= 20 { 100.0 } else { 0.0 })
            .collect();
        let s = noise_scale(&x, 0.0);
        assert!((1.4..2.8).contains(&s), "σ {s} (true 2)");
        assert_eq!(noise_scale(&x, 5.0), 5.0);
    }

    #[test]
    fn degenerate_series() {
        // Too short for the detector, constant, or no noise scale: no step, no panic.
        assert!(steps(&days(5), &[1.0; 5], 1.0, SPEC).is_empty());
        assert!(steps(&days(30), &[1.0; 30], 0.0, SPEC).is_empty());
        assert!(steps(&days(30), &[1.0; 30], f64::NAN, SPEC).is_empty());
        assert!(steps(&days(30), &[1.0; 30], 1.0, SPEC).is_empty());
        assert!(trend(&[0.0], &[1.0], &[]).is_none());
        let flat = trend(&days(10), &[2.0; 10], &[]).expect("trend");
        assert_eq!((flat.slope_per_day, flat.z), (0.0, 0.0));
        assert!(median(&mut []).is_nan());
    }
}
