//! Plots, PNG and SVG: each parameter of each station and sensor over time, and one dashboard
//! per station.
//!
//! A parameter's plot shows its deviation (from the baseline, or from zero) night by night
//! with a band of ± 2 of the night's own standard deviations, the tolerance lines, the fitted
//! trend (when it is significant), steps as vertical lines, and the nights out of tolerance in
//! red. Layout: `OUT/plots/<station>/<sensor>/<parameter>.{png,svg}` and
//! `OUT/plots/<station>/dashboard.{png,svg}`. Text is drawn with an embedded DejaVu Sans,
//! so no system font is needed.

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::analyse::{Analysis, Kind, Series};
use crate::error::{Error, Result};
use crate::tables::Group;

const FONT: &str = "sans-serif";
const BAND: RGBColor = RGBColor(70, 130, 220);
const VALUE: RGBColor = RGBColor(20, 60, 150);
const TOLERANCE: RGBColor = RGBColor(200, 30, 30);
const TREND: RGBColor = RGBColor(230, 130, 0);
const STEP: RGBColor = RGBColor(150, 0, 150);

fn font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font shipped by the `dejavu` crate; should it ever
        // not be, text is left out rather than the plots.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

/// Parameters shown on a dashboard after the ones with alerts.
const DASHBOARD: &[&str] = &[
    "fu_px",
    "u0_px",
    "v0_px",
    "k1",
    "plane_normal_angle_deg",
    "plane_d_mm",
    "x_translation_distance_mm",
    "x_rotation_angle_deg",
    "z_translation_distance_mm",
    "z_rotation_angle_deg",
    "ps_mm",
    "diameter_mm",
];
const DASHBOARD_PANELS: usize = 12;
const DASHBOARD_COLUMNS: usize = 4;

fn safe(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Draws every plot; returns the files written.
pub fn draw_all(dir: &Path, analyses: &[Analysis]) -> Result<Vec<PathBuf>> {
    font();
    let mut written = Vec::new();
    for a in analyses {
        let sub = dir.join(safe(&a.group.station)).join(safe(&a.group.sensor));
        for s in &a.series {
            let base = sub.join(safe(s.parameter.name));
            written.extend(save(&base, (900, 420), &Single(&a.group, s))?);
        }
    }
    let mut stations: Vec<&str> = analyses.iter().map(|a| a.group.station.as_str()).collect();
    stations.dedup();
    for station in stations {
        let mut panels: Vec<(&Group, &Series)> = Vec::new();
        for a in analyses.iter().filter(|a| a.group.station == station) {
            let mut chosen: Vec<&Series> =
                a.series.iter().filter(|s| !s.alerts.is_empty()).collect();
            for name in DASHBOARD {
                if let Some(s) = a.series.iter().find(|s| s.parameter.name == *name)
                    && !chosen.iter().any(|c| c.parameter.name == *name)
                {
                    chosen.push(s);
                }
            }
            chosen.truncate(DASHBOARD_PANELS);
            panels.extend(chosen.into_iter().map(|s| (&a.group, s)));
        }
        let rows = panels.len().div_ceil(DASHBOARD_COLUMNS).max(1);
        let (w, h) = (DASHBOARD_COLUMNS as u32 * 480, rows as u32 * 300 + 50);
        let alerts: usize = analyses
            .iter()
            .filter(|a| a.group.station == station)
            .map(|a| a.alerts().count())
            .sum();
        let title = format!("{station}: calibration drift ({alerts} alert(s))");
        let base = dir.join(safe(station)).join("dashboard");
        let dash = Dashboard {
            title,
            rows,
            panels,
        };
        written.extend(save(&base, (w, h), &dash)?);
    }
    Ok(written)
}

type DrawResult<E> = std::result::Result<(), DrawingAreaErrorKind<E>>;

/// A picture that can be drawn on either backend.
trait Picture {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB::ErrorType>;
}

struct Single<'a>(&'a Group, &'a Series);

impl Picture for Single<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB::ErrorType> {
        panel(root, self.0, self.1, false)
    }
}

struct Dashboard<'a> {
    title: String,
    rows: usize,
    panels: Vec<(&'a Group, &'a Series)>,
}

impl Picture for Dashboard<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult<DB::ErrorType> {
        let (top, body) = root.split_vertically(50);
        top.titled(&self.title, (FONT, 26))?;
        let cells = body.split_evenly((self.rows, DASHBOARD_COLUMNS));
        for (cell, (g, s)) in cells.iter().zip(&self.panels) {
            panel(cell, g, s, true)?;
        }
        Ok(())
    }
}

