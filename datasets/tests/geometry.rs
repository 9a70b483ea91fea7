//! The renderer's geometry against truth, without noise: blob centroids against the exact
//! centroid of each projected circle's image area, stripe pixels against the board plane, and
//! scan pixels against the sphere and the table.

use nalgebra::{Point3, Vector2, Vector3};
use robocal_core::camera::Camera;
use robocal_core::geometry::Iso3;
use robocal_datasets::preset::Cell;
use robocal_datasets::render::{self, Frame, RayLut};
use robocal_datasets::rng::Rng;
use robocal_datasets::scene;

fn cells() -> Vec<Cell> {
    ["paper", "wide"]
        .iter()
        .map(|p| Cell::preset(p).expect("preset"))
        .collect()
}

/// Exact centroid of the image area of circle (r, c): the projected boundary as a fine polygon
/// (4096 vertices through the exact forward model), centroid by the shoelace formula.
fn exact_area_centroid(cell: &Cell, pose: &Iso3, r: u32, c: u32) -> Vector2<f64> {
    let t = &cell.target;
    let rad = t.circle_diameter_mm(r, c) / 2.0;
    let (cx, cy) = (f64::from(c) * t.pitch_mm, f64::from(r) * t.pitch_mm);
    let n = 4096;
    let pts: Vec<Vector2<f64>> = (0..n)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            let p = pose * Point3::new(cx + rad * a.cos(), cy + rad * a.sin(), 0.0);
            cell.camera.project(&p).expect("in front")
        })
        .collect();
    let (mut area, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for k in 0..n {
        let (p, q) = (pts[k], pts[(k + 1) % n]);
        let cross = p.x * q.y - q.x * p.y;
        area += cross;
        sx += (p.x + q.x) * cross;
        sy += (p.y + q.y) * cross;
    }
    Vector2::new(sx / (3.0 * area), sy / (3.0 * area))
}

/// Gravity centroid of the blob of circle (r, c) in a noise-free board image: weights are the
/// ink coverage, (paper − I) / (paper − ink), over a window round the projected circle.
fn rendered_centroid(cell: &Cell, frame: &Frame, pose: &Iso3, r: u32, c: u32) -> Vector2<f64> {
    let exact = exact_area_centroid(cell, pose, r, c);
    let look = &cell.look;
    let (ink, paper) = match cell.target.polarity {
        robocal_core::session::Polarity::DarkOnLight => (look.dark_albedo, look.light_albedo),
        robocal_core::session::Polarity::LightOnDark => (look.light_albedo, look.dark_albedo),
    };
    let (ink, paper) = (ink * look.board_level, paper * look.board_level);
    // The window: pixels whose board point lies within the circle's radius plus half the gap to
    // its largest possible neighbour, so it holds all of this blob (blur included: half the gap
    // is ≥ 1 mm, over 10 px) and nothing of the next.
    let t = &cell.target;
    let rad = t.circle_diameter_mm(r, c) / 2.0;
    let largest = t.markers.as_ref().map_or(t.diameter_mm, |m| m.diameter_mm) / 2.0;
    let rho = rad + (t.pitch_mm - rad - largest) / 2.0;
    let (cx, cy) = (f64::from(c) * t.pitch_mm, f64::from(r) * t.pitch_mm);
    let pose_world_cam = pose.inverse();
    let on_board = |u: f64, v: f64| -> Vector2<f64> {
        let ray = cell.camera.ray(Vector2::new(u, v)).expect("undistort");
        let o = pose_world_cam.translation.vector;
        let d = pose_world_cam.rotation * ray;
        let p = o + d * (-o.z / d.z);
        Vector2::new(p.x, p.y)
    };
    let k = &cell.camera.intrinsics;
    let z = (pose * Point3::new(cx, cy, 0.0)).z;
    let reach = (2.0 * rho * k.fu.max(k.fv) / z).ceil() as i64;
    let (mut w, mut su, mut sv) = (0.0, 0.0, 0.0);
    let (uc, vc) = (exact.x.round() as i64, exact.y.round() as i64);
    // Views keep every circle 8 px inside the image; the window may be clipped by its border.
    let (umax, vmax) = (frame.width as i64 - 1, frame.height as i64 - 1);
    for v in (vc - reach).max(0)..=(vc + reach).min(vmax) {
        for u in (uc - reach).max(0)..=(uc + reach).min(umax) {
            let b = on_board(u as f64, v as f64);
            if ((b.x - cx).powi(2) + (b.y - cy).powi(2)).sqrt() > rho {
                continue;
            }
            let cov = (paper - frame.at(u as usize, v as usize)) / (paper - ink);
            w += cov;
            su += cov * u as f64;
            sv += cov * v as f64;
        }
    }
    Vector2::new(su / w, sv / w)
}

