//! One station and sensor's parameters, night by night: the series (with the derived
//! parameters), the baseline, deviations, and the events: steps, trends, tolerance crossings.

use nalgebra::{Rotation3, Vector3};
use robocal::config::drift::Drift;
use robocal::tables::parameters::{
    self, Nominal, PARAMETERS, PLANE_NORMAL_ANGLE_DEG, Parameter, Source, X_ROTATION_ANGLE_DEG,
    X_TRANSLATION_DISTANCE_MM, Z_ROTATION_ANGLE_DEG, Z_TRANSLATION_DISTANCE_MM,
};

use crate::detect::{self, Step, StepSpec, Trend, median};
use crate::tables::Group;

/// What kind of event an alert is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    Step,
    Trend,
    Tolerance,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Step => "step",
            Kind::Trend => "trend",
            Kind::Tolerance => "tolerance",
        }
    }
}

/// One event.
#[derive(Debug, Clone, PartialEq)]
pub struct Alert {
    pub kind: Kind,
    pub parameter: &'static str,
    /// The night it first shows (index into the group's nights).
    pub night: usize,
    /// Step: the level change; trend: the slope per day; tolerance: the largest deviation of
    /// the excursion. In `unit`.
    pub magnitude: f64,
    pub unit: String,
    pub detail: String,
}

/// One parameter over the nights of a station and sensor.
#[derive(Debug, Clone)]
pub struct Series {
    pub parameter: &'static Parameter,
    /// Indices of the group's nights that have a value.
    pub nights: Vec<usize>,
    /// Days since the group's first night.
    pub t_days: Vec<f64>,
    pub value: Vec<f64>,
    pub sd: Vec<Option<f64>>,
    pub baseline: f64,
    /// From the baseline, or from zero (`Nominal::Zero`): what the tolerance applies to.
    pub deviation: Vec<f64>,
    /// The noise scale the detectors used (parameter unit).
    pub sigma: f64,
    pub steps: Vec<Step>,
    pub trend: Option<Trend>,
    pub tolerance: Option<f64>,
    /// Night by night: beyond the tolerance by more than the decision rule's guard band.
    pub out_of_tolerance: Vec<bool>,
    pub alerts: Vec<Alert>,
}

impl Series {
    /// The value a deviation is measured from (baseline or zero).
    pub fn nominal(&self) -> f64 {
        match self.parameter.nominal {
            Nominal::Baseline => self.baseline,
            Nominal::Zero => 0.0,
        }
    }
}

/// The result for one station and sensor.
#[derive(Debug, Clone)]
pub struct Analysis {
    pub group: Group,
    /// The nights the baseline is taken from, and how it was chosen.
    pub baseline_nights: Vec<usize>,
    pub baseline_note: String,
    pub series: Vec<Series>,
}

impl Analysis {
    pub fn alerts(&self) -> impl Iterator<Item = (&Series, &Alert)> {
        self.series
            .iter()
            .flat_map(|s| s.alerts.iter().map(move |a| (s, a)))
    }
}

fn days(g: &Group, i: usize) -> f64 {
    let t0 = g.nights.first().map_or(0, |n| n.recorded_at_us);
    (g.nights[i].recorded_at_us - t0) as f64 / 86_400e6
}

fn vec3(g: &Group, names: [&str; 3]) -> Vec<Option<Vector3<f64>>> {
    let [a, b, c] = names.map(|n| g.column(n));
    (0..g.nights.len())
        .map(|i| match (a[i], b[i], c[i]) {
            (Some(x), Some(y), Some(z)) => Some(Vector3::new(x, y, z)),
            _ => None,
        })
        .collect()
}

/// A column as read: a value or null per night.
type Column = Vec<Option<f64>>;

/// The vector `{prefix}_{c}_{unit}` for the three components, and each component's sd column.
fn vec3_sd(
    g: &Group,
    prefix: &str,
    comps: [&str; 3],
    unit: &str,
) -> (Vec<Option<Vector3<f64>>>, Vec<Column>) {
    let names = comps.map(|c| format!("{prefix}_{c}_{unit}"));
    let v = vec3(g, [&names[0], &names[1], &names[2]].map(String::as_str));
    let sds = names.iter().map(|c| g.column(&format!("{c}_sd"))).collect();
    (v, sds)
}