/// Draws with `f` on a PNG and on an SVG of the same size, written atomically as
/// `base.png` and `base.svg`.
fn save(base: &Path, (w, h): (u32, u32), picture: &impl Picture) -> Result<Vec<PathBuf>> {
    let png = base.with_extension("png");
    let svg = base.with_extension("svg");
    let fail = |path: &Path, message: String| Error::Plot {
        path: path.to_path_buf(),
        message,
    };
    let mut rgb = vec![255u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(&png, e.to_string()))?;
        picture.draw(&root).map_err(|e| fail(&png, e.to_string()))?;
        root.present().map_err(|e| fail(&png, e.to_string()))?;
    }
    let img = image::RgbImage::from_raw(w, h, rgb)
        .ok_or_else(|| fail(&png, "the pixel buffer does not match the size".into()))?;
    let mut bytes = Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| fail(&png, e.to_string()))?;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(&svg, e.to_string()))?;
        picture.draw(&root).map_err(|e| fail(&svg, e.to_string()))?;
        root.present().map_err(|e| fail(&svg, e.to_string()))?;
    }
    for (path, data) in [(&png, bytes.into_inner()), (&svg, text.into_bytes())] {
        robocal::tables::parquet::write_bytes(path, &data).map_err(|e| Error::Write {
            path: path.clone(),
            message: e.to_string(),
        })?;
    }
    Ok(vec![png, svg])
}

/// Axis numbers with as many digits as the range needs.
fn tick(v: f64, span: f64) -> String {
    if v.abs() <= 1e-9 * span {
        return "0".into();
    }
    if !(1e-4..=1e6).contains(&span) {
        return format!("{v:.2e}");
    }
    let digits = (2.0 - span.log10().floor()).clamp(0.0, 8.0) as usize;
    format!("{v:.digits$}")
}

/// The y range of a panel (the values with their bands, the tolerance lines and zero, with a
/// margin) and the tolerance lines.
fn y_range(s: &Series) -> (f64, f64, Vec<f64>) {
    let mut lo: f64 = 0.0;
    let mut hi: f64 = 0.0;
    for (k, d) in s.deviation.iter().enumerate() {
        let band = 2.0 * s.sd[k].unwrap_or(0.0);
        lo = lo.min(d - band);
        hi = hi.max(d + band);
    }
    // The derived distances and angles are never negative: one tolerance line, above.
    let non_negative = s.parameter.source == robocal::tables::parameters::Source::Derived;
    let limits: Vec<f64> = match s.tolerance {
        Some(t) if non_negative => vec![t],
        Some(t) => vec![t, -t],
        None => Vec::new(),
    };
    for t in &limits {
        lo = lo.min(*t);
        hi = hi.max(*t);
    }
    let span = (hi - lo).max(1e-12);
    (lo - 0.08 * span, hi + 0.08 * span, limits)
}