fn views(cell: &Cell, n: usize, seed: u64) -> Vec<Iso3> {
    scene::calibration_views(cell, n, &mut Rng::new(seed, 0), &|_| true).expect("views")
}

fn clean(cell: &Cell) -> Cell {
    let mut c = cell.clone();
    c.look.gradient = [0.0, 0.0];
    c
}

#[test]
fn blob_centroids_match_the_exact_area_centroid() {
    for cell in cells().iter().map(clean) {
        let lut = RayLut::new(&cell.camera, cell.width, cell.height).expect("lut");
        for (i, pose) in views(&cell, 3, 11).iter().enumerate() {
            let frame = render::board_image(&cell, &lut, pose, &[]);
            // Defocus blur with a symmetric kernel must not move centroids either.
            let blurred = render::blur(&frame, cell.look.blur_sigma_px);
            let mut worst: f64 = 0.0;
            for r in 0..cell.target.rows {
                for c in 0..cell.target.cols {
                    let exact = exact_area_centroid(&cell, pose, r, c);
                    for f in [&frame, &blurred] {
                        let e = (rendered_centroid(&cell, f, pose, r, c) - exact).norm();
                        worst = worst.max(e);
                    }
                }
            }
            eprintln!(
                "{} view {i}: worst blob centroid error {worst:.5} px",
                cell.preset
            );
            // The bound: < 0.01 px without noise.
            assert!(
                worst < 0.01,
                "{} view {i}: worst blob centroid error {worst:.5} px",
                cell.preset
            );
        }
    }
}

/// Where the laser sheet's centre (δ = 0) crosses each row: the intensity there is a Gaussian
/// in δ, so the peak is found by a parabola through log-intensity at the maximum pixel and its
/// two neighbours (exact for a Gaussian profile, and barely moved by the perspective warp of
/// the profile, unlike a centroid, which the warp skews).
fn row_peaks(laser: &Frame) -> Vec<Vector2<f64>> {
    let mut out = Vec::new();
    for v in 0..laser.height {
        let (mut best, mut bu) = (0.0, 0);
        for u in 0..laser.width {
            if laser.at(u, v) > best {
                best = laser.at(u, v);
                bu = u;
            }
        }
        if best < 20.0 || bu < 2 || bu + 2 >= laser.width {
            continue;
        }
        let (lo, hi) = (bu - 1, bu + 1);
        if (lo..=hi).any(|u| laser.at(u, v) <= 0.0) {
            continue;
        }
        // Fit ln I = a + b·x + c·x² with x = u − bu.
        let mut ata = nalgebra::Matrix3::zeros();
        let mut atb = Vector3::zeros();
        for u in lo..=hi {
            let x = u as f64 - bu as f64;
            let row = Vector3::new(1.0, x, x * x);
            ata += row * row.transpose();
            atb += row * laser.at(u, v).ln();
        }
        let Some(sol) = ata.lu().solve(&atb) else {
            continue;
        };
        if sol[2] >= 0.0 {
            continue;
        }
        out.push(Vector2::new(bu as f64 - sol[1] / (2.0 * sol[2]), v as f64));
    }
    // A row measures the stripe only where the stripe crosses it steeply: drop peaks whose
    // neighbours in the rows above and below sit more than 3 pixels away.
    let steep = |i: usize| {
        let near = |j: usize| {
            out.get(j).is_some_and(|q: &Vector2<f64>| {
                (q.y - out[i].y).abs() == 1.0 && (q.x - out[i].x).abs() < 3.0
            })
        };
        i > 0 && near(i - 1) && near(i + 1)
    };
    (0..out.len())
        .filter(|&i| steep(i))
        .map(|i| out[i])
        .collect()
}

/// Ray through pixel `uv` intersected with the laser plane, in the camera frame.
fn triangulate(cell: &Cell, camera: &Camera, uv: Vector2<f64>) -> Vector3<f64> {
    let ray = camera.ray(uv).expect("undistort");
    let s = -cell.laser_plane.d_mm / cell.laser_plane.normal.dot(&ray);
    ray * s
}

