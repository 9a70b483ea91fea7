//! Centres measured along lines that cross a curved or shaded stripe obliquely, corrected from their neighbours.

use super::{percentile, percentile_in};

/// One measured profile: its line, centre along the line, mass and variance (px²) along the
/// line, and its variance across the stripe (along its normal: `var·cos²φ` once the stripe's
/// slope is known, `var` until then).
#[derive(Debug, Clone, Copy)]
pub(super) struct Profile {
    pub(super) line: usize,
    pub(super) centre: f64,
    pub(super) mass: f64,
    pub(super) var: f64,
    pub(super) normal_var: f64,
}

/// Removes the bias of centres measured along lines that cross the stripe obliquely.
///
/// Along a line at angle φ to the stripe's normal (tan φ = c′, the stripe's slope dc/dline),
/// the profile's centroid is off the centre line by `1.5·c″·sin²φ·σ_n²` where the stripe
/// curves (c″ = d²c/dline²; a Gaussian of normal width σ_n, to first order in c″), and by
/// `tan φ·σ_n²·d ln A/dline` where its brightness A changes along it (A from each line's
/// mass, less the change of 1/cos φ): both vanish on straight,
/// uniform or perpendicular stripes, and both are large where the stripe bends round a sphere's
/// limb. c′, c″ and d ln A/dline come from quadratic and linear fits over the neighbouring
/// profiles (±6 lines) of the same run; σ_n² = var·cos²φ from their median profile variance.
/// Profiles steeper than `max_obliquity_deg` are dropped: there the first-order model no
/// longer holds.
pub(super) fn correct_obliquity(profiles: &[Profile], max_obliquity_deg: f64) -> Vec<Profile> {
    let reach = 6usize;
    let max_slope = max_obliquity_deg.to_radians().tan();
    // Pass 1: the local fits. `None`: too few neighbours (kept as measured).
    struct Local {
        slope: f64,
        curv: f64,
        dlna: f64,
        var: f64,
        fit_rms: f64,
    }
    // Each profile's log mass, once: a profile is in up to 13 fits.
    let ln_mass: Vec<f64> = profiles.iter().map(|q| q.mass.max(1e-9).ln()).collect();
    let mut near: Vec<usize> = Vec::with_capacity(2 * reach + 1);
    let mut vars: Vec<f64> = Vec::with_capacity(2 * reach + 1);
    let fits: Vec<Option<Local>> = profiles
        .iter()
        .enumerate()
        .map(|(i, p)| {
            near.clear();
            // Walk both ways while the run continues (consecutive lines, small steps).
            for dir in [-1i64, 1] {
                let mut prev = *p;
                let mut j = i as i64 + dir;
                while j >= 0 && (j as usize) < profiles.len() {
                    let q = profiles[j as usize];
                    if q.line.abs_diff(p.line) > reach
                        || q.line.abs_diff(prev.line) > 2
                        || (q.centre - prev.centre).abs() > 3.0
                    {
                        break;
                    }
                    near.push(j as usize);
                    prev = q;
                    j += dir;
                }
            }
            if near.len() < 4 {
                return None;
            }
            near.push(i);
            let mut ata = nalgebra::Matrix3::<f64>::zeros();
            let mut atb = nalgebra::Vector3::<f64>::zeros();
            let (mut sdd, mut sd, mut sl, mut sdl, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
            vars.clear();
            for &k in &near {
                let q = &profiles[k];
                let d = q.line as f64 - p.line as f64;
                let row = nalgebra::Vector3::new(1.0, d, d * d);
                ata += row * row.transpose();
                atb += row * q.centre;
                let l = ln_mass[k];
                sd += d;
                sdd += d * d;
                sl += l;
                sdl += d * l;
                n += 1.0;
                vars.push(q.var);
            }
            let coef = ata.try_inverse()? * atb;
            let fit_rms = (near
                .iter()
                .map(|&k| {
                    let q = &profiles[k];
                    let d = q.line as f64 - p.line as f64;
                    (q.centre - coef[0] - coef[1] * d - coef[2] * d * d).powi(2)
                })
                .sum::<f64>()
                / n)
                .sqrt();
            let (slope, curv) = (coef[1], 2.0 * coef[2]);
            // A line's mass is A·σ_n·√(2π)/cos φ: take out the change of cos φ along it.
            let dlna =
                (n * sdl - sd * sl) / (n * sdd - sd * sd) - slope * curv / (1.0 + slope * slope);
            Some(Local {
                slope,
                curv,
                dlna,
                var: percentile_in(&mut vars, 0.5),
                fit_rms,
            })
        })
        .collect();
    // A fit much rougher than the typical one straddles a kink (where the stripe leaves the
    // sphere for the table): there the model does not hold and the centre is dropped.
    let typical = percentile(fits.iter().flatten().map(|f| f.fit_rms).collect(), 0.5);
    let mut out = Vec::with_capacity(profiles.len());
    for (p, f) in profiles.iter().zip(&fits) {
        let Some(f) = f else {
            out.push(*p);
            continue;
        };
        if f.slope.abs() > max_slope || f.fit_rms > 3.0 * typical.max(1e-3) {
            continue;
        }
        let cos2 = 1.0 / (1.0 + f.slope * f.slope);
        let sigma_n2 = f.var * cos2;
        let shift = 1.5 * f.curv * (1.0 - cos2) * sigma_n2 + f.slope * sigma_n2 * f.dlna;
        out.push(Profile {
            centre: p.centre - shift,
            normal_var: p.var * cos2,
            ..*p
        });
    }
    out
}
