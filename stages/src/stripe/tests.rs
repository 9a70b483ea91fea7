//! Unit tests of the module.

use super::profile::*;
use super::*;

#[test]
fn noise_gate_is_left_out_only_where_it_cannot_reject() {
    // Images of integer levels with noise of 0 to 30 grey levels about a background, and
    // typical ridges from 2 to 400: where the gate is left out, the gate from the median
    // rejects nothing the peak gate keeps, and not the image; both branches are taken.
    let mut next = robocal_core::solve::xorshift(11);
    let (mut left_out, mut kept) = (0, 0);
    for spread in [0u64, 1, 2, 5, 12, 30] {
        let data: Vec<f32> = (0..200 * 150)
            .map(|_| (40 + next() % (2 * spread + 1)) as f32)
            .collect();
        let plane = Plane {
            w: 200,
            h: 150,
            data: &data,
        };
        for typical in [2.0, 10.0, 40.0, 100.0, 400.0] {
            for (min_peak, min_snr) in [(0.25, 8.0), (0.5, 3.0), (2.0, 1.0)] {
                let params = Params {
                    min_peak,
                    min_snr,
                    ..Params::default()
                };
                let exact = min_snr * noise(&plane);
                match noise_gate(&plane, &params, typical) {
                    None => {
                        left_out += 1;
                        assert!(exact <= min_peak * typical, "{spread} {typical}");
                        assert!(typical > exact, "{spread} {typical}");
                    }
                    Some(gate) => {
                        kept += 1;
                        assert_eq!(gate.to_bits(), exact.to_bits());
                    }
                }
            }
        }
    }
    assert!(
        left_out > 10 && kept > 10,
        "{left_out} left out, {kept} kept"
    );
}

/// A curved stripe u = u0 + ½·k·(v − v0)², Gaussian across its normal (σ_n px), brightness
/// `1 + g·(v − v0)`, each pixel integrated over 8 × 8 samples. Returns the image and the
/// true centre line.
fn curved(k: f64, g: f64, sigma_n: f64) -> (Vec<f64>, usize, usize, impl Fn(f64) -> f64) {
    let (w, h) = (200usize, 120usize);
    let (u0, v0) = (60.0, 10.0);
    let c = move |v: f64| u0 + 0.5 * k * (v - v0) * (v - v0);
    let mut data = vec![0.0; w * h];
    for v in 0..h {
        for u in 0..w {
            let mut acc = 0.0;
            for sy in 0..8 {
                for sx in 0..8 {
                    let (x, y) = (
                        u as f64 - 0.5 + (sx as f64 + 0.5) / 8.0,
                        v as f64 - 0.5 + (sy as f64 + 0.5) / 8.0,
                    );
                    // Nearest point of the curve: Newton on the foot parameter.
                    let mut t = y;
                    for _ in 0..20 {
                        let (cu, du, ddu) = (c(t), k * (t - v0), k);
                        let f = (cu - x) * du + (t - y);
                        let df = du * du + (cu - x) * ddu + 1.0;
                        t -= f / df;
                    }
                    let d2 = (c(t) - x).powi(2) + (t - y).powi(2);
                    acc += (1.0 + g * (t - v0)) * (-0.5 * d2 / (sigma_n * sigma_n)).exp();
                }
            }
            data[v * w + u] = 200.0 * acc / 64.0;
        }
    }
    (data, w, h, c)
}

#[test]
fn ridge_is_the_first_maximum() {
    // Integer grey levels make ties common: the first of equal responses must win, as in
    // a plain scan, for every length around the lane width.
    let naive = |line: &[f64], w: usize| {
        let mut best = (0usize, f64::MIN);
        for k in w..line.len().saturating_sub(w) {
            let v = line[k] - 0.5 * (line[k - w] + line[k + w]);
            if v > best.1 {
                best = (k, v);
            }
        }
        best
    };
    let mut state = 12345u64;
    for n in [0, 3, 7, 8, 9, 15, 16, 17, 31, 100, 768] {
        for w in [1, 2, 6] {
            let line: Vec<f64> = (0..n)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                    ((state >> 33) % 5) as f64
                })
                .collect();
            assert_eq!(ridge(&line, w), naive(&line, w), "n {n}, w {w}");
            // Scan frames' f32 levels: the same answer, the response exact in f32.
            let line32: Vec<f32> = line.iter().map(|&x| x as f32).collect();
            assert_eq!(ridge(&line32, w), naive(&line, w), "f32, n {n}, w {w}");
            // The baseline build of the same code, which `ridge` runs where the CPU has
            // no AVX2 (on a CPU with AVX2 `ridge` above ran the other build).
            assert_eq!(ridge_body(&line, w), naive(&line, w), "body, n {n}, w {w}");
            assert_eq!(
                ridge_body(&line32, w),
                naive(&line, w),
                "body f32, n {n}, w {w}"
            );
            // Levels with fractions (the board's stripe less its ambient light): the two
            // builds agree to the bit, on the position, the response and its sign.
            let fractional: Vec<f64> = line
                .iter()
                .enumerate()
                .map(|(k, &x)| x / 3.0 - 0.7 + (k as f64 * 0.37).sin() * 1e-3)
                .collect();
            let (a, b) = (ridge(&fractional, w), ridge_body(&fractional, w));
            assert_eq!((a.0, a.1.to_bits()), (b.0, b.1.to_bits()), "n {n}, w {w}");
        }
    }
}

