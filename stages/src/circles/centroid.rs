//! The gravity centroid of a blob: its contrast over the dilated ellipse, against a background plane fitted to a ring around it.

use nalgebra::{Matrix3, Vector2, Vector3};

use robocal_core::session::Polarity;

use super::Blob;

/// How to turn a background level in ink back into the illumination it stands for.
#[derive(Clone, Copy)]
pub(super) struct Level {
    pub(super) polarity: Polarity,
    pub(super) max: f64,
}

impl Level {
    /// The board's grey level where the ink background is `bg` (the illumination, up to the
    /// board's reflectance) is `sign·bg + offset`: `max − bg` dark on light, `bg` light on
    /// dark. As an affine map the loops that use it have no branch.
    fn affine(self) -> (f64, f64) {
        match self.polarity {
            Polarity::DarkOnLight => (-1.0, self.max),
            Polarity::LightOnDark => (1.0, 0.0),
        }
    }
}

/// A window pixel in the ring ([`Ellipse::window_flags`]): inside the outer ellipse, outside
/// the inner one.
pub(super) const RING: u8 = 1;
/// A window pixel inside the inner ellipse (the dilated blob).
pub(super) const WITHIN: u8 = 3;

/// A blob's ellipse: centre `c`, unit axes `e1` and `e2`, semi-axes `a` and `b` (px).
pub(super) struct Ellipse {
    pub(super) c: Vector2<f64>,
    pub(super) e1: [f64; 2],
    pub(super) e2: [f64; 2],
    pub(super) a: f64,
    pub(super) b: f64,
}

impl Ellipse {
    /// Each pixel of the window `cols × rows`, row by row: [`WITHIN`] the ellipse grown by
    /// `inner` px on each semi-axis, in the [`RING`] out to `outer` (≥ `inner`), or 0 outside.
    /// Pixel `p` is inside the ellipse grown by `g` when `x² + y² ≤ 1` for
    /// `x = (p − c)·e1 / (a + g)` and `y = (p − c)·e2 / (b + g)`. A row's pixels are tested in
    /// one loop without branches, whose four divisions a pixel run in vector lanes (where the
    /// tests one pixel at a time skipped the inner one outside the outer ellipse, and branched).
    /// The tests round as those did: `u as f64 − c.x` is the same once a column, and a
    /// two-component dot product is nalgebra's two products and one sum.
    pub(super) fn window_flags(
        &self,
        cols: std::ops::RangeInclusive<usize>,
        rows: std::ops::RangeInclusive<usize>,
        inner: f64,
        outer: f64,
    ) -> Vec<u8> {
        let dxs: Vec<f64> = cols.map(|u| u as f64 - self.c.x).collect();
        let (a_in, b_in, a_out, b_out) = (
            self.a + inner,
            self.b + inner,
            self.a + outer,
            self.b + outer,
        );
        let ([e1x, e1y], [e2x, e2y]) = (self.e1, self.e2);
        let mut flags = Vec::with_capacity(dxs.len() * rows.clone().count());
        for v in rows {
            let dy = v as f64 - self.c.y;
            flags.extend(dxs.iter().map(|&dx| {
                let (d1, d2) = (dx * e1x + dy * e1y, dx * e2x + dy * e2y);
                let (xo, yo, xi, yi) = (d1 / a_out, d2 / b_out, d1 / a_in, d2 / b_in);
                let out = xo * xo + yo * yo <= 1.0;
                let within = out & (xi * xi + yi * yi <= 1.0);
                u8::from(out) | u8::from(within) << 1
            }));
        }
        flags
    }
}

/// A blob's measuring window: its filled ellipse (semi-axes 2·√λ of its second moments), and
/// the pixel columns and rows that hold it dilated by the margin and a background ring beyond.
struct Window {
    ellipse: Ellipse,
    cols: std::ops::RangeInclusive<usize>,
    rows: std::ops::RangeInclusive<usize>,
    /// The ring's width, px.
    ring: f64,
}