/// The component-wise median of `v` over the baseline nights.
fn baseline_vec(v: &[Option<Vector3<f64>>], base: &[usize]) -> Option<Vector3<f64>> {
    let pts: Vec<Vector3<f64>> = base.iter().filter_map(|&i| v[i]).collect();
    if pts.is_empty() {
        return None;
    }
    let m = |k: usize| median(&mut pts.iter().map(|p| p[k]).collect::<Vec<_>>());
    Some(Vector3::new(m(0), m(1), m(2)))
}

/// The sd of |Δ| from the components' sds (along Δ; their RMS when Δ is zero).
fn norm_sd(delta: &Vector3<f64>, sd: [Option<f64>; 3]) -> Option<f64> {
    let s = [sd[0]?, sd[1]?, sd[2]?];
    let n = delta.norm();
    Some(if n > 0.0 {
        ((0..3).map(|k| (delta[k] / n * s[k]).powi(2)).sum::<f64>()).sqrt()
    } else {
        ((s[0] * s[0] + s[1] * s[1] + s[2] * s[2]) / 3.0).sqrt()
    })
}

/// A derived parameter's values and sds, night by night.
fn derived(g: &Group, name: &str, base: &[usize]) -> Vec<Option<(f64, Option<f64>)>> {
    let n = g.nights.len();
    let none = vec![None; n];
    match name {
        PLANE_NORMAL_ANGLE_DEG => {
            let normals = vec3(g, ["plane_nx", "plane_ny", "plane_nz"]);
            let tilt_sd = g.column("plane_tilt_sd_rad");
            let Some(b) = baseline_vec(&normals, base).and_then(|b| b.try_normalize(0.0)) else {
                return none;
            };
            (0..n)
                .map(|i| {
                    let v = normals[i]?.try_normalize(0.0)?;
                    // A plane's normal has no sign of its own: the angle between the planes.
                    let angle = v.dot(&b).abs().min(1.0).acos().to_degrees();
                    Some((angle, tilt_sd[i].map(f64::to_degrees)))
                })
                .collect()
        }
        X_TRANSLATION_DISTANCE_MM | Z_TRANSLATION_DISTANCE_MM => {
            let x = name == X_TRANSLATION_DISTANCE_MM;
            let (t, sds) = vec3_sd(g, if x { "x" } else { "z" }, ["tx", "ty", "tz"], "mm");
            let Some(b) = baseline_vec(&t, base) else {
                return none;
            };
            (0..n)
                .map(|i| {
                    let d = t[i]? - b;
                    Some((d.norm(), norm_sd(&d, [sds[0][i], sds[1][i], sds[2][i]])))
                })
                .collect()
        }
        X_ROTATION_ANGLE_DEG | Z_ROTATION_ANGLE_DEG => {
            let x = name == X_ROTATION_ANGLE_DEG;
            let (r, sds) = vec3_sd(g, if x { "x" } else { "z" }, ["rx", "ry", "rz"], "rad");
            let Some(b) = baseline_vec(&r, base) else {
                return none;
            };
            let rb = Rotation3::new(b);
            (0..n)
                .map(|i| {
                    let ri = Rotation3::new(r[i]?);
                    let rel = rb.inverse() * ri;
                    let axis = rel.scaled_axis();
                    let sd = norm_sd(&axis, [sds[0][i], sds[1][i], sds[2][i]]);
                    Some((rel.angle().to_degrees(), sd.map(f64::to_degrees)))
                })
                .collect()
        }
        _ => none,
    }
}