type Chart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The fitted trend line, segment by segment (the steps shift its level).
fn draw_trend<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    s: &Series,
    slope_per_day: f64,
) -> DrawResult<DB::ErrorType> {
    let mut bounds: Vec<usize> = vec![0];
    bounds.extend(s.steps.iter().map(|st| st.index));
    bounds.push(s.value.len());
    for (i, w) in bounds.windows(2).enumerate() {
        let (a, b) = (w[0], w[1]);
        if b <= a {
            continue;
        }
        let mut r: Vec<f64> = (a..b)
            .map(|k| s.deviation[k] - slope_per_day * s.t_days[k])
            .collect();
        let level = crate::detect::median(&mut r);
        let line = [s.t_days[a], s.t_days[b - 1]].map(|t| (t, level + slope_per_day * t));
        let drawn = chart.draw_series(LineSeries::new(line, TREND.stroke_width(2)))?;
        if i == 0 {
            drawn
                .label("trend")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 14, y)], TREND.stroke_width(2)));
        }
    }
    Ok(())
}

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    g: &Group,
    s: &Series,
    compact: bool,
) -> DrawResult<DB::ErrorType> {
    let p = s.parameter;
    let unit = p.unit;
    let t_end = s.t_days.last().copied().unwrap_or(0.0).max(1.0);
    let (lo, hi, limits) = y_range(s);
    let title = if compact {
        format!("{} / {}: {}", g.station, g.sensor, p.name)
    } else {
        format!("{} / {}: {} ({})", g.station, g.sensor, p.name, p.label)
    };
    let y_desc = match (p.nominal, unit) {
        (robocal::tables::parameters::Nominal::Baseline, "1") => "from baseline".to_string(),
        (robocal::tables::parameters::Nominal::Baseline, _) => format!("{unit} from baseline"),
        (robocal::tables::parameters::Nominal::Zero, _) => unit.to_string(),
    };
    let day0 = g.nights.first().map_or(0, |n| n.day);
    let date = |t: &f64| {
        let d = i64::from(day0) + t.round() as i64;
        let text = robocal_core::session::Timestamp::from_unix(d * 86_400).utc_date();
        text.get(5..).unwrap_or(&text).to_string()
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, if compact { 14 } else { 18 }))
        .margin(if compact { 6 } else { 12 })
        .x_label_area_size(if compact { 22 } else { 30 })
        .y_label_area_size(if compact { 62 } else { 80 })
        .build_cartesian_2d(-0.5..t_end + 0.5, lo..hi)?;
    let yspan = hi - lo;
    chart
        .configure_mesh()
        .x_labels(if compact { 5 } else { 10 })
        .y_labels(if compact { 5 } else { 8 })
        .x_label_formatter(&date)
        .y_label_formatter(&|v| tick(*v, yspan))
        .y_desc(y_desc)
        .label_style((FONT, if compact { 11 } else { 13 }))
        .light_line_style(WHITE.mix(0.0))
        .draw()?;
    // ± 2 sd band around the values.
    let upper: Vec<(f64, f64)> = s
        .t_days
        .iter()
        .zip(&s.deviation)
        .zip(&s.sd)
        .map(|((t, d), sd)| (*t, d + 2.0 * sd.unwrap_or(0.0)))
        .collect();
    let mut band = upper.clone();
    band.extend(
        s.t_days
            .iter()
            .zip(&s.deviation)
            .zip(&s.sd)
            .rev()
            .map(|((t, d), sd)| (*t, d - 2.0 * sd.unwrap_or(0.0))),
    );
    chart
        .draw_series(std::iter::once(Polygon::new(band, BAND.mix(0.25))))?
        .label("± 2 sd")
        .legend(|(x, y)| Rectangle::new([(x, y - 4), (x + 14, y + 4)], BAND.mix(0.25).filled()));
    // Zero (the baseline or the nominal).
    chart.draw_series(LineSeries::new(
        [(-0.5, 0.0), (t_end + 0.5, 0.0)],
        BLACK.mix(0.5),
    ))?;
    {
        for (i, &y) in limits.iter().enumerate() {
            let line = chart.draw_series(LineSeries::new(
                [(-0.5, y), (t_end + 0.5, y)],
                TOLERANCE.stroke_width(1),
            ))?;
            if i == 0 {
                line.label("tolerance")
                    .legend(|(x, y)| PathElement::new([(x, y), (x + 14, y)], TOLERANCE));
            }
        }
    }
    if let Some(tr) = s
        .trend
        .filter(|_| s.alerts.iter().any(|a| a.kind == Kind::Trend))
    {
        draw_trend(&mut chart, s, tr.slope_per_day)?;
    }
    for (i, st) in s.steps.iter().enumerate() {
        let x = s.t_days[st.index] - 0.5;
        let drawn = chart.draw_series(LineSeries::new([(x, lo), (x, hi)], STEP.stroke_width(2)))?;
        if i == 0 {
            drawn
                .label("step")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 14, y)], STEP.stroke_width(2)));
        }
    }
    chart
        .draw_series(LineSeries::new(
            s.t_days.iter().copied().zip(s.deviation.iter().copied()),
            VALUE,
        ))?
        .label(p.name)
        .legend(|(x, y)| PathElement::new([(x, y), (x + 14, y)], VALUE));
    let nights = s.t_days.iter().zip(&s.deviation).zip(&s.out_of_tolerance);
    chart.draw_series(nights.map(|((t, d), out)| {
        let c = if *out { TOLERANCE } else { VALUE };
        Circle::new((*t, *d), if compact { 2 } else { 3 }, c.filled())
    }))?;
    if !compact {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK.mix(0.3))
            .label_font((FONT, 12))
            .draw()?;
    }
    Ok(())
}