/// Whether a board point (camera frame) lies within the laser profile's reach of a circle edge,
/// where the albedo steps under the profile and its peak no longer marks the sheet's centre.
fn near_print_edge(cell: &Cell, pose: &Iso3, p_c: &Vector3<f64>) -> bool {
    let p_w = pose.inverse() * Point3::from(*p_c);
    let t = &cell.target;
    let (cc, rr) = ((p_w.x / t.pitch_mm).round(), (p_w.y / t.pitch_mm).round());
    let (cc, rr) = (
        cc.clamp(0.0, f64::from(t.cols - 1)),
        rr.clamp(0.0, f64::from(t.rows - 1)),
    );
    let dist = ((p_w.x - cc * t.pitch_mm).powi(2) + (p_w.y - rr * t.pitch_mm).powi(2)).sqrt();
    let m = render::BOARD_MARGIN_PITCHES * t.pitch_mm;
    let (w, h) = (
        f64::from(t.cols - 1) * t.pitch_mm,
        f64::from(t.rows - 1) * t.pitch_mm,
    );
    let border = (p_w.x + m)
        .min(w + m - p_w.x)
        .min(p_w.y + m)
        .min(h + m - p_w.y)
        .abs();
    let edge = (dist - t.circle_diameter_mm(rr as u32, cc as u32) / 2.0)
        .abs()
        .min(border);
    // The profile spans about ±3σ of the sheet on the board, stretched by the incidence.
    edge < 8.0 * cell.look.sheet_sigma_mm + 0.1
}

#[test]
fn stripe_pixels_triangulate_onto_the_board_plane() {
    for cell in cells() {
        let lut = RayLut::new(&cell.camera, cell.width, cell.height).expect("lut");
        for (i, pose) in views(&cell, 3, 5).iter().enumerate() {
            let (_, laser) = render::stripe_image(&cell, &lut, pose, &[]);
            let normal_c = pose.rotation * Vector3::z();
            let d_c = -normal_c.dot(&pose.translation.vector);
            let (mut worst, mut used): (f64, usize) = (0.0, 0);
            for uv in row_peaks(&laser) {
                let p_c = triangulate(&cell, &cell.camera, uv);
                // Skip rows where the stripe crosses a circle's edge (albedo steps under the profile).
                if near_print_edge(&cell, pose, &p_c) {
                    continue;
                }
                worst = worst.max((normal_c.dot(&p_c) + d_c).abs());
                used += 1;
            }
            assert!(
                used > 100,
                "{} view {i}: only {used} stripe rows",
                cell.preset
            );
            eprintln!(
                "{} view {i}: stripe points off the board plane ≤ {worst:.5} mm ({used} rows)",
                cell.preset
            );
            // The bound: < 0.005 mm.
            assert!(
                worst < 0.005,
                "{} view {i}: stripe point {worst:.5} mm off the board plane",
                cell.preset
            );
        }
    }
}

/// Whether a table point sits within 1 mm of the sphere's outline as seen from the camera or
/// of its shadow's edge as seen from the projector: there the profile is cut off.
fn near_sphere_outline(
    cell: &Cell,
    p: &Vector3<f64>,
    centre_c: &Vector3<f64>,
    radius: f64,
) -> bool {
    let miss = |from: &Vector3<f64>| {
        let dir = (p - from).normalize();
        let oc = centre_c - from;
        (oc - dir * oc.dot(&dir)).norm()
    };
    let projector = render::projector_position(cell);
    miss(&Vector3::zeros()) < radius + 1.0 || miss(&projector) < radius + 1.0
}

/// The laser image divided by the cosine of incidence from the projector at each pixel's
/// surface point (found here independently: exact ray, sphere, table), leaving the sheet's own
/// Gaussian profile across its plane. On a curved surface lit obliquely that cosine changes
/// across the stripe and drags its intensity peak off the sheet's centre by up to 0.02 mm
/// (`wide`, incidence cosine 0.2–0.5): a real stripe-centre bias for the pipeline to model,
/// not a fault of the geometry, so the geometry is checked without it.
fn sheet_profile(
    cell: &Cell,
    laser: &Frame,
    centre_c: &Vector3<f64>,
    radius: f64,
    table_n: &Vector3<f64>,
    table_d: f64,
) -> Frame {
    let projector = render::projector_position(cell);
    let mut data = laser.data.clone();
    for v in 0..laser.height {
        for u in 0..laser.width {
            let i = v * laser.width + u;
            if data[i] <= 0.0 {
                continue;
            }
            let ray = cell
                .camera
                .ray(Vector2::new(u as f64, v as f64))
                .expect("undistort");
            let t_table = -table_d / table_n.dot(&ray);
            // Nearest root of |s·ray − c|² = R².
            let (a, b, c) = (
                ray.norm_squared(),
                ray.dot(centre_c),
                centre_c.norm_squared() - radius * radius,
            );
            let disc = b * b - a * c;
            let t_sphere = (disc >= 0.0)
                .then(|| (b - disc.sqrt()) / a)
                .filter(|t| *t > 0.0 && *t < t_table);
            let (p, normal) = match t_sphere {
                Some(t) => (ray * t, (ray * t - centre_c) / radius),
                None => (ray * t_table, -table_n),
            };
            let cos_inc = normal.dot(&(projector - p).normalize());
            data[i] = if cos_inc > 0.05 {
                data[i] / cos_inc
            } else {
                0.0
            };
        }
    }
    Frame {
        width: laser.width,
        height: laser.height,
        data,
    }
}