/// The nights the baseline is taken from: the pinned session, or the first `nights` nights.
fn baseline_nights(g: &Group, cfg: &Drift) -> (Vec<usize>, String) {
    if let Some(id) = &cfg.baseline.session
        && let Some(i) = g.nights.iter().position(|n| &n.session_id == id)
    {
        return (vec![i], format!("session {id} ({})", g.nights[i].date));
    }
    let k = cfg.baseline.nights.max(1).min(g.nights.len());
    let note = match (
        &cfg.baseline.session,
        g.nights.first(),
        g.nights.get(k.wrapping_sub(1)),
    ) {
        (Some(id), Some(a), Some(b)) => format!(
            "median of the first {k} nights ({} to {}): the pinned session {id} is not one of this station's",
            a.date, b.date
        ),
        (None, Some(a), Some(b)) => {
            format!("median of the first {k} nights ({} to {})", a.date, b.date)
        }
        _ => "no nights".into(),
    };
    ((0..k).collect(), note)
}

fn fmt(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        format!("{v:.3e}")
    } else {
        let digits = (4 - a.log10().floor() as i32).clamp(0, 6) as usize;
        format!("{v:.digits$}")
    }
}

/// Rotation vectors of angle near π flip between `θ·a` and `(θ − 2π)·a` from night to night
/// (both are the same rotation). Each night's X and Z rotation vector is replaced by the one of
/// the two nearest the first night's, then nearest the baseline's median.
fn unwrap_rotation_vectors(g: &mut Group, base: &[usize]) {
    use std::f64::consts::TAU;
    for p in ["x", "z"] {
        let names = ["rx", "ry", "rz"].map(|c| format!("{p}_{c}_rad"));
        let mut r = vec3(g, [&names[0], &names[1], &names[2]].map(String::as_str));
        let nearest = |v: Vector3<f64>, to: Vector3<f64>| {
            let n = v.norm();
            if n == 0.0 {
                return v;
            }
            let alt = v - v * (TAU / n);
            if (alt - to).norm() < (v - to).norm() {
                alt
            } else {
                v
            }
        };
        let Some(first) = r.iter().flatten().next().copied() else {
            continue;
        };
        for v in r.iter_mut().flatten() {
            *v = nearest(*v, first);
        }
        if let Some(b) = baseline_vec(&r, base) {
            for v in r.iter_mut().flatten() {
                *v = nearest(*v, b);
            }
        }
        for (k, name) in names.iter().enumerate() {
            if let Some(col) = g.columns.get_mut(name.as_str()) {
                for (c, v) in col.iter_mut().zip(&r) {
                    if let Some(v) = v {
                        *c = Some(v[k]);
                    }
                }
            }
        }
    }
}

/// Analyses every selected parameter of one station and sensor.
pub fn analyse(mut group: Group, cfg: &Drift) -> Analysis {
    let (base, baseline_note) = baseline_nights(&group, cfg);
    unwrap_rotation_vectors(&mut group, &base);
    let selected: Vec<&'static Parameter> = match &cfg.parameters {
        Some(list) => list
            .iter()
            .filter_map(|n| parameters::parameter(n))
            .collect(),
        None => PARAMETERS.iter().collect(),
    };
    let mut series = Vec::new();
    for p in selected {
        let raw: Vec<Option<(f64, Option<f64>)>> = match p.source {
            Source::Column { column, sd, .. } => {
                let (v, s) = (group.column(column), group.column(sd));
                v.iter().zip(&s).map(|(v, s)| v.map(|v| (v, *s))).collect()
            }
            Source::Derived => derived(&group, p.name, &base),
        };
        if let Some(s) = one(&group, p, &raw, &base, cfg) {
            series.push(s);
        }
    }
    Analysis {
        group,
        baseline_nights: base,
        baseline_note,
        series,
    }
}

/// One parameter's series, as observed: the nights it has a finite value on, and each one's
/// time, value and reported sd.
struct Observed {
    nights: Vec<usize>,
    t_days: Vec<f64>,
    value: Vec<f64>,
    sd: Vec<Option<f64>>,
}

impl Observed {
    fn of(g: &Group, raw: &[Option<(f64, Option<f64>)>]) -> Option<Self> {
        let nights: Vec<usize> = (0..raw.len())
            .filter(|&i| raw[i].is_some_and(|(v, _)| v.is_finite()))
            .collect();
        if nights.is_empty() {
            return None;
        }
        Some(Self {
            value: nights.iter().filter_map(|&i| raw[i].map(|r| r.0)).collect(),
            sd: nights
                .iter()
                .map(|&i| {
                    raw[i]
                        .and_then(|r| r.1)
                        .filter(|s| s.is_finite() && *s > 0.0)
                })
                .collect(),
            t_days: nights.iter().map(|&i| days(g, i)).collect(),
            nights,
        })
    }

