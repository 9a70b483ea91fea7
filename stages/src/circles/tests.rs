//! Unit tests of the module.

use std::collections::HashMap;

use nalgebra::{Vector2, Vector3};

use robocal_core::session::Polarity;

use super::blobs::*;
use super::centroid::*;
use super::*;

/// The components of `fg` by flood fill from each unseen pixel in raster order: the
/// oracle of [`components`].
fn components_by_flood_fill(fg: &[bool], w: usize, h: usize) -> Vec<Component> {
    let mut seen = vec![false; w * h];
    let mut out = Vec::new();
    for start in 0..w * h {
        if !fg[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        let mut stack = vec![start];
        let mut c = Component::default();
        while let Some(p) = stack.pop() {
            let (u, v) = (p % w, p / w);
            let (u64_, v64) = (u as u64, v as u64);
            c.n += 1;
            c.su += u64_;
            c.sv += v64;
            c.suu += u64_ * u64_;
            c.suv += u64_ * v64;
            c.svv += v64 * v64;
            c.border |= u == 0 || v == 0 || u + 1 == w || v + 1 == h;
            for nv in v.saturating_sub(1)..(v + 2).min(h) {
                for nu in u.saturating_sub(1)..(u + 2).min(w) {
                    let q = nv * w + nu;
                    if fg[q] && !seen[q] {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
        }
        out.push(c);
    }
    out
}

#[test]
fn run_labelling_finds_the_flood_fills_components() {
    // Random masks of several densities (isolated pixels, diagonal chains, U shapes whose
    // arms join rows later, everything touching) and sizes down to one row or column:
    // the same components, moments and order as a flood fill.
    let mut next = robocal_core::solve::xorshift(11);
    // Rows of 200 at 1% and 99% hold runs of both kinds longer than the 16 the run
    // search passes over at once.
    for (w, h) in [
        (1, 1),
        (1, 9),
        (9, 1),
        (13, 7),
        (40, 31),
        (64, 64),
        (200, 5),
    ] {
        for density in [1u64, 5, 30, 50, 70, 95, 99] {
            let fg: Vec<bool> = (0..w * h).map(|_| next() % 100 < density).collect();
            let got = components(&fg, w, h);
            assert_eq!(
                got,
                components_by_flood_fill(&fg, w, h),
                "{w} × {h}, {density}%"
            );
            assert_eq!(
                got.iter().map(|c| c.n).sum::<usize>(),
                fg.iter().filter(|f| **f).count()
            );
        }
    }
    // A spiral's arms meet only at its end: one component.
    let (w, h) = (9, 9);
    let mut fg = vec![false; w * h];
    for (u, v) in [
        (1, 1),
        (2, 1),
        (3, 1),
        (4, 1),
        (5, 1),
        (6, 1),
        (7, 1),
        (7, 2),
        (7, 3),
        (7, 4),
        (7, 5),
        (7, 6),
        (7, 7),
        (6, 7),
        (5, 7),
        (4, 7),
        (3, 7),
        (2, 7),
        (1, 7),
        (1, 6),
        (1, 5),
        (1, 4),
        (1, 3),
        (3, 3),
        (4, 3),
        (5, 3),
        (5, 4),
        (5, 5),
        (4, 5),
        (3, 5),
        (2, 4),
    ] {
        fg[v * w + u] = true;
    }
    let spiral = components(&fg, w, h);
    assert_eq!(spiral.len(), 1);
    assert_eq!(spiral, components_by_flood_fill(&fg, w, h));
}

#[test]
fn contrast_moments_are_the_pixel_by_pixel_sums() {
    // The row-wise weights against the loop one pixel at a time as the detector made it,
    // to the bit: both polarities, a tilted background plane, ink below the floor of the
    // illumination, on windows of random ellipses in a noisy image.
    let mut next = robocal_core::solve::xorshift(17);
    let mut unit = move || (next() >> 11) as f64 / (1u64 << 53) as f64;
    let (w, h) = (90, 80);
    let ink: Vec<f64> = (0..w * h).map(|_| (unit() * 300.0).round()).collect();
    for polarity in [Polarity::DarkOnLight, Polarity::LightOnDark] {
        for _ in 0..20 {
            let level = Level {
                polarity,
                max: 255.0,
            };
            let angle = std::f64::consts::PI * unit();
            let ellipse = Ellipse {
                c: Vector2::new(40.0 + 5.0 * unit(), 38.0 + 5.0 * unit()),
                e1: [angle.cos(), angle.sin()],
                e2: [-angle.sin(), angle.cos()],
                a: 4.0 + 10.0 * unit(),
                b: 4.0 + 10.0 * unit(),
            };
            let plane = Vector3::new(100.0 + 200.0 * unit(), unit() - 0.5, 3.0 * unit() - 1.5);
            let (cols, rows) = (12..=70, 10..=66);
            let flags = ellipse.window_flags(cols.clone(), rows.clone(), 3.0, 6.0);
            let c = ellipse.c;
            let got = contrast_moments(
                &ink,
                w,
                &flags,
                (cols.clone(), rows.clone()),
                c,
                &plane,
                level,
            );
            let illumination = |bg: f64| match polarity {
                Polarity::DarkOnLight => level.max - bg,
                Polarity::LightOnDark => bg,
            };
            let (mut sw, mut su, mut sv) = (0.0, 0.0, 0.0);
            let mut window = flags.iter();
            for v in rows.clone() {
                for u in cols.clone() {
                    let p = Vector2::new(u as f64, v as f64);
                    if window.next() != Some(&WITHIN) {
                        continue;
                    }
                    let bg = plane.x + plane.y * (p.x - c.x) + plane.z * (p.y - c.y);
                    let wt = (ink[v * w + u] - bg) / illumination(bg).max(1e-3 * level.max);
                    sw += wt;
                    su += wt * (p.x - c.x);
                    sv += wt * (p.y - c.y);
                }
            }
            let bits = |(a, b, c): (f64, f64, f64)| (a.to_bits(), b.to_bits(), c.to_bits());
            assert_eq!(bits(got), bits((sw, su, sv)));
        }
    }
}

#[test]
fn window_flags_are_the_pixel_by_pixel_tests() {
    // The vectorised flags against each pixel's two tests as the detector made them, on
    // nalgebra's types: tilted, elongated and round ellipses, centres off the pixel grid.
    let mut next = robocal_core::solve::xorshift(5);
    let mut unit = move || (next() >> 11) as f64 / (1u64 << 53) as f64;
    for _ in 0..40 {
        let angle = std::f64::consts::PI * unit();
        let (e1, e2) = (
            Vector2::new(angle.cos(), angle.sin()),
            Vector2::new(-angle.sin(), angle.cos()),
        );
        let (a, b) = (2.0 + 10.0 * unit(), 2.0 + 10.0 * unit());
        let c = Vector2::new(30.0 + unit(), 30.0 + unit());
        let (inner, outer) = (1.5 * unit(), 1.5 + 3.0 * unit());
        let inside = |p: Vector2<f64>, grow: f64| {
            let d = p - c;
            let x = d.dot(&e1) / (a + grow);
            let y = d.dot(&e2) / (b + grow);
            x * x + y * y <= 1.0
        };
        let ellipse = Ellipse {
            c,
            e1: [e1.x, e1.y],
            e2: [e2.x, e2.y],
            a,
            b,
        };
        let (cols, rows) = (10..=50, 12..=49);
        let flags = ellipse.window_flags(cols.clone(), rows.clone(), inner, outer);
        let mut got = flags.iter();
        let (mut ring, mut within) = (0, 0);
        for v in rows.clone() {
            for u in cols.clone() {
                let p = Vector2::new(u as f64, v as f64);
                let out = inside(p, outer);
                let want = match (out, out && inside(p, inner)) {
                    (true, true) => WITHIN,
                    (true, false) => RING,
                    _ => 0,
                };
                ring += usize::from(want == RING);
                within += usize::from(want == WITHIN);
                assert_eq!(got.next(), Some(&want), "({u}, {v})");
            }
        }
        assert!(ring > 0 && within > 0, "the window holds both");
        assert_eq!(got.next(), None);
    }
}

#[test]
fn integral_image_is_the_row_by_row_sums_to_the_bit() {
    // Four rows side by side against one row at a time, on fractional values (whose sums
    // round, so an addition in another order would show) and on heights that leave 0 to 3
    // rows over.
    fn by_rows(ink: &[f64], w: usize, h: usize) -> Vec<f64> {
        let stride = w + 1;
        let mut integral = vec![0.0f64; stride * (h + 1)];
        for v in 0..h {
            let mut row = 0.0;
            for u in 0..w {
                row += ink[v * w + u];
                integral[(v + 1) * stride + u + 1] = integral[v * stride + u + 1] + row;
            }
        }
        integral
    }
    let mut state = 11u64;
    for (w, h) in [
        (1, 1),
        (3, 4),
        (5, 5),
        (7, 6),
        (13, 7),
        (40, 33),
        (0, 9),
        (9, 0),
    ] {
        let ink: Vec<f64> = (0..w * h)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                (state >> 11) as f64 / (1u64 << 53) as f64 * 255.0
            })
            .collect();
        let got = integral_image(&ink, w, h);
        let want = by_rows(&ink, w, h);
        assert_eq!(got.len(), want.len(), "{w} × {h}");
        for (i, (a, b)) in got.iter().zip(&want).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "{w} × {h}, entry {i}");
        }
    }
}