impl Window {
    /// `None` when the window leaves the `w × h` image.
    fn of(blob: &Blob, margin_px: f64, w: usize, h: usize) -> Option<Self> {
        let eig = blob.cov.symmetric_eigen();
        let (e1, e2) = (eig.eigenvectors.column(0), eig.eigenvectors.column(1));
        let a = 2.0 * eig.eigenvalues[0].max(0.0).sqrt();
        let b = 2.0 * eig.eigenvalues[1].max(0.0).sqrt();
        let c = blob.centroid;
        let ring = 3.0;
        let reach = a.max(b) + margin_px + ring + 1.0;
        let (u0, u1) = ((c.x - reach).floor(), (c.x + reach).ceil());
        let (v0, v1) = ((c.y - reach).floor(), (c.y + reach).ceil());
        if u0 < 0.0 || v0 < 0.0 || u1 >= w as f64 || v1 >= h as f64 {
            return None;
        }
        Some(Self {
            ellipse: Ellipse {
                c,
                e1: [e1.x, e1.y],
                e2: [e2.x, e2.y],
                a,
                b,
            },
            cols: u0 as usize..=u1 as usize,
            rows: v0 as usize..=v1 as usize,
            ring,
        })
    }
}

/// The gravity centroid of a blob, over its ellipse dilated by `margin_px`.
pub(super) fn gravity_centroid(
    ink: &[f64],
    w: usize,
    h: usize,
    blob: &Blob,
    level: Level,
    margin_px: f64,
) -> Option<Vector2<f64>> {
    let m = margin_px;
    let Window {
        ellipse,
        cols,
        rows,
        ring,
    } = Window::of(blob, m, w, h)?;
    let c = ellipse.c;
    // Background plane from the ring, fitted to the ink (circles bright): dark intrusions of
    // neighbouring circles are bright in ink and are dropped above the ring's median.
    // Which pixels of the window lie in the dilated ellipse, kept for the weights below.
    let flags = ellipse.window_flags(cols.clone(), rows.clone(), m, m + ring);
    let mut ring_px = Vec::with_capacity(flags.iter().filter(|&&f| f == RING).count());
    let mut window = flags.iter();
    for v in rows.clone() {
        for u in cols.clone() {
            if window.next() == Some(&RING) {
                ring_px.push((Vector2::new(u as f64, v as f64), ink[v * w + u]));
            }
        }
    }
    if ring_px.len() < 8 {
        return None;
    }
    let mut vals: Vec<f64> = ring_px.iter().map(|r| r.1).collect();
    robocal_core::solve::sort_total(&mut vals);
    let med = vals[vals.len() / 2];
    let spread = (vals[vals.len() * 3 / 4] - vals[vals.len() / 4]).max(1.0);
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for (p, val) in &ring_px {
        if *val > med + 3.0 * spread {
            continue;
        }
        let row = Vector3::new(1.0, p.x - c.x, p.y - c.y);
        ata += row * row.transpose();
        atb += row * *val;
    }
    let plane = ata.try_inverse()? * atb;
    let (sw, su, sv) = contrast_moments(ink, w, &flags, (cols, rows), c, &plane, level);
    if !(sw > 0.0) {
        return None;
    }
    Some(c + Vector2::new(su / sw, sv / sw))
}