    /// The median of the baseline nights' values (the first value without any).
    fn baseline(&self, base: &[usize]) -> f64 {
        let mut b: Vec<f64> = self
            .nights
            .iter()
            .zip(&self.value)
            .filter(|(i, _)| base.contains(i))
            .map(|(_, v)| *v)
            .collect();
        if b.is_empty() {
            self.value[0]
        } else {
            median(&mut b)
        }
    }

    /// The median reported sd (0 without any).
    fn reported_sd(&self) -> f64 {
        let mut sds: Vec<f64> = self.sd.iter().flatten().copied().collect();
        if sds.is_empty() {
            0.0
        } else {
            median(&mut sds)
        }
    }
}

/// What the alerts of a series are phrased with.
struct Context<'a> {
    g: &'a Group,
    p: &'static Parameter,
    o: &'a Observed,
    cfg: &'a Drift,
    unit: String,
}

impl Context<'_> {
    fn date(&self, k: usize) -> String {
        self.g.nights[self.o.nights[k]].date.clone()
    }
}

fn one(
    g: &Group,
    p: &'static Parameter,
    raw: &[Option<(f64, Option<f64>)>],
    base: &[usize],
    cfg: &Drift,
) -> Option<Series> {
    let o = Observed::of(g, raw)?;
    let baseline = o.baseline(base);
    let nominal = match p.nominal {
        Nominal::Baseline => baseline,
        Nominal::Zero => 0.0,
    };
    let deviation: Vec<f64> = o.value.iter().map(|v| v - nominal).collect();
    let sigma = detect::noise_scale(&o.value, o.reported_sd());
    let spec = StepSpec {
        window: cfg.step.window,
        min_nights: cfg.step.min_nights,
        threshold: cfg.step.threshold,
    };
    let steps = detect::steps(&o.t_days, &o.value, sigma, spec);
    let step_idx: Vec<usize> = steps.iter().map(|s| s.index).collect();
    let trend = detect::trend(&o.t_days, &o.value, &step_idx);
    let tolerance = cfg.tolerances.get(p.name).copied();
    let c = Context {
        g,
        p,
        o: &o,
        cfg,
        unit: p.unit.to_string(),
    };
    let mut alerts = step_alerts(&c, &steps, sigma);
    if let Some(tr) = trend.filter(|_| o.value.len() >= cfg.trend.min_nights)
        && tr.z.abs() >= cfg.trend.threshold_z
    {
        alerts.push(trend_alert(
            &c,
            &tr,
            &step_idx,
            steps.len(),
            nominal,
            tolerance,
        ));
    }
    // The decision rule: out of tolerance when beyond it by more than k standard uncertainties
    // (the night's own sd, or the series' noise if that is larger).
    let guard: Vec<f64> =
        o.sd.iter()
            .map(|s| cfg.coverage_factor * s.unwrap_or(0.0).max(sigma))
            .collect();
    let out_of = |k: usize| tolerance.is_some_and(|tol| deviation[k].abs() > tol + guard[k]);
    let out_of_tolerance: Vec<bool> = (0..o.value.len()).map(out_of).collect();
    if let Some(tol) = tolerance {
        alerts.extend(tolerance_alerts(
            &c,
            tol,
            &deviation,
            &guard,
            &out_of_tolerance,
        ));
    }
    let Observed {
        nights,
        t_days,
        value,
        sd,
    } = o;
    Some(Series {
        parameter: p,
        out_of_tolerance,
        nights,
        t_days,
        value,
        sd,
        baseline,
        deviation,
        sigma,
        steps,
        trend,
        tolerance,
        alerts,
    })
}