#[test]
fn foreground_matches_the_window_mean_at_every_pixel() {
    // The interior's zipped pass and the clipped sides against the window mean computed
    // pixel by pixel, on images narrower and wider than the window, to the bit.
    let mut state = 7u64;
    for (w, h, half) in [
        (9, 12, 8),
        (17, 17, 8),
        (18, 9, 8),
        (40, 33, 8),
        (61, 20, 3),
    ] {
        let ink: Vec<f64> = (0..w * h)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                ((state >> 33) % 256) as f64
            })
            .collect();
        let integral = integral_image(&ink, w, h);
        let tau = 20.0;
        let fg = foreground(&ink, &integral, w, h, half, tau);
        // The baseline build, which runs where the CPU has no AVX2 (on one with it,
        // `foreground` ran the other): the same map.
        assert_eq!(
            foreground_body(&ink, &integral, w, h, half, tau),
            fg,
            "{w} × {h}"
        );
        for v in 0..h {
            for u in 0..w {
                let (v0, v1) = (v.saturating_sub(half), (v + half + 1).min(h));
                let (u0, u1) = (u.saturating_sub(half), (u + half + 1).min(w));
                let s = integral[v1 * (w + 1) + u1]
                    - integral[v0 * (w + 1) + u1]
                    - integral[v1 * (w + 1) + u0]
                    + integral[v0 * (w + 1) + u0];
                let mean = s / ((v1 - v0) * (u1 - u0)) as f64;
                let mut direct = 0.0;
                for vv in v0..v1 {
                    for uu in u0..u1 {
                        direct += ink[vv * w + uu];
                    }
                }
                assert_eq!(s, direct, "the integral image at ({u}, {v})");
                assert_eq!(
                    fg[v * w + u],
                    ink[v * w + u] - mean > tau,
                    "{w} × {h}, half {half}, at ({u}, {v})"
                );
            }
        }
    }
}
use robocal_core::session::Markers;