/// The optics' blur (Gaussian sigma, px) a blob shows, from a window `margin_px` beyond its
/// edge that takes in all of it: its contrast spreads the circle's image by the blur, so the
/// contrast's second moments exceed the sharp ellipse's by `σ²` in every direction. The sharp
/// ellipse has the thresholded blob's shape and the area the contrast holds (its mass over
/// the contrast of its plateau, which blur does not reach at the centre).
pub(super) fn blur_sigma(
    ink: &[f64],
    w: usize,
    h: usize,
    blob: &Blob,
    level: Level,
    margin_px: f64,
) -> Option<f64> {
    let Window {
        ellipse,
        cols,
        rows,
        ring,
    } = Window::of(blob, margin_px, w, h)?;
    let c = ellipse.c;
    let flags = ellipse.window_flags(cols.clone(), rows.clone(), margin_px, margin_px + ring);
    // The background from the ring: its median (the ring is far from the blob's tails).
    let mut ring_vals = Vec::new();
    let mut within = Vec::new();
    let mut core = Vec::new();
    let (a, b) = (ellipse.a, ellipse.b);
    let inner = Ellipse {
        a: 0.5 * a,
        b: 0.5 * b,
        ..ellipse
    };
    let core_flags = inner.window_flags(cols.clone(), rows.clone(), 0.0, 0.0);
    for (k, (v, u)) in rows
        .clone()
        .flat_map(|v| cols.clone().map(move |u| (v, u)))
        .enumerate()
    {
        let val = ink[v * w + u];
        match flags[k] {
            RING => ring_vals.push(val),
            WITHIN => within.push((u as f64 - c.x, v as f64 - c.y, val)),
            _ => {}
        }
        if core_flags[k] == WITHIN {
            core.push(val);
        }
    }
    if ring_vals.len() < 8 || core.len() < 4 {
        return None;
    }
    robocal_core::solve::sort_total(&mut ring_vals);
    robocal_core::solve::sort_total(&mut core);
    let bg = ring_vals[ring_vals.len() / 2];
    let plateau = core[core.len() / 2] - bg;
    let (sign, offset) = level.affine();
    let illum = (sign * bg + offset).max(1e-3 * level.max);
    let contrast = plateau / illum;
    if !(contrast > 0.0) {
        return None;
    }
    let (mut m0, mut mx, mut my) = (0.0, 0.0, 0.0);
    for &(dx, dy, val) in &within {
        let wt = (val - bg) / illum;
        m0 += wt;
        mx += wt * dx;
        my += wt * dy;
    }
    if !(m0 > 0.0) {
        return None;
    }
    let (cx, cy) = (mx / m0, my / m0);
    let mut trace = 0.0;
    for &(dx, dy, val) in &within {
        let wt = (val - bg) / illum;
        trace += wt * ((dx - cx).powi(2) + (dy - cy).powi(2));
    }
    let trace_w = trace / m0;
    // The sharp ellipse: the blob's shape, scaled to the area the contrast holds.
    let area = m0 / contrast;
    let area_thr = 4.0 * std::f64::consts::PI * blob.cov.determinant().max(0.0).sqrt();
    let trace_sharp = blob.cov.trace() * area / area_thr;
    let s2 = (trace_w - trace_sharp) / 2.0;
    Some(s2.max(0.0).sqrt())
}

/// The contrast weights' sum and first moments about `c` over the window's pixels
/// [`WITHIN`] the dilated ellipse: each pixel's ink above the background plane `plane` (at
/// `(1, u − c.x, v − c.y)`), relative to the local illumination, so that a gradient of light
/// across the circle does not weight one side more.
///
/// A row's weights are computed for the whole window, without branches (their divisions in
/// vector lanes), then summed over its pixels within in the same order as one pixel at a
/// time: 6.2 → 3.7 µs a window of 45 × 45 pixels in a micro-benchmark, the same sums to the
/// bit (unit-tested against the pixel-by-pixel loop).
pub(super) fn contrast_moments(
    ink: &[f64],
    w: usize,
    flags: &[u8],
    (cols, rows): (
        std::ops::RangeInclusive<usize>,
        std::ops::RangeInclusive<usize>,
    ),
    c: Vector2<f64>,
    plane: &Vector3<f64>,
    level: Level,
) -> (f64, f64, f64) {
    let (sign, offset) = level.affine();
    let floor = 1e-3 * level.max;
    let dxs: Vec<f64> = cols.clone().map(|u| u as f64 - c.x).collect();
    let mut wts = vec![0.0; dxs.len()];
    let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
    for (v, row_flags) in rows.zip(flags.chunks_exact(dxs.len().max(1))) {
        let dy = v as f64 - c.y;
        let row_ink = &ink[v * w + *cols.start()..=v * w + *cols.end()];
        for ((wt, &dx), &level_ink) in wts.iter_mut().zip(&dxs).zip(row_ink) {
            let bg = plane.x + plane.y * dx + plane.z * dy;
            *wt = (level_ink - bg) / (sign * bg + offset).max(floor);
        }
        for ((&f, &wt), &dx) in row_flags.iter().zip(&wts).zip(&dxs) {
            if f == WITHIN {
                sw += wt;
                su += wt * dx;
                sv += wt * dy;
            }
        }
    }
    (sw, su, sv)
}
