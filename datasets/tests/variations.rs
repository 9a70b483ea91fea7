//! Each variation does to the images what its physics (docs/simulator.md) says: noise-free
//! frames of the same view, with and without it, where it changes the scene or the light;
//! written sessions where it changes the camera or the file.

use std::path::Path;

use nalgebra::Vector3;
use robocal_core::session::Session;
use robocal_datasets::preset::Cell;
use robocal_datasets::render::{self, Ball, Frame, RayLut};
use robocal_datasets::simulate::{Options, Plan, plan, write_session};
use robocal_datasets::variation::{VARIATIONS, Variation, apply_all};

fn opts(seed: u64) -> Options {
    let mut o = Options::new(seed);
    o.poses = 4;
    o.scan_frames = 0;
    o
}

fn varied(preset: &str, vs: &[Variation], seed: u64) -> (Cell, Options) {
    let mut cell = Cell::preset(preset).expect("preset");
    let mut o = opts(seed);
    apply_all(vs, &mut cell, &mut o);
    (cell, o)
}

/// The noise-free board frame, stripe frame and its laser part of every planned view.
struct Frames {
    board: Vec<Frame>,
    stripe: Vec<Frame>,
    laser: Vec<Frame>,
    plan: Plan,
}

fn frames(cell: &Cell, o: &Options) -> Frames {
    let plan = plan(cell, o).expect("plan");
    let lut = RayLut::new(&cell.camera, cell.width, cell.height).expect("lut");
    let balls: Vec<Ball> = match plan.sphere_world {
        Some((c, r)) if cell.surroundings.sphere_in_view => vec![(c, r, cell.look.sphere_albedo)],
        _ => Vec::new(),
    };
    let mut f = Frames {
        board: vec![],
        stripe: vec![],
        laser: vec![],
        plan,
    };
    for v in &f.plan.views {
        f.board.push(render::board_image(cell, &lut, v, &balls));
        let (total, laser) = render::stripe_image(cell, &lut, v, &balls);
        f.stripe.push(total);
        f.laser.push(laser);
    }
    f
}