fn target() -> Target {
    Target {
        rows: 5,
        cols: 7,
        pitch_mm: 10.0,
        diameter_mm: 5.0,
        markers: Some(Markers {
            cells: vec![[0, 0], [0, 1], [1, 0]],
            diameter_mm: 7.0,
        }),
        polarity: Polarity::DarkOnLight,
    }
}

/// A board seen fronto-parallel at 4 px/mm, rotated by `turn` quarter turns about the image
/// centre, with clutter; each pixel's coverage by 4 × 4 samples. `drop_markers` prints
/// the markers at the ordinary size. Returns the image and the true centre of each cell.
fn render(t: &Target, turn: u32, drop_markers: bool) -> (Gray, HashMap<(u32, u32), Vector2<f64>>) {
    let (w, h) = (400usize, 400usize);
    let scale = 4.0;
    let centre = Vector2::new(200.0, 200.0);
    let rot = |p: Vector2<f64>| {
        let mut q = p;
        for _ in 0..turn {
            q = Vector2::new(-q.y, q.x);
        }
        q
    };
    let mut cells = HashMap::new();
    let mut discs = Vec::new();
    for r in 0..t.rows {
        for c in 0..t.cols {
            let board = Vector2::new(
                (f64::from(c) - f64::from(t.cols - 1) / 2.0) * t.pitch_mm,
                (f64::from(r) - f64::from(t.rows - 1) / 2.0) * t.pitch_mm,
            );
            let p = centre + rot(board * scale);
            let d = if drop_markers {
                t.diameter_mm
            } else {
                t.circle_diameter_mm(r, c)
            };
            cells.insert((r, c), p);
            discs.push((p, d * scale / 2.0));
        }
    }
    // Clutter: a dark bar and a few specks outside the grid.
    let img = Gray::from_fn(w, h, 255.0, |u, v| {
        let mut cover = 0.0;
        for sy in 0..4 {
            for sx in 0..4 {
                let q = Vector2::new(
                    u as f64 - 0.375 + sx as f64 * 0.25,
                    v as f64 - 0.375 + sy as f64 * 0.25,
                );
                if discs.iter().any(|(p, rad)| (q - p).norm() <= *rad) {
                    cover += 1.0 / 16.0;
                }
            }
        }
        let clutter = (u < 20 && v > 50 && v < 350) || ((u / 9 + v / 13) % 17 == 0 && v < 20);
        if clutter {
            30.0
        } else {
            (230.0 - 190.0 * cover) as f32
        }
    });
    (img, cells)
}