/// One alert per step in the level.
fn step_alerts(c: &Context<'_>, steps: &[detect::Step], sigma: f64) -> Vec<Alert> {
    let unit = &c.unit;
    steps
        .iter()
        .map(|s| Alert {
            kind: Kind::Step,
            parameter: c.p.name,
            night: c.o.nights[s.index],
            magnitude: s.magnitude,
            unit: unit.clone(),
            detail: format!(
                "level changed by {} {unit} ({:.1} standard errors; noise {} {unit}) from {} on",
                fmt(s.magnitude),
                s.z,
                fmt(sigma),
                c.date(s.index)
            ),
        })
        .collect()
}

/// The alert of a significant trend, from the first night that shows it, with when it will
/// cross the tolerance at this rate.
fn trend_alert(
    c: &Context<'_>,
    tr: &detect::Trend,
    step_idx: &[usize],
    n_steps: usize,
    nominal: f64,
    tolerance: Option<f64>,
) -> Alert {
    let (o, unit) = (c.o, &c.unit);
    let first = first_significant(&o.t_days, &o.value, step_idx, c.cfg, tr.z.signum());
    let per_unit = format!("{unit}/day");
    let mut detail = format!(
        "{} {per_unit} over {} nights (Theil–Sen; Mann–Kendall z {:.1}{})",
        fmt(tr.slope_per_day),
        o.value.len(),
        tr.z,
        if step_idx.is_empty() {
            String::new()
        } else {
            format!(", steps taken out: {n_steps}")
        }
    );
    if let (Some(tol), Some(last)) = (tolerance, o.t_days.last()) {
        // The fitted line of the last segment, from the nominal.
        let seg_start = step_idx.last().copied().unwrap_or(0);
        let mut r: Vec<f64> = (seg_start..o.value.len())
            .map(|k| o.value[k] - tr.slope_per_day * o.t_days[k])
            .collect();
        let level = median(&mut r) - nominal;
        let target = tol * tr.slope_per_day.signum();
        if tr.slope_per_day != 0.0 {
            let t_hit = (target - level) / tr.slope_per_day;
            let now = level + tr.slope_per_day * last;
            if now.abs() > tol {
                detail.push_str(&format!("; beyond the tolerance {} {unit}", tol));
            } else if t_hit > *last {
                let day = c.g.nights[0].day as f64 + t_hit;
                let secs = (day.floor() as i64) * 86_400;
                detail.push_str(&format!(
                    "; at this rate the tolerance {} {unit} is reached about {}",
                    tol,
                    robocal_core::session::Timestamp::from_unix(secs).utc_date()
                ));
            }
        }
    }
    Alert {
        kind: Kind::Trend,
        parameter: c.p.name,
        night: o.nights[first],
        magnitude: tr.slope_per_day,
        unit: per_unit,
        detail,
    }
}

/// One alert per run of consecutive nights beyond the tolerance (by more than the guard band).
fn tolerance_alerts(
    c: &Context<'_>,
    tol: f64,
    deviation: &[f64],
    guard: &[f64],
    out_of: &[bool],
) -> Vec<Alert> {
    let unit = &c.unit;
    let n = out_of.len();
    let mut alerts = Vec::new();
    let mut k = 0;
    while k < n {
        if !out_of[k] {
            k += 1;
            continue;
        }
        let start = k;
        let mut worst = deviation[k];
        while k < n && out_of[k] {
            if deviation[k].abs() > worst.abs() {
                worst = deviation[k];
            }
            k += 1;
        }
        let until = if k == n {
            "to the last night".to_string()
        } else {
            format!("to {}", c.date(k - 1))
        };
        let from = match c.p.nominal {
            Nominal::Baseline => "from the baseline",
            Nominal::Zero => "from zero",
        };
        alerts.push(Alert {
            kind: Kind::Tolerance,
            parameter: c.p.name,
            night: c.o.nights[start],
            magnitude: worst,
            unit: unit.clone(),
            detail: format!(
                "{} {unit} {from} against a tolerance of {} {unit}, beyond it by more than {} {unit} (k = {} standard uncertainties): {} night(s), {} {until}",
                fmt(deviation[start]),
                tol,
                fmt(guard[start]),
                c.cfg.coverage_factor,
                k - start,
                c.date(start)
            ),
        });
    }
    alerts
}