#[test]
fn scan_pixels_triangulate_onto_the_sphere_and_the_table() {
    for cell in cells() {
        let lut = RayLut::new(&cell.camera, cell.width, cell.height).expect("lut");
        let radius = cell.reference.diameter_mm / 2.0;
        let centre_w = cell.sphere_center_world(radius);
        let frames = scene::scan_views(&cell, &centre_w, radius, 7);
        let (mut sphere_pts, mut table_pts) = (0, 0);
        let (mut worst_sphere, mut worst_table): (f64, f64) = (0.0, 0.0);
        for (k, pose) in frames.iter().enumerate() {
            let (_, laser) = render::scan_image(&cell, &lut, pose, &centre_w, radius);
            let centre_c = (pose * Point3::from(centre_w)).coords;
            let table_n = pose.rotation * Vector3::z();
            let table_d = -table_n.dot(&pose.translation.vector);
            let sheet = sheet_profile(&cell, &laser, &centre_c, radius, &table_n, table_d);
            for uv in row_peaks(&sheet) {
                let p = triangulate(&cell, &cell.camera, uv);
                let on_sphere = ((p - centre_c).norm() - radius).abs();
                let on_table = (table_n.dot(&p) + table_d).abs();
                // Keep points seen at least 30° and lit at least 25° off grazing: nearer the
                // outline the foreshortened profile is warped too strongly for a 3-pixel peak
                // fit, and nearer the shadow terminator it is cut off (real stripe-centre
                // biases, which the pipeline, not this geometry test, has to face).
                let normal = (p - centre_c).normalize();
                let to_projector = (render::projector_position(&cell) - p).normalize();
                let grazing =
                    normal.dot(&(-p.normalize())) < 0.5 || normal.dot(&to_projector) < 0.42;
                if on_sphere < 0.5 && !grazing && on_table > 1.0 {
                    worst_sphere = worst_sphere.max(on_sphere);
                    assert!(
                        on_sphere < 0.005,
                        "{} frame {k}: scan point {on_sphere:.5} mm off the sphere",
                        cell.preset
                    );
                    sphere_pts += 1;
                } else if on_table < 0.5
                    && !near_sphere_outline(&cell, &p, &centre_c, radius)
                    && !near_print_edge(&cell, pose, &p)
                {
                    worst_table = worst_table.max(on_table);
                    assert!(
                        on_table < 0.005,
                        "{} frame {k}: scan point {on_table:.5} mm off the table",
                        cell.preset
                    );
                    table_pts += 1;
                }
            }
        }
        eprintln!(
            "{}: scan points off the sphere ≤ {worst_sphere:.5} mm ({sphere_pts}), off the table ≤ {worst_table:.5} mm ({table_pts})",
            cell.preset
        );
        assert!(
            sphere_pts > 200,
            "{}: only {sphere_pts} sphere points",
            cell.preset
        );
        assert!(
            table_pts > 20,
            "{}: only {table_pts} table points",
            cell.preset
        );
    }
}

#[test]
fn views_are_well_spread_and_see_the_front() {
    for cell in cells() {
        let vs = views(&cell, 8, 3);
        for (i, a) in vs.iter().enumerate() {
            // docs/session-format.md: the camera centre has z_w < 0 and t_z > 0 (no mirrored board).
            let c_w = a.inverse().translation.vector;
            assert!(
                c_w.z < 0.0 && a.translation.vector.z > 0.0,
                "{} view {i}: camera behind the board",
                cell.preset
            );
            let axis_w = a.rotation.inverse() * Vector3::z();
            let tilt = axis_w.z.acos().to_degrees();
            // 15–35° off the board normal, as asked; jitter of the aim point allows ±2°.
            assert!(
                (13.0..=37.0).contains(&tilt),
                "{} view {i}: tilt {tilt:.1}°",
                cell.preset
            );
        }
        // Relative rotations about well-spread axes: the smallest singular value of the stacked
        // unit axes of consecutive relative rotations is far from zero (not all parallel).
        let axes: Vec<Vector3<f64>> = vs
            .windows(2)
            .map(|w| {
                (w[1].rotation * w[0].rotation.inverse())
                    .scaled_axis()
                    .normalize()
            })
            .collect();
        let m = nalgebra::DMatrix::from_fn(axes.len(), 3, |r, c| axes[r][c]);
        let sv = m.svd(false, false).singular_values;
        assert!(
            sv.min() > 0.5,
            "{}: relative rotation axes nearly degenerate, singular values {sv:?}",
            cell.preset
        );
    }
}