#[test]
fn labels_follow_the_markers_under_every_rotation() {
    let t = target();
    for turn in 0..4 {
        let (img, truth) = render(&t, turn, false);
        let found = detect(&img, &t, &Params::default()).expect("detected");
        assert_eq!(found.len(), 35, "turn {turn}");
        for c in &found {
            let p = truth[&(c.row, c.col)];
            // Fronto-parallel, no blur: the gravity centroid of a 4×4-sampled disc is
            // within a few hundredths of a pixel of its centre.
            assert!(
                (c.pixel - p).norm() < 0.05,
                "turn {turn} cell ({}, {}) at {:?} vs {p:?}",
                c.row,
                c.col,
                c.pixel
            );
        }
    }
}

#[test]
fn a_view_without_visible_markers_is_rejected_with_the_reason() {
    let t = target();
    let (img, _) = render(&t, 1, true);
    let e = detect(&img, &t, &Params::default()).expect_err("no markers");
    assert!(e.contains("orientation cannot be fixed"), "{e}");
    let blank = Gray::from_fn(200, 200, 255.0, |_, _| 200.0);
    let e = detect(&blank, &t, &Params::default()).expect_err("nothing");
    assert!(e.contains("circle-like blobs"), "{e}");
}

/// Without markers in session.yaml: every rotation of the board is labelled up to the grid's
/// 180° symmetry, circle (0, 0) nearest the image's top-left, the centres as with markers.
#[test]
fn a_grid_without_markers_is_labelled_up_to_its_symmetry() {
    let t = Target {
        markers: None,
        ..target()
    };
    for turn in 0..4 {
        let (img, truth) = render(&t, turn, true);
        let found = detect(&img, &t, &Params::default()).expect("detected");
        assert_eq!(found.len(), 35, "turn {turn}");
        let origin = found
            .iter()
            .find(|c| (c.row, c.col) == (0, 0))
            .expect("(0, 0)");
        let far = found
            .iter()
            .find(|c| (c.row, c.col) == (4, 6))
            .expect("(4, 6)");
        assert!(
            origin.pixel.sum() < far.pixel.sum(),
            "turn {turn}: (0, 0) at {:?}",
            origin.pixel
        );
        // The labels are the truth's or its 180° turn: each circle at one of the two.
        let same = found
            .iter()
            .all(|c| (c.pixel - truth[&(c.row, c.col)]).norm() < 0.05);
        let turned = found
            .iter()
            .all(|c| (c.pixel - truth[&(4 - c.row, 6 - c.col)]).norm() < 0.05);
        assert!(same != turned, "turn {turn}: same {same}, turned {turned}");
    }
}

/// Without markers a partial grid cannot be labelled: the view is refused with the reason.
#[test]
fn a_partial_grid_without_markers_is_refused() {
    let t = Target {
        markers: None,
        ..target()
    };
    let (img, _) = render(&t, 0, true);
    // Cover the right-hand column of circles (x > 310 px) with board grey.
    let cut = Gray::from_fn(img.width, img.height, 255.0, |u, v| {
        if u > 310 {
            230.0
        } else {
            img.data[v * img.width + u]
        }
    });
    let e = detect(&cut, &t, &Params::default()).expect_err("partial");
    assert!(e.contains("30 of 35 circles"), "{e}");
}

/// Without markers, circles hidden inside the grid do not stop the labelling: the extent of
/// the lattice fixes it. Here (2, 3), in the middle, is covered.
#[test]
fn a_grid_without_markers_with_a_hidden_circle_is_labelled() {
    let t = Target {
        markers: None,
        ..target()
    };
    let (img, truth) = render(&t, 0, true);
    let hole = truth[&(2, 3)];
    let cut = Gray::from_fn(img.width, img.height, 255.0, |u, v| {
        if (Vector2::new(u as f64, v as f64) - hole).norm() < 14.0 {
            230.0
        } else {
            img.data[v * img.width + u]
        }
    });
    let found = detect(&cut, &t, &Params::default()).expect("labelled");
    assert_eq!(found.len(), 34);
    assert!(found.iter().all(|c| (c.row, c.col) != (2, 3)));
    assert!(
        found
            .iter()
            .all(|c| (c.pixel - truth[&(c.row, c.col)]).norm() < 0.05
                || (c.pixel - truth[&(4 - c.row, 6 - c.col)]).norm() < 0.05)
    );
}