/// The first night on which the nights up to it already show the trend (Mann–Kendall over the
/// prefix, with the same steps taken out): when a nightly run would first have raised it.
fn first_significant(t: &[f64], x: &[f64], steps: &[usize], cfg: &Drift, sign: f64) -> usize {
    let n = x.len();
    let seg: Vec<usize> = (0..n)
        .map(|i| steps.iter().filter(|&&s| s <= i).count())
        .collect();
    let mut s = 0.0;
    let mut counts: Vec<f64> = vec![0.0; n + 1];
    for m in 0..n {
        for i in 0..m {
            if seg[i] == seg[m] {
                s += detect::sign(x[m] - x[i]) * detect::sign(t[m] - t[i]);
            }
        }
        counts[seg[m]] += 1.0;
        let var: f64 = counts
            .iter()
            .map(|&c| c * (c - 1.0) * (2.0 * c + 5.0) / 18.0)
            .sum();
        if m + 1 >= cfg.trend.min_nights && var > 0.0 {
            let z = (s - detect::sign(s)) / var.sqrt();
            if z * sign >= cfg.trend.threshold_z {
                return m;
            }
        }
    }
    n - 1
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::tables::Night;

    /// A station with `n` nights and the given columns (each a function of the night).
    /// A column: its name, and its value on night k.
    type Col<'a> = (&'static str, &'a dyn Fn(usize) -> Option<f64>);

    fn group(n: usize, cols: &[Col]) -> Group {
        let day0 = 20_000;
        Group {
            station: "s".into(),
            sensor: "l".into(),
            nights: (0..n)
                .map(|k| Night {
                    session_id: format!("n{k}"),
                    recorded_at_us: (day0 + k as i64) * 86_400_000_000 + 7_200_000_000,
                    date: format!("d{k}"),
                    day: day0 as i32 + k as i32,
                })
                .collect(),
            columns: cols
                .iter()
                .map(|(name, f)| (*name, (0..n).map(f).collect()))
                .collect::<BTreeMap<_, _>>(),
        }
    }

    fn cfg(tolerances: &[(&str, f64)]) -> Drift {
        Drift {
            tolerances: tolerances
                .iter()
                .map(|(k, v)| (k.to_string(), *v))
                .collect(),
            ..Drift::default()
        }
    }

    fn series<'a>(a: &'a Analysis, name: &str) -> &'a Series {
        a.series
            .iter()
            .find(|s| s.parameter.name == name)
            .unwrap_or_else(|| panic!("no series {name}"))
    }

    #[test]
    fn exact_knock_gives_its_step_tolerance_and_distance() {
        // X's x translation steps by 0.3 mm on night 8 of 14, nothing else moves, no noise (sd
        // 0.001 mm reported): exact deviations, the step on its night, the distance 0.3 mm and
        // out of its 0.05 mm tolerance from that night on.
        let tx = |k: usize| Some(10.0 + if k >= 8 { 0.3 } else { 0.0 });
        let g = group(
            14,
            &[
                ("x_tx_mm", &tx),
                ("x_ty_mm", &|_| Some(5.0)),
                ("x_tz_mm", &|_| Some(7.0)),
                ("x_tx_mm_sd", &|_| Some(0.001)),
                ("x_ty_mm_sd", &|_| Some(0.001)),
                ("x_tz_mm_sd", &|_| Some(0.001)),
            ],
        );
        let a = analyse(g, &cfg(&[("x_translation_distance_mm", 0.05)]));
        let x = series(&a, "x_tx_mm");
        assert_eq!(x.baseline, 10.0);
        assert!((x.deviation[9] - 0.3).abs() < 1e-12);
        assert_eq!(x.steps.iter().map(|s| s.index).collect::<Vec<_>>(), vec![8]);
        let d = series(&a, "x_translation_distance_mm");
        assert!((d.value[8] - 0.3).abs() < 1e-12 && d.value[7].abs() < 1e-12);
        // The distance's sd is the translation's along the departure: 0.001 mm.
        assert!((d.sd[9].expect("sd") - 0.001).abs() < 1e-12);
        let kinds: Vec<(Kind, &str, usize)> = a
            .alerts()
            .map(|(_, al)| (al.kind, al.parameter, al.night))
            .collect();
        assert!(kinds.contains(&(Kind::Step, "x_tx_mm", 8)), "{kinds:?}");
        assert!(
            kinds.contains(&(Kind::Tolerance, "x_translation_distance_mm", 8)),
            "{kinds:?}"
        );
        assert!(
            kinds.iter().all(|(_, p, _)| p.starts_with("x_t")),
            "only X's translation moved: {kinds:?}"
        );
        // Parameters without data are absent, not zero.
        assert!(a.series.iter().all(|s| s.parameter.name != "fu_px"));
    }

    #[test]
    fn rotation_vectors_near_pi_are_unwrapped() {
        // Z rotated by π − 0.001 rad about x; the calibration returns either of its two
        // rotation vectors night by night. Unwrapped, nothing moves.
        use std::f64::consts::PI;
        let th = PI - 0.001;
        let rx = move |k: usize| Some(if k % 3 == 1 { th - 2.0 * PI } else { th });
        let g = group(
            12,
            &[
                ("z_rx_rad", &rx),
                ("z_ry_rad", &|_| Some(0.0)),
                ("z_rz_rad", &|_| Some(0.0)),
                ("z_rx_rad_sd", &|_| Some(1e-5)),
                ("z_ry_rad_sd", &|_| Some(1e-5)),
                ("z_rz_rad_sd", &|_| Some(1e-5)),
            ],
        );
        let a = analyse(g, &cfg(&[]));
        let r = series(&a, "z_rx_rad");
        assert!(
            r.value.iter().all(|v| (v - th).abs() < 1e-12),
            "{:?}",
            r.value
        );
        let ang = series(&a, "z_rotation_angle_deg");
        assert!(ang.value.iter().all(|v| v.abs() < 1e-9), "{:?}", ang.value);
        assert_eq!(a.alerts().count(), 0);
    }

    #[test]
    fn a_pinned_baseline_and_the_guard_band() {
        // fu rises by 1 px a night; the baseline is pinned to night 3. With an sd of 0.5 px and
        // k = 2, a 4 px tolerance is proven exceeded only beyond 5 px: from night 9 on.
        let g = group(
            12,
            &[
                ("fu_px", &|k| Some(1000.0 + k as f64)),
                ("fu_px_sd", &|_| Some(0.5)),
            ],
        );
        let mut c = cfg(&[("fu_px", 4.0)]);
        c.baseline.session = Some("n3".into());
        let a = analyse(g, &c);
        assert_eq!(a.baseline_nights, vec![3]);
        let fu = series(&a, "fu_px");
        assert_eq!(fu.baseline, 1003.0);
        let first_out = fu.out_of_tolerance.iter().position(|&o| o);
        assert_eq!(first_out, Some(9), "{:?}", fu.out_of_tolerance);
        let tol: Vec<usize> = fu
            .alerts
            .iter()
            .filter(|a| a.kind == Kind::Tolerance)
            .map(|a| a.night)
            .collect();
        assert_eq!(tol, vec![9]);
        // A pinned session that is not this station's: the first nights, and the note says so.
        c.baseline.session = Some("elsewhere".into());
        let g = group(12, &[("fu_px", &|_| Some(1000.0))]);
        let a = analyse(g, &c);
        assert_eq!(a.baseline_nights, vec![0, 1, 2, 3, 4]);
        assert!(a.baseline_note.contains("is not one of this station's"));
    }

    #[test]
    fn one_night_or_no_data() {
        let a = analyse(
            group(1, &[("fu_px", &|_| Some(1000.0))]),
            &cfg(&[("fu_px", 1.0)]),
        );
        assert_eq!(a.series.len(), 1);
        assert_eq!(a.alerts().count(), 0);
        let a = analyse(group(6, &[("fu_px", &|_| None)]), &cfg(&[]));
        assert!(a.series.is_empty());
    }
}