fn median(frame: &Frame) -> f64 {
    let mut d = frame.data.clone();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

fn max(frame: &Frame) -> f64 {
    frame.data.iter().copied().fold(0.0, f64::max)
}

/// Pixels where `a` and `b` differ by more than `by` grey levels.
fn differing(a: &Frame, b: &Frame, by: f64) -> usize {
    a.data
        .iter()
        .zip(&b.data)
        .filter(|(x, y)| (*x - *y).abs() > by)
        .count()
}

#[test]
fn light_on_dark_darkens_the_plate_and_saturates_the_stripe_over_circles() {
    let base = frames(&Cell::preset("paper").expect("p"), &opts(1));
    let (cell, o) = varied("paper", &[Variation::LightOnDark], 1);
    let var = frames(&cell, &o);
    for i in 0..base.board.len() {
        // The plate is most of the board's image: its median falls with its albedo (0.06
        // against paper's light print), far below a third.
        let (mb, mv) = (median(&base.board[i]), median(&var.board[i]));
        assert!(mv < 0.3 * mb, "view {i}: median {mv:.1} against {mb:.1}");
        // The laser's exposure is 2.5 × the preset's, for the dark plate: the brightest stripe
        // light (on the bright circles, albedo 0.92 against paper's light print) rises with it.
        let gain = max(&var.laser[i]) / max(&base.laser[i]);
        assert!((2.0..3.0).contains(&gain), "view {i}: laser ×{gain:.2}");
    }
    // Where the sheet meets the circles near head-on, the stripe passes full scale (the
    // written file clips it).
    let clipped = |f: &Frame| f.data.iter().filter(|&&x| x >= 255.0).count();
    let n: Vec<usize> = var.stripe.iter().map(clipped).collect();
    assert!(n.iter().any(|&n| n > 20), "clipped pixels per view {n:?}");
    assert!(
        base.stripe.iter().all(|f| clipped(f) == 0),
        "the preset itself clips"
    );
}

#[test]
fn dim_ambient_lowers_the_stripe_images_ambient_light_only() {
    let base = frames(&Cell::preset("wide").expect("w"), &opts(2));
    let (cell, o) = varied("wide", &[Variation::DimAmbient], 2);
    let var = frames(&cell, &o);
    for i in 0..base.board.len() {
        // Board images are untouched; the stripe images' ambient falls to 15% (its own
        // gradient moves the median by a few per cent of that).
        assert_eq!(
            differing(&base.board[i], &var.board[i], 1e-9),
            0,
            "view {i}"
        );
        let ratio = median(&var.stripe[i]) / median(&base.stripe[i]);
        assert!(
            (0.10..0.20).contains(&ratio),
            "view {i}: ambient ×{ratio:.3}"
        );
    }
}

#[test]
fn off_board_moves_the_stripe_where_it_leaves_the_board_and_nowhere_else() {
    // Lit: more than 2 grey levels of laser light (the dark plate under the sheet gives ~10).
    let lit = |f: &Frame| -> Vec<bool> { f.data.iter().map(|&x| x > 2.0).collect() };
    for preset in ["paper", "wide"] {
        let base = frames(&Cell::preset(preset).expect("preset"), &opts(3));
        let (cell, o) = varied(preset, &[Variation::OffBoard], 3);
        let var = frames(&cell, &o);
        let mut moved = Vec::new();
        for v in 0..base.laser.len() {
            let (b, x) = (lit(&base.laser[v]), lit(&var.laser[v]));
            let both = b.iter().zip(&x).filter(|(b, x)| **b && **x).count();
            let only_var = b.iter().zip(&x).filter(|(b, x)| !**b && **x).count();
            // On the board the sheet meets the same surface: most of the stripe stays put.
            assert!(
                both > 1000,
                "{preset} view {v}: {both} stripe pixels in common"
            );
            moved.push(only_var);
        }
        // Where the stripe leaves the plate within the image (not in every view: the plate
        // reaches 1.5 pitches past the circles), it falls on the table 15% of the viewing
        // distance further on.
        assert!(
            moved.iter().any(|&n| n > 30),
            "{preset}: stripe pixels off the board per view {moved:?}"
        );
    }
}

#[test]
fn the_sphere_in_view_and_the_occluder_hide_part_of_the_scene() {
    let base = frames(&Cell::preset("paper").expect("p"), &opts(4));
    for v in [Variation::SphereInView, Variation::Occluder] {
        let (cell, o) = varied("paper", &[v], 4);
        let var = frames(&cell, &o);
        let hidden: Vec<usize> = (0..base.board.len())
            .map(|i| differing(&base.board[i], &var.board[i], 10.0))
            .collect();
        // A ball of 0.8 pitch (occluder) or the 44.9 mm sphere covers hundreds of pixels in
        // the views that see it (not every view: they frame the board).
        assert!(
            hidden.iter().any(|&n| n > 200),
            "{}: pixels changed per view {hidden:?}",
            v.name()
        );
        // The occluder, over the board, catches the laser somewhere in the session (the
        // sphere beside the board only in the views whose sheet passes it).
        let caught: usize = (0..base.laser.len())
            .map(|i| differing(&base.laser[i], &var.laser[i], 5.0))
            .sum();
        if v == Variation::Occluder {
            assert!(
                caught > 20,
                "{}: laser changed in {caught} pixels",
                v.name()
            );
        }
    }
}

#[test]
fn the_ghost_adds_a_weaker_parallel_stripe() {
    let base = frames(&Cell::preset("wide").expect("w"), &opts(5));
    let (cell, o) = varied("wide", &[Variation::Ghost], 5);
    let var = frames(&cell, &o);
    for i in 0..base.laser.len() {
        let (b, x) = (&base.laser[i], &var.laser[i]);
        let peak = max(b);
        // New light where the main sheet is dark, at about 30% of its brightness.
        let ghost: Vec<f64> = (0..b.data.len())
            .filter(|&k| b.data[k] < 0.01 * peak)
            .map(|k| x.data[k])
            .filter(|&g| g > 0.05 * peak)
            .collect();
        let brightest = ghost.iter().copied().fold(0.0, f64::max) / peak;
        assert!(ghost.len() > 100, "view {i}: {} ghost pixels", ghost.len());
        assert!(
            (0.15..0.45).contains(&brightest),
            "view {i}: ghost at {brightest:.2} of the stripe"
        );
    }
}

#[test]
fn blur_softens_edges_and_vignetting_darkens_the_corners() {
    let cell0 = Cell::preset("paper").expect("p");
    let base = frames(&cell0, &opts(6));
    let (cell, o) = varied("paper", &[Variation::Blur], 6);
    let var = frames(&cell, &o);
    let energy = |f: &Frame| -> f64 {
        let mut e = 0.0;
        for v in 0..f.height {
            for u in 1..f.width {
                e += (f.at(u, v) - f.at(u - 1, v)).powi(2);
            }
        }
        e
    };
    let (fb, fv) = (&base.board[0], &var.board[0]);
    // Before the optics blur, only the vignetting differs: ×1 on the axis, cos⁴ of the field
    // angle at the corner (paper: 20.7° at the image's corner, 0.765).
    let ratio = |u: usize, v: usize| fv.at(u, v) / fb.at(u, v);
    let (cx, cy) = (fb.width / 2, fb.height / 2);
    assert!(ratio(cx, cy) > 0.99, "centre ×{:.3}", ratio(cx, cy));
    let corner = ratio(0, 0);
    assert!((0.70..0.82).contains(&corner), "corner ×{corner:.3}");
    let eb = energy(&render::blur(fb, cell0.look.blur_sigma_px));
    let ev = energy(&render::blur(fv, cell.look.blur_sigma_px));
    // Three times the blur: edges spread over three times the width, their gradient energy
    // falls by about that factor.
    assert!(ev < 0.5 * eb, "gradient energy {ev:.3e} against {eb:.3e}");
}

#[test]
fn steep_tilt_views_the_board_45_to_60_degrees_off_its_normal() {
    let tilt = |preset: &str, vs: &[Variation]| -> Vec<f64> {
        let (cell, o) = varied(preset, vs, 7);
        let p = plan(&cell, &o).expect("plan");
        p.views
            .iter()
            .map(|v| {
                let axis_w = v.inverse().rotation * Vector3::z();
                axis_w.z.clamp(-1.0, 1.0).acos().to_degrees()
            })
            .collect()
    };
    for t in tilt("wide", &[]) {
        assert!(
            (15.0 - 1e-9..=35.0 + 1e-9).contains(&t),
            "preset tilt {t:.2}°"
        );
    }
    for t in tilt("wide", &[Variation::SteepTilt]) {
        assert!(
            (45.0 - 1e-9..=60.0 + 1e-9).contains(&t),
            "steep tilt {t:.2}°"
        );
    }
}

/// A written session (in its own temporary folder, kept as long as the result) and its reading.
fn written(
    preset: &str,
    vs: &[Variation],
    seed: u64,
    f: impl FnOnce(&mut Options),
) -> (tempfile::TempDir, Session) {
    let (cell, mut o) = varied(preset, vs, seed);
    o.poses = 3;
    f(&mut o);
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = write_session(&cell, &o, tmp.path()).expect("simulate");
    let s = Session::read(&dir).expect("the varied session passes the reader");
    (tmp, s)
}

fn luma(path: &Path) -> image::ImageBuffer<image::Luma<u16>, Vec<u16>> {
    image::open(path).expect("decode").into_luma16()
}

#[test]
fn file_variations_write_what_they_say_and_the_reader_accepts_them() {
    // 16-bit: levels beyond 255 (8-bit × 257).
    let (_t, s) = written("paper", &[Variation::Bits16], 8, |_| {});
    let img = luma(&s.poses[0].board_image);
    assert!(img.pixels().any(|p| p.0[0] > 255), "16-bit levels");

    // JPEG: JFIF files at camera quality, within a few grey levels of the PNG.
    let (_tp, png) = written("paper", &[], 8, |_| {});
    let (_tj, jpg) = written("paper", &[Variation::Jpeg], 8, |_| {});
    let path = &jpg.poses[0].board_image;
    assert_eq!(path.extension().and_then(|e| e.to_str()), Some("jpg"));
    let bytes = std::fs::read(path).expect("read");
    assert_eq!(&bytes[..3], &[0xFF, 0xD8, 0xFF], "JPEG SOI");
    let (a, b) = (
        image::open(&png.poses[0].board_image)
            .expect("png")
            .into_luma8(),
        image::open(path).expect("jpg").into_luma8(),
    );
    let mad = a
        .pixels()
        .zip(b.pixels())
        .map(|(p, q)| (f64::from(p.0[0]) - f64::from(q.0[0])).abs())
        .sum::<f64>()
        / f64::from(a.width() * a.height());
    // Same noise seed: what differs is the compression (nonzero) at quality 92 (small).
    assert!(
        (0.2..3.0).contains(&mad),
        "JPEG differs by {mad:.2} grey levels"
    );

    // Small and large: the sensor's pixel count (and, in truth.yaml, its focal lengths).
    let base = &png.meta;
    for (v, k) in [(Variation::Small, 0.5), (Variation::Large, 1.5)] {
        let (_t, s) = written("paper", &[v], 8, |_| {});
        let c = &s.meta;
        assert_eq!(c.width, (f64::from(base.width) * k).round() as u32);
        assert_eq!(c.height, (f64::from(base.height) * k).round() as u32);
        let img = luma(&s.poses[0].board_image);
        assert_eq!((img.width(), img.height()), (c.width, c.height));
    }
}

#[test]
fn noise_4x_quadruples_the_pixel_noise() {
    // Against a noise-free session of the same seed: the difference is the noise alone (with
    // rounding, ±0.29 levels, which shrinks the ratio from 4 to about 3.9 at σ = 1.5).
    let (_tc, clean) = written("paper", &[], 9, |o| {
        o.pixel_sigma = 0.0;
        o.stripe = false;
    });
    let sd = |vs: &[Variation]| -> f64 {
        let (_t, s) = written("paper", vs, 9, |o| o.stripe = false);
        let (a, b) = (
            luma(&s.poses[0].board_image),
            luma(&clean.poses[0].board_image),
        );
        let d: Vec<f64> = a
            .pixels()
            .zip(b.pixels())
            .map(|(p, q)| f64::from(p.0[0]) - f64::from(q.0[0]))
            .collect();
        let n = d.len() as f64;
        let m = d.iter().sum::<f64>() / n;
        (d.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt()
    };
    let ratio = sd(&[Variation::Noise4]) / sd(&[]);
    assert!((3.5..4.3).contains(&ratio), "noise ×{ratio:.2}");
}

#[test]
fn every_variation_parses_by_name_and_docs_state_its_physics_verbatim() {
    let doc = include_str!("../../docs/simulator.md");
    for v in VARIATIONS {
        assert_eq!(Variation::parse(v.name()).expect("parse"), *v);
        let row = format!("| `{}` | {} |", v.name(), v.physics());
        assert!(doc.contains(&row), "docs/simulator.md lacks the row\n{row}");
    }
    assert!(Variation::parse("sunny").is_err());
}
