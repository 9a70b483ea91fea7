//! The `drift` and `alerts` tables, and the summary printed on the terminal.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::analyse::{Analysis, Series};
use crate::error::Result;
use crate::tables::{Values, write};

/// `drift` (one row per session and parameter) and `alerts` (one row per event), each one
/// file replaced whole. Returns the two paths.
pub fn write_tables(out: &Path, analyses: &[Analysis]) -> Result<Vec<PathBuf>> {
    let mut station = Vec::new();
    let mut sensor = Vec::new();
    let mut session = Vec::new();
    let mut at = Vec::new();
    let mut day = Vec::new();
    let mut param = Vec::new();
    let mut unit = Vec::new();
    let mut value = Vec::new();
    let mut sd = Vec::new();
    let mut baseline = Vec::new();
    let mut deviation = Vec::new();
    let mut deviation_sd = Vec::new();
    let mut noise = Vec::new();
    let mut slope = Vec::new();
    let mut tolerance = Vec::new();
    let mut within = Vec::new();
    let mut step = Vec::new();
    for a in analyses {
        let g = &a.group;
        for s in &a.series {
            for (k, &i) in s.nights.iter().enumerate() {
                let night = &g.nights[i];
                station.push(g.station.clone());
                sensor.push(g.sensor.clone());
                session.push(night.session_id.clone());
                at.push(night.recorded_at_us);
                day.push(night.day);
                param.push(s.parameter.name.to_string());
                unit.push(s.parameter.unit.to_string());
                value.push(Some(s.value[k]));
                sd.push(s.sd[k]);
                baseline.push(Some(s.baseline));
                deviation.push(Some(s.deviation[k]));
                deviation_sd.push(s.sd[k].map(|d| s.deviation[k] / d));
                noise.push(Some(s.sigma));
                slope.push(s.trend.map(|t| t.slope_per_day));
                tolerance.push(s.tolerance);
                within.push(s.tolerance.map(|_| !s.out_of_tolerance[k]));
                step.push(Some(s.steps.iter().any(|st| st.index == k)));
            }
        }
    }
    let drift = out.join("drift").join("drift.parquet");
    write(
        &drift,
        vec![
            ("station", Values::Str(station)),
            ("sensor", Values::Str(sensor)),
            ("session_id", Values::Str(session)),
            ("recorded_at", Values::Timestamp(at)),
            ("date", Values::Date(day)),
            ("parameter", Values::Str(param)),
            ("unit", Values::Str(unit)),
            ("value", Values::F64(value)),
            ("sd", Values::F64(sd)),
            ("baseline", Values::F64(baseline)),
            ("deviation", Values::F64(deviation)),
            ("deviation_sd", Values::F64(deviation_sd)),
            ("noise_sd", Values::F64(noise)),
            ("trend_per_day", Values::F64(slope)),
            ("tolerance", Values::F64(tolerance)),
            ("within_tolerance", Values::Bool(within)),
            ("step", Values::Bool(step)),
        ],
    )?;

    let mut rows: Vec<(&Analysis, &Series, &crate::Alert)> = analyses
        .iter()
        .flat_map(|a| a.alerts().map(move |(s, al)| (a, s, al)))
        .collect();
    rows.sort_by(|x, y| {
        (
            &x.0.group.station,
            &x.0.group.sensor,
            x.2.night,
            x.2.kind,
            x.2.parameter,
        )
            .cmp(&(
                &y.0.group.station,
                &y.0.group.sensor,
                y.2.night,
                y.2.kind,
                y.2.parameter,
            ))
    });
    fn night<'a>(r: &(&'a Analysis, &Series, &crate::Alert)) -> &'a crate::tables::Night {
        &r.0.group.nights[r.2.night]
    }
    let alerts = out.join("alerts").join("alerts.parquet");
    write(
        &alerts,
        vec![
            (
                "station",
                Values::Str(rows.iter().map(|r| r.0.group.station.clone()).collect()),
            ),
            (
                "sensor",
                Values::Str(rows.iter().map(|r| r.0.group.sensor.clone()).collect()),
            ),
            (
                "parameter",
                Values::Str(rows.iter().map(|r| r.2.parameter.to_string()).collect()),
            ),
            (
                "kind",
                Values::Str(rows.iter().map(|r| r.2.kind.name().to_string()).collect()),
            ),
            (
                "date",
                Values::Date(rows.iter().map(|r| night(r).day).collect()),
            ),
            (
                "magnitude",
                Values::F64(rows.iter().map(|r| Some(r.2.magnitude)).collect()),
            ),
            (
                "unit",
                Values::Str(rows.iter().map(|r| r.2.unit.clone()).collect()),
            ),
            (
                "detail",
                Values::Str(rows.iter().map(|r| r.2.detail.clone()).collect()),
            ),
            (
                "session_id",
                Values::Str(rows.iter().map(|r| night(r).session_id.clone()).collect()),
            ),
            (
                "recorded_at",
                Values::Timestamp(rows.iter().map(|r| night(r).recorded_at_us).collect()),
            ),
        ],
    )?;
    Ok(vec![drift, alerts])
}

/// The terminal summary: per station and sensor, its nights and baseline, the parameters
/// nearest their tolerance, and every alert.
pub fn summary(analyses: &[Analysis]) -> String {
    let mut s = String::new();
    if analyses.is_empty() {
        s.push_str("no calibrated sessions in the tables\n");
    }
    for a in analyses {
        let g = &a.group;
        let (first, last) = match (g.nights.first(), g.nights.last()) {
            (Some(f), Some(l)) => (f.date.as_str(), l.date.as_str()),
            _ => ("-", "-"),
        };
        let alerts: Vec<_> = a.alerts().collect();
        let _ = writeln!(
            s,
            "{} / {}: {} nights, {first} to {last}; baseline: {}; {} alert(s)",
            g.station,
            g.sensor,
            g.nights.len(),
            a.baseline_note,
            alerts.len()
        );
        let mut tol: Vec<&Series> = a.series.iter().filter(|s| s.tolerance.is_some()).collect();
        tol.sort_by_key(|s| s.parameter.name);
        if !tol.is_empty() {
            let _ = writeln!(
                s,
                "  {:<28} {:>12} {:>12} {:>10} {:>6}",
                "parameter", "last night", "tolerance", "unit", "used"
            );
            for t in tol {
                let (Some(dev), Some(lim)) = (t.deviation.last(), t.tolerance) else {
                    continue;
                };
                let _ = writeln!(
                    s,
                    "  {:<28} {:>12.5} {:>12.5} {:>10} {:>5.0}%",
                    t.parameter.name,
                    dev,
                    lim,
                    t.parameter.unit,
                    100.0 * dev.abs() / lim
                );
            }
        }
        for (_, al) in alerts {
            let _ = writeln!(
                s,
                "  ALERT {:<9} {:<28} {}  {}",
                al.kind.name(),
                al.parameter,
                g.nights[al.night].date,
                al.detail
            );
        }
    }
    s
}