#[test]
fn ambient_ratio_is_the_selected_median() {
    // 8-bit images (counted), an image with a fractional level (the selection itself):
    // to the bit the median the selection gives; too few lit pixels: none. The images of
    // few levels have ties (equal ratios of different pairs, 20/40 = 40/80).
    let selected = |s: &Gray, b: &Gray| {
        let ratios: Vec<f64> = s
            .data
            .iter()
            .zip(&b.data)
            .step_by(3)
            .filter(|(_, b)| **b > 0.1 * 255.0)
            .map(|(s, b)| f64::from(*s) / f64::from(*b))
            .collect();
        (ratios.len() >= 100).then(|| percentile(ratios, 0.5))
    };
    let mut next = robocal_core::solve::xorshift(9);
    let (w, h) = (61, 37);
    // (board levels, their step, the stripe's spread of levels, a fraction added to one)
    for (levels, step, spread, fraction) in [
        (256u64, 1.0f32, 256u64, 0.0f32),
        (256, 1.0, 3, 0.0),
        (13, 20.0, 3, 0.0),
        (256, 1.0, 3, 0.5),
    ] {
        let noise: Vec<u64> = (0..2 * w * h).map(|_| next()).collect();
        let board = Gray::from_fn(w, h, 255.0, |u, v| {
            (noise[u + v * w] % levels) as f32 * step
        });
        let mut stripe = Gray::from_fn(w, h, 255.0, |u, v| {
            let r = (noise[w * h + u + v * w] % spread) as f32;
            if spread > 3 {
                r
            } else {
                (board.at(u, v) * 0.5).floor() + r
            }
        });
        stripe.data[42] += fraction;
        let want = selected(&stripe, &board);
        assert!(want.is_some());
        let got = ambient_ratio(&stripe, &board);
        assert_eq!(
            got.map(f64::to_bits),
            want.map(f64::to_bits),
            "{levels} {fraction}"
        );
    }
    // Whole levels to 255 are bytes; anything else is not, wherever it is.
    let levels: Vec<f32> = (0..=255).map(|x| x as f32).collect();
    assert!(bytes(&levels));
    assert_eq!(byte_of(levels[200]), 200);
    for bad in [0.5, -0.0, f32::NAN, f32::INFINITY, -1.0, 256.0, 1e9] {
        for at in [0, 77, 255] {
            let mut l = levels.clone();
            l[at] = bad;
            assert!(!bytes(&l), "{bad} at {at}");
        }
    }
    // A board lit at fewer than 100 sampled pixels.
    let dark = Gray::from_fn(
        w,
        h,
        255.0,
        |u, v| if u + v * w < 200 { 200.0 } else { 5.0 },
    );
    assert_eq!(ambient_ratio(&dark, &dark), None);
    assert_eq!(selected(&dark, &dark), None);
}

#[test]
fn print_edges_are_the_gradient_map() {
    // The edge test at a pixel is the whole-image map's value there: |∇B|² above the
    // limit inside, never on the outermost rows and columns; tried on every pixel.
    let (w, h) = (23, 17);
    let mut next = robocal_core::solve::xorshift(3);
    let board: Vec<f32> = (0..w * h).map(|_| (next() % 256) as f32).collect();
    let limit2 = 90.0f64 * 90.0;
    let edges = PrintEdges {
        board: &board,
        w,
        h,
        limit2,
    };
    let mut found = 0;
    for v in 0..h {
        for u in 0..w {
            let inside = v > 0 && v + 1 < h && u > 0 && u + 1 < w;
            let want = inside && {
                let b = |u: usize, v: usize| f64::from(board[v * w + u]);
                let (gx, gy) = (b(u + 1, v) - b(u - 1, v), b(u, v + 1) - b(u, v - 1));
                gx * gx + gy * gy > limit2
            };
            assert_eq!(edges.at(v * w + u), want, "({u}, {v})");
            found += usize::from(want);
        }
    }
    // Both answers occur: the test tells the two apart.
    assert!(
        found > 20 && found < (w - 2) * (h - 2) - 20,
        "{found} edges"
    );
}

#[test]
fn oblique_curved_stripe_centres_are_unbiased() {
    // Slopes up to tan 50° at v ≈ 94, curvature radius ≈ 70 px at the top.
    let (k, sigma_n) = (0.0142, 1.2);
    for g in [0.0, 0.01] {
        let (data, w, h, c) = curved(k, g, sigma_n);
        let p = Plane { w, h, data: &data };
        let res =
            measure(&p, true, &Params::default(), None, Some(()), None, None).expect("stripe");
        let raw = measure(
            &p,
            true,
            &Params {
                oblique_correction: false,
                ..Params::default()
            },
            None,
            Some(()),
            None,
            None,
        )
        .expect("stripe");
        // Along-row errors converted to the distance across the stripe.
        let worst = |c_of: &[Vector2<f64>]| {
            c_of.iter()
                .map(|q| {
                    let slope = k * (q.y - 10.0);
                    ((q.x - c(q.y)) / (1.0 + slope * slope).sqrt()).abs()
                })
                .fold(0.0f64, f64::max)
        };
        let (corrected, measured) = (worst(&res.pixels), worst(&raw.pixels));
        // Uncorrected, the bias reaches 0.012 px (curvature) and 0.018 px (with the
        // brightness gradient) at 45°; corrected, what is left of a noise-free profile is
        // the model's higher orders and pixel sampling, under 0.001 px.
        assert!(
            measured > 0.01,
            "g {g}: the test stripe must show the bias ({measured:.4} px)"
        );
        assert!(
            corrected < 0.002,
            "g {g}: worst error across the stripe {corrected:.4} px"
        );
    }
}
