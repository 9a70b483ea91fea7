//! The solvers on exact synthetic data (truth to ~1e-9), on noisy data (against the noise)
//! and on degenerate input (an error that says why).

use nalgebra::{Point3, Vector2, Vector3};
use robocal_core::camera::{Camera, Distortion, Intrinsics};
use robocal_core::centroid_bias;
use robocal_core::geometry::{Iso3, Plane, iso_from_rotvec, pose_difference};
use robocal_core::observation::ViewObs;
use robocal_core::solve::joint::{self as joint_refine, Observations, Start};
use robocal_core::solve::params::DistortionModel;
use robocal_core::solve::pose as extrinsics;
use robocal_stages::{handeye, intrinsics, laser_plane, sphere_fit};

const PITCH: f64 = 5.0;
const RADIUS: f64 = 1.25;

fn camera() -> Camera {
    Camera {
        intrinsics: Intrinsics {
            fu: 1271.65,
            fv: 1322.52,
            u0: 346.14,
            v0: 262.60,
        },
        distortion: Distortion {
            k1: -0.12,
            k2: 0.05,
            p1: 0.001,
            p2: -0.0005,
        },
    }
}

fn hand_eye() -> Iso3 {
    iso_from_rotvec(
        Vector3::new(-0.3087, 0.2362, 3.0369),
        Vector3::new(29.19, 5.37, 62.64),
    )
}

fn robot_world() -> Iso3 {
    iso_from_rotvec(
        Vector3::new(std::f64::consts::PI, 0.0, 0.0),
        Vector3::new(400.0, 0.0, -350.0),
    )
}

fn plane() -> (Vector3<f64>, f64) {
    (
        Vector3::new(0.628974, -0.049198, 0.775868).normalize(),
        -79.8728,
    )
}

/// Board poses: the camera 110 mm from the board centre, tilted 15–35° about varied axes.
fn board_poses(n: usize) -> Vec<Iso3> {
    let centre = Vector3::new(4.0 * PITCH, 3.0 * PITCH, 0.0);
    (0..n)
        .map(|i| {
            let az = i as f64 * 2.399963;
            let tilt = (15.0 + 20.0 * (i as f64 / n.max(2) as f64)).to_radians();
            let axis = Vector3::new(az.cos(), az.sin(), 0.0);
            let roll = iso_from_rotvec(
                Vector3::new(0.0, 0.0, 0.3 * (i as f64).sin()),
                Vector3::zeros(),
            );
            let r = iso_from_rotvec(axis * tilt, Vector3::zeros()) * roll;
            // p_c = R·(p_w − centre) + (0, 0, 110)
            let rot = r.rotation;
            Iso3::from_parts((Vector3::new(0.0, 0.0, 110.0) - rot * centre).into(), rot)
        })
        .collect()
}

fn grid() -> Vec<Vector2<f64>> {
    (0..7)
        .flat_map(|r| (0..9).map(move |c| Vector2::new(c as f64 * PITCH, r as f64 * PITCH)))
        .collect()
}

/// Exact circle observations: the projected centre plus its perspective bias.
fn views(cam: &Camera, poses: &[Iso3], with_bias: bool) -> Vec<ViewObs> {
    poses
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let world = grid();
            let pixel = world
                .iter()
                .map(|w| {
                    let q = cam
                        .project(&(a * Point3::new(w.x, w.y, 0.0)))
                        .expect("in front");
                    if with_bias {
                        q + centroid_bias::offset(cam, a, *w, RADIUS).expect("in front")
                    } else {
                        q
                    }
                })
                .collect();
            ViewObs {
                pose: i,
                radius_mm: if with_bias {
                    vec![RADIUS; world.len()]
                } else {
                    Vec::new()
                },
                world_mm: world,
                pixel,
            }
        })
        .collect()
}

/// Exact stripe pixels: points of the line where the plane cuts each board.
fn stripes(cam: &Camera, poses: &[Iso3], (n, d): (Vector3<f64>, f64)) -> Vec<Vec<Vector2<f64>>> {
    poses
        .iter()
        .map(|a| {
            let m = a.rotation * Vector3::z();
            let p0 = a.translation.vector;
            let dir = n.cross(&m).normalize();
            // A point on both planes: least-norm solution of [n; m]·p = [−d; m·p0].
            let mat = nalgebra::Matrix2x3::from_rows(&[n.transpose(), m.transpose()]);
            let rhs = nalgebra::Vector2::new(-d, m.dot(&p0));
            let base = mat.transpose()
                * (mat * mat.transpose()).try_inverse().expect("planes cross")
                * rhs;
            (-40..=40)
                .filter_map(|k| cam.project(&Point3::from(base + dir * (k as f64 * 0.5))))
                .filter(|q| q.x > 0.0 && q.x < 768.0 && q.y > 0.0 && q.y < 576.0)
                .collect()
        })
        .collect()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

#[test]
fn intrinsics_exact() {
    let cam = camera();
    let poses = board_poses(8);
    for bias in [false, true] {
        let v = views(&cam, &poses, bias);
        let est = intrinsics::estimate(
            &v,
            &intrinsics::Params {
                distortion: DistortionModel::K1K2P1P2,
                centroid_bias: bias,
            },
        )
        .expect("calibrates");
        let (k, t) = (est.camera.intrinsics, cam.intrinsics);
        let (d, dt) = (est.camera.distortion, cam.distortion);
        // Exact data: relative 1e-9 on every parameter (distortion absolute, it is O(0.1)).
        for (a, b) in [(k.fu, t.fu), (k.fv, t.fv), (k.u0, t.u0), (k.v0, t.v0)] {
            assert!(rel(a, b) < 1e-9, "bias {bias}: {a} vs {b}");
        }
        for (a, b) in [(d.k1, dt.k1), (d.k2, dt.k2), (d.p1, dt.p1), (d.p2, dt.p2)] {
            assert!((a - b).abs() < 1e-9, "bias {bias}: {a} vs {b}");
        }
        for (p, q) in est.poses.iter().zip(&poses) {
            let (r, t) = pose_difference(p, q);
            assert!(r < 1e-9 && t < 1e-7, "pose {r} rad {t} mm");
        }
    }
}

#[test]
fn extrinsics_exact() {
    let cam = camera();
    let poses = board_poses(3);
    for (v, a) in views(&cam, &poses, false).iter().zip(&poses) {
        let p = extrinsics::estimate(&cam, v).expect("pose");
        let (r, t) = pose_difference(&p, a);
        // 1e-9 relative to the 110 mm stand-off.
        assert!(r < 1e-9 && t < 1.1e-7, "{r} rad {t} mm");
    }
}

fn robot_of(poses: &[Iso3]) -> Vec<Iso3> {
    // Z = T_i·X·A_i  ⇒  T_i = Z·A_i⁻¹·X⁻¹.
    poses
        .iter()
        .map(|a| robot_world() * a.inverse() * hand_eye().inverse())
        .collect()
}

#[test]
fn handeye_exact_and_joint_refine_exact() {
    let cam = camera();
    let poses = board_poses(8);
    let robot = robot_of(&poses);
    let (x, z) = handeye::linear(&robot, &poses, &handeye::Params::default()).expect("AX = ZB");
    for (est, truth) in [(x, hand_eye()), (z, robot_world())] {
        let (r, t) = pose_difference(&est, &truth);
        assert!(r < 1e-9 && t < 1e-6, "linear: {r} rad {t} mm");
    }
    // The hand-eye stage (linear, then refined on the images with the camera held).
    {
        let v = views(&cam, &poses, true);
        let out = handeye::solve(
            &cam,
            1e-3,
            &v,
            &robot,
            &poses,
            Point3::new(20.0, 15.0, 0.0),
            &handeye::Params::default(),
        )
        .expect("hand-eye");
        assert!(
            !out.robot_inaccurate && out.chain_rms_px < 1e-9,
            "{}",
            out.chain_rms_px
        );
        let xz = out.refined.hand_eye.expect("X, Z");
        for (est, truth) in [(xz.x, hand_eye()), (xz.z, robot_world())] {
            let (r, t) = pose_difference(&est, &truth);
            assert!(r < 1e-9 && t < 1e-6, "handeye refined: {r} rad {t} mm");
        }
    }
    // Joint refinement from a perturbed start, with exact circles (bias included) and stripes.
    let v = views(&cam, &poses, true);
    let s = stripes(&cam, &poses, plane());
    let mut start_cam = cam;
    start_cam.intrinsics.fu *= 1.002;
    start_cam.distortion.k1 += 0.01;
    let nudge = iso_from_rotvec(
        Vector3::new(0.002, -0.001, 0.001),
        Vector3::new(0.3, -0.2, 0.1),
    );
    let (n, d) = plane();
    let start = Start {
        camera: start_cam,
        hand_eye: Some(hand_eye() * nudge),
        robot_world: Some(nudge * robot_world()),
        poses: poses.clone(),
        plane: Some(Plane {
            normal: (n + Vector3::new(0.003, 0.0, -0.002)).normalize(),
            d_mm: d + 0.2,
        }),
    };
    let obs = Observations {
        views: &v,
        stripes: &s,
        robot: Some(&robot),
        joints: None,
    };
    let r = joint_refine::refine(
        obs,
        &start,
        &joint_refine::Params::default(),
        false,
        "joint_refine",
    )
    .expect("refines");
    let (k, t) = (r.camera.intrinsics, cam.intrinsics);
    for (a, b) in [(k.fu, t.fu), (k.fv, t.fv), (k.u0, t.u0), (k.v0, t.v0)] {
        assert!(rel(a, b) < 1e-9, "{a} vs {b}");
    }
    let xz = r.hand_eye.expect("X, Z");
    for (est, truth) in [(xz.x, hand_eye()), (xz.z, robot_world())] {
        let (rr, tt) = pose_difference(&est, &truth);
        assert!(rr < 1e-9 && tt < 1e-6, "joint: {rr} rad {tt} mm");
    }
    let Plane {
        normal: ne,
        d_mm: de,
    } = r.plane.expect("plane").plane;
    assert!(
        (ne - n).norm() < 1e-9 && rel(de, d) < 1e-9,
        "plane {ne} {de}"
    );
}

#[test]
fn laser_plane_exact_and_noisy() {
    let cam = camera();
    let poses = board_poses(6);
    let ids: Vec<usize> = (0..poses.len()).collect();
    let s = stripes(&cam, &poses, plane());
    let p = laser_plane::Params::default();
    let f = laser_plane::fit(&cam, &poses, &s, &ids, &p).expect("plane");
    let (n, d) = plane();
    assert!(
        (f.plane.normal - n).norm() < 1e-9 && rel(f.plane.d_mm, d) < 1e-9 && f.fit_rms_mm < 1e-9
    );
    assert!(f.dropped.iter().all(Option::is_none), "{:?}", f.dropped);
    // Noisy: 0.1 px across and along (σ) on the stripes, and each board pose off by what its
    // circles leave (0.02 mm and 0.01° σ), over the views of 16 poses with a stripe in view,
    // 12 seeds. No view is taken for a stranger (the errors are every view's alike), and the
    // plane moves by the noise only.
    let many = board_poses(16);
    let s16 = stripes(&cam, &many, plane());
    let ids16: Vec<usize> = (0..many.len()).collect();
    for seed in 0..12 {
        let mut rng = Normal(100 + seed);
        let noisy: Vec<Vec<Vector2<f64>>> = s16
            .iter()
            .map(|v| {
                v.iter()
                    .map(|q| q + Vector2::new(rng.draw(), rng.draw()) * 0.1)
                    .collect()
            })
            .collect();
        let off: Vec<Iso3> = many
            .iter()
            .map(|a| {
                let rot = Vector3::new(rng.draw(), rng.draw(), rng.draw()) * 0.01f64.to_radians();
                let t = Vector3::new(rng.draw(), rng.draw(), rng.draw()) * 0.02;
                iso_from_rotvec(rot, t) * a
            })
            .collect();
        let f = laser_plane::fit(&cam, &off, &noisy, &ids16, &p).expect("plane");
        assert!(
            f.dropped.iter().all(Option::is_none),
            "seed {seed}: {:?}",
            f.dropped
        );
        // The board errors tilt each view's line: the normal moves by 1.1e-3 RMS over these
        // seeds (measured; worst 2.8e-3), so 5e-3 is the noise's, not a tuned bound.
        assert!(
            (f.plane.normal - n).norm() < 5e-3,
            "seed {seed}: {}",
            f.plane.normal
        );
    }
    // Pose 2's stripe image is pose 4's: its line lies on pose 2's board plane but off the
    // laser plane. It is left out, named, and the plane is exact from the others.
    let mut swapped = s.clone();
    swapped[2] = s[4].clone();
    let f = laser_plane::fit(&cam, &poses, &swapped, &ids, &p).expect("plane");
    assert!(
        (f.plane.normal - n).norm() < 1e-9 && rel(f.plane.d_mm, d) < 1e-9,
        "{:?}",
        f.plane
    );
    for (v, why) in f.dropped.iter().enumerate() {
        assert_eq!(why.is_some(), v == 2, "view {v}: {why:?}");
    }
    assert!(
        f.dropped[2]
            .as_ref()
            .is_some_and(|w| w.reason.contains("another pose"))
    );
    assert!(f.kept[2].is_empty());
    // Half the stripes lit by another plane (light on something else): as many views agree on
    // each plane, no strict majority on either, and the error names the poses left out. The
    // other plane: the laser's turned by 4° about a line near the board's centre, so that its
    // stripes stay in the images; the views where both planes' stripes are in view.
    let centre = Vector3::new(0.0, 0.0, 110.0);
    let on_plane = centre - n * (n.dot(&centre) + d);
    let n2 = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 4f64.to_radians()) * n;
    let many = board_poses(16);
    let (good, other) = (
        stripes(&cam, &many, plane()),
        stripes(&cam, &many, (n2, -n2.dot(&on_plane))),
    );
    let both: Vec<usize> = (0..many.len())
        .filter(|&v| good[v].len() >= 10 && other[v].len() >= 10)
        .take(6)
        .collect();
    assert_eq!(both.len(), 6, "six views with both stripes in view");
    let poses6: Vec<Iso3> = both.iter().map(|&v| many[v]).collect();
    let half: Vec<Vec<Vector2<f64>>> = both
        .iter()
        .enumerate()
        .map(|(k, &v)| {
            if k < 3 {
                other[v].clone()
            } else {
                good[v].clone()
            }
        })
        .collect();
    let e = laser_plane::fit(&cam, &poses6, &half, &[10, 11, 12, 13, 14, 15], &p)
        .expect_err("half broken");
    let msg = e.to_string();
    assert!(
        msg.contains("3 of the 6") && msg.contains("too few to tell"),
        "{msg}"
    );
    let named = (10..16)
        .filter(|k| msg.contains(&format!("pose {k} ")))
        .count();
    assert_eq!(named, 3, "{msg}");
    // All poses the same: the lines are one line, the plane is undetermined.
    let same = vec![poses[0]; 4];
    let s1 = stripes(&cam, &same, plane());
    let e = laser_plane::fit(&cam, &same, &s1, &ids[..4], &p).expect_err("degenerate");
    assert!(e.to_string().contains("parallel"), "{e}");
    // No stripe anywhere (laser off).
    let none = vec![Vec::new(); poses.len()];
    let e = laser_plane::fit(&cam, &poses, &none, &ids, &p).expect_err("laser off");
    assert!(e.to_string().contains("laser off"), "{e}");
}

/// A pose whose robot pose is another pose's (a board image of another pose, a row written
/// twice) disagrees with the rest: it is left out and named, and X and Z are exact from the
/// others; with half the poses so, which are right cannot be told, and the stage fails
/// naming each. On noisy robot poses (0.05 mm, 0.01°), no pose is taken for a stranger.
#[test]
fn handeye_leaves_out_a_pose_that_disagrees() {
    let poses = board_poses(10);
    let robot = robot_of(&poses);
    let ids: Vec<usize> = (20..30).collect();
    let centre = Point3::new(20.0, 15.0, 0.0);
    let p = handeye::Params::default();
    let mut wrong = robot.clone();
    wrong[6] = robot[2];
    let ((x, z), dropped) =
        handeye::agreeing(&wrong, &poses, &ids, centre, 0.0, &p).expect("agrees");
    for (v, why) in dropped.iter().enumerate() {
        assert_eq!(why.is_some(), v == 6, "view {v}: {why:?}");
    }
    assert!(
        dropped[6]
            .as_ref()
            .is_some_and(|w| w.reason.contains("disagrees"))
    );
    for (est, truth) in [(x, hand_eye()), (z, robot_world())] {
        let (r, t) = pose_difference(&est, &truth);
        assert!(r < 1e-9 && t < 1e-6, "{r} rad {t} mm");
    }
    // Half the poses shifted by 5 mm and turned by 2°, each its own way.
    let mut half = robot.clone();
    for (k, t) in half.iter_mut().enumerate().take(5) {
        let f = k as f64 + 1.0;
        *t *= iso_from_rotvec(
            Vector3::new(0.02, -0.03 * f, 0.01),
            Vector3::new(5.0, -f, 2.0),
        );
    }
    let e = handeye::agreeing(&half, &poses, &ids, centre, 0.0, &p).expect_err("half broken");
    assert!(e.to_string().contains("too few to tell"), "{e}");
    // Noisy robot poses, 12 seeds.
    for seed in 0..12 {
        let mut rng = Normal(300 + seed);
        let noisy: Vec<Iso3> = robot
            .iter()
            .map(|t| {
                let rot = Vector3::new(rng.draw(), rng.draw(), rng.draw()) * 0.01f64.to_radians();
                let dt = Vector3::new(rng.draw(), rng.draw(), rng.draw()) * 0.05;
                t * iso_from_rotvec(rot, dt)
            })
            .collect();
        let (_, dropped) =
            handeye::agreeing(&noisy, &poses, &ids, centre, 0.0, &p).expect("agrees");
        assert!(
            dropped.iter().all(Option::is_none),
            "seed {seed}: {dropped:?}"
        );
    }
}

#[test]
fn handeye_degenerate_motion() {
    let poses = board_poses(8);
    let robot = robot_of(&poses);
    let p = handeye::Params::default();
    let e = handeye::linear(&robot[..2], &poses[..2], &p).expect_err("two poses");
    assert!(e.to_string().contains("at least 3"), "{e}");
    // Rotations all about one axis (the flange z axis), translations varied.
    let one_axis: Vec<Iso3> = (0..6)
        .map(|i| {
            iso_from_rotvec(
                Vector3::new(0.0, 0.0, 0.3 * i as f64),
                Vector3::new(10.0 * i as f64, 5.0, 0.0),
            )
        })
        .collect();
    let cams: Vec<Iso3> = one_axis
        .iter()
        .map(|t| hand_eye().inverse() * t.inverse() * robot_world())
        .collect();
    let e = handeye::linear(&one_axis, &cams, &p).expect_err("one axis");
    assert!(e.to_string().contains("parallel"), "{e}");
    // Pure translations.
    let shifted: Vec<Iso3> = (0..5)
        .map(|i| {
            iso_from_rotvec(
                Vector3::zeros(),
                Vector3::new(10.0 * i as f64, 0.0, 3.0 * i as f64),
            )
        })
        .collect();
    let e = handeye::linear(&shifted, &shifted, &p).expect_err("no rotation");
    assert!(e.to_string().contains("too little rotation"), "{e}");
}

#[test]
fn intrinsics_noisy_within_reported_uncertainty() {
    let cam = camera();
    let poses = board_poses(8);
    let mut v = views(&cam, &poses, false);
    // Deterministic pseudo-noise of 0.05 px (uniform, σ = 0.05).
    let mut state = 12345u64;
    let mut noise = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.05 * 12f64.sqrt()
    };
    for view in &mut v {
        for p in &mut view.pixel {
            *p += Vector2::new(noise(), noise());
        }
    }
    let est = intrinsics::estimate(
        &v,
        &intrinsics::Params {
            centroid_bias: false,
            ..Default::default()
        },
    )
    .expect("calibrates");
    // The reprojection RMS (of the 2-D distance) recovers the noise: σ·√2·√((n − p)/n).
    assert!(
        (est.rms_px - 0.05 * 2f64.sqrt()).abs() < 0.005,
        "rms {}",
        est.rms_px
    );
    let (k, t) = (est.camera.intrinsics, cam.intrinsics);
    for (j, (a, b)) in [(k.fu, t.fu), (k.fv, t.fv), (k.u0, t.u0), (k.v0, t.v0)]
        .into_iter()
        .enumerate()
    {
        // Four reported standard deviations: fails by chance 1 in 16 000 per parameter.
        assert!(
            (a - b).abs() < 4.0 * est.camera_sd[j],
            "param {j}: {a} vs {b}, sd {}",
            est.camera_sd[j]
        );
    }
}

#[test]
fn sphere_fit_exact_with_table() {
    let c = Point3::new(520.0, 10.0, -327.57);
    let r = 22.4307;
    let mut pts = Vec::new();
    for i in 0..40 {
        for j in 0..30 {
            let (th, ph) = (0.1 + 1.2 * i as f64 / 40.0, j as f64 * 0.2);
            pts.push(c + Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()) * r);
        }
    }
    // A table plane under the sphere, three times as many points.
    for i in 0..3600 {
        pts.push(Point3::new(
            440.0 + (i % 60) as f64 * 3.0,
            -80.0 + (i / 60) as f64 * 3.0,
            c.z - r,
        ));
    }
    let f = sphere_fit::fit(
        &pts,
        None,
        Some(2.0 * r),
        &sphere_fit::Params::default(),
        None,
    )
    .expect("fits");
    assert!((f.center_mm - c).norm() < 1e-9, "{:?}", f.center_mm);
    assert!((f.diameter_mm - 2.0 * r).abs() < 1e-9);
    assert!(f.ps_mm.expect("certified").abs() < 1e-9 && f.pf_mm < 1e-9);
    // Too few points: an error that says so.
    let e = sphere_fit::fit(&pts[..5], None, None, &sphere_fit::Params::default(), None)
        .expect_err("few");
    assert!(e.to_string().contains("at least 10"), "{e}");
}

/// Gaussian draws for the tests (xorshift64*, Box–Muller): the same numbers on every machine.
struct Normal(u64);

impl Normal {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn draw(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

/// A scan of a sphere by 60 frames of 100 points each: frame k's points are an arc where a
/// plane (normal along base x, swept across ±0.9 R) meets the sphere, carried by the flange at
/// readings q_k of the HP3 arm. The readings written are off by `u_k` (drawn with sd
/// `encoder_sd_deg`), which moves the frame's points rigidly; the points get isotropic noise
/// `point_sd_mm`. Returns the points, each point's frame and each frame's joint axes at the
/// written readings.
#[allow(clippy::type_complexity)]
fn encoder_scan(
    c: Point3<f64>,
    r: f64,
    encoder_sd_deg: f64,
    point_sd_mm: f64,
    rng: &mut Normal,
) -> (
    Vec<Point3<f64>>,
    Vec<usize>,
    Vec<[(Vector3<f64>, Vector3<f64>); 6]>,
) {
    let chain = hp3();
    let theta_c = [10.0, 10.0, -20.0, 30.0, -60.0, 40.0];
    let (mut pts, mut frame_of, mut axes) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..60 {
        let t = k as f64 / 59.0;
        let q_true: [f64; 6] = std::array::from_fn(|j| {
            theta_c[j] + chain.rows[j].theta0_deg + if j == 0 { 4.0 * t } else { 0.0 }
        });
        let u: [f64; 6] = std::array::from_fn(|_| encoder_sd_deg * rng.draw());
        let q_written: [f64; 6] = std::array::from_fn(|j| q_true[j] + u[j]);
        let ax = chain.joint_axes(&q_written);
        let moved = chain.pose_base_flange(&q_written) * chain.pose_base_flange(&q_true).inverse();
        let h = r * (1.8 * t - 0.9);
        let rho = (r * r - h * h).sqrt();
        for i in 0..100 {
            let phi = (-70.0 + 140.0 * i as f64 / 99.0_f64).to_radians();
            let p = c + Vector3::new(h, rho * phi.sin(), rho * phi.cos());
            let p = moved * p;
            let noise = Vector3::new(rng.draw(), rng.draw(), rng.draw()) * point_sd_mm;
            pts.push(p + noise);
            frame_of.push(k);
        }
        axes.push(ax);
    }
    (pts, frame_of, axes)
}

#[test]
fn joint_axes_are_the_chains_derivative() {
    // ∂p/∂q_i by central differences of the chain (1e-4°: truncation ~1e-12 mm/°) against
    // `point_jacobian`'s (π/180)·ω_i × (p − o_i), for a point carried 200 mm beyond the flange.
    let chain = hp3();
    let q = [12.0, 25.0, -40.0, 30.0, -60.0, 40.0];
    let p_flange = Point3::new(30.0, -20.0, 200.0);
    let axes = chain.joint_axes(&q);
    let p = chain.pose_base_flange(&q) * p_flange;
    let jac = robocal_core::kinematics::point_jacobian(&axes, &p.coords);
    for (i, (w, _)) in axes.iter().enumerate() {
        let (mut qp, mut qm) = (q, q);
        qp[i] += 1e-4;
        qm[i] -= 1e-4;
        let fd = (chain.pose_base_flange(&qp) * p_flange - chain.pose_base_flange(&qm) * p_flange)
            / 2e-4;
        let model = jac.column(i).into_owned();
        assert!(
            (fd - model).norm() < 1e-7,
            "joint {}: {fd:?} vs {model:?}",
            i + 1
        );
        assert!((w.norm() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn sphere_fit_with_encoder_noise() {
    let c = Point3::new(520.0, 10.0, -327.57);
    let r = 22.4307;
    let params = sphere_fit::Params::default();
    let sigma_deg = 0.005;
    // Exact data (readings as written, no point noise), fitted as if the readings had 0.005° of
    // noise: the sphere to 1e-9 mm, the frames' corrections left at 0.
    let mut rng = Normal(7);
    let (pts, frame_of, axes) = encoder_scan(c, r, 0.0, 0.0, &mut rng);
    let enc = sphere_fit::Encoders {
        sigma_deg,
        frame_of: &frame_of,
        axes: &axes,
    };
    let f = sphere_fit::fit(&pts, None, Some(2.0 * r), &params, Some(&enc)).expect("fits");
    assert!((f.center_mm - c).norm() < 1e-9, "{:?}", f.center_mm - c);
    assert!(
        (f.diameter_mm - 2.0 * r).abs() < 1e-9,
        "{}",
        f.diameter_mm - 2.0 * r
    );

    // Noisy: the true rigid displacements and 5 µm of point noise, 12 seeds. The diameter
    // comes back several times better than the plain fit's, and the reported sds are honest
    // (normalised squared error of the diameter and centre near 1; the plain fit's sds, which
    // take a frame's common displacement for independent errors, are too small).
    let (mut e_plain, mut e_enc, mut nse, mut nse_plain) = (0.0, 0.0, 0.0, 0.0);
    let seeds = 12;
    for seed in 0..seeds {
        let mut rng = Normal(1000 + seed);
        let (pts, frame_of, axes) = encoder_scan(c, r, sigma_deg, 0.005, &mut rng);
        let enc = sphere_fit::Encoders {
            sigma_deg,
            frame_of: &frame_of,
            axes: &axes,
        };
        let f = sphere_fit::fit(&pts, None, Some(2.0 * r), &params, Some(&enc)).expect("fits");
        let p = sphere_fit::fit(&pts, None, Some(2.0 * r), &params, None).expect("fits");
        let (de, dp) = (f.diameter_mm - 2.0 * r, p.diameter_mm - 2.0 * r);
        e_enc += de * de;
        e_plain += dp * dp;
        let dc = f.center_mm - c;
        nse += ((de / f.diameter_sd_mm).powi(2)
            + (0..3)
                .map(|k| (dc[k] / f.center_sd_mm[k]).powi(2))
                .sum::<f64>())
            / 4.0;
        nse_plain += (dp / p.diameter_sd_mm).powi(2);
    }
    let n = seeds as f64;
    let (rms_enc, rms_plain) = ((e_enc / n).sqrt(), (e_plain / n).sqrt());
    let (nse, nse_plain) = (nse / n, nse_plain / n);
    eprintln!(
        "diameter RMS error: {rms_enc:.5} mm modelled, {rms_plain:.5} mm plain; NSE {nse:.2} modelled, {nse_plain:.1} plain"
    );
    assert!(rms_enc < 0.4 * rms_plain, "{rms_enc} vs {rms_plain}");
    assert!((0.3..3.0).contains(&nse), "NSE {nse}");
    assert!(nse_plain > 3.0, "plain NSE {nse_plain}");

    // Too few points for the frames' readings to be free: an error that says so.
    let few: Vec<usize> = (0..pts.len()).filter(|k| k % 20 == 0).collect();
    let sub: Vec<Point3<f64>> = few.iter().map(|&k| pts[k]).collect();
    let sub_frames: Vec<usize> = few.iter().map(|&k| frame_of[k]).collect();
    let enc = sphere_fit::Encoders {
        sigma_deg,
        frame_of: &sub_frames,
        axes: &axes,
    };
    let e = sphere_fit::fit(&sub, None, Some(2.0 * r), &params, Some(&enc)).expect_err("few");
    assert!(e.to_string().contains("degrees of freedom"), "{e}");
}

/// The HP3 table as written, and a chain with θ0 errors `e` (true θ0 minus written).
fn hp3() -> robocal_core::kinematics::DhChain {
    let path = std::path::Path::new("../configs/robots/motoman-hp3.yaml");
    let text = std::fs::read_to_string(path).expect("HP3 table");
    robocal_core::session::parse_robot(path, &text)
        .expect("parses")
        .dh
        .expect("has a table")
}

/// A joint-column session on exact data: encoder readings spread about a generic
/// configuration (joint `still`, if given, never moves), the true robot with θ0 errors
/// `error_deg`, the board wherever the true chain puts it. Returns the written table, the
/// readings, T_B←H through the written table, the true views A_i and the true Z.
#[allow(clippy::type_complexity)]
fn kinematic_session(
    error_deg: [f64; 6],
    still: Option<usize>,
    n: usize,
) -> (
    robocal_core::kinematics::DhChain,
    Vec<[f64; 6]>,
    Vec<Iso3>,
    Vec<Iso3>,
    Iso3,
) {
    let written = hp3();
    let truth = written.with_theta0_offsets(&error_deg);
    let theta_c = [10.0, 10.0, -20.0, 30.0, -60.0, 40.0];
    let q_c: [f64; 6] = std::array::from_fn(|i| theta_c[i] + written.rows[i].theta0_deg);
    // The camera looks straight down at the board centre from 110 mm in the central pose.
    let centre = Vector3::new(4.0 * PITCH, 3.0 * PITCH, 0.0);
    let a_c = Iso3::from_parts(
        (Vector3::new(0.0, 0.0, 110.0) - centre).into(),
        nalgebra::UnitQuaternion::identity(),
    );
    let z = truth.pose_base_flange(&q_c) * hand_eye() * a_c;
    // Joints 1–3 move the camera far, the wrist turns it: ±2° and ±12°.
    let span = [2.0, 2.0, 2.0, 12.0, 12.0, 12.0];
    let mut joints = Vec::new();
    for i in 0..n {
        let q: [f64; 6] = std::array::from_fn(|j| {
            let u = ((i * 6 + j) as f64 * 12.9898 + 78.233).sin() * 43758.5453;
            let u = 2.0 * (u - u.floor()) - 1.0;
            if still == Some(j + 1) {
                q_c[j]
            } else {
                q_c[j] + span[j] * u
            }
        });
        joints.push(q);
    }
    let robot = joints.iter().map(|q| written.pose_base_flange(q)).collect();
    let views = joints
        .iter()
        .map(|q| hand_eye().inverse() * truth.pose_base_flange(q).inverse() * z)
        .collect();
    (written, joints, robot, views, z)
}

/// A start off the truth by `nudge` in X and Z, and with a tilted, shifted plane.
fn nudged_start(camera: Camera, nudge: &Iso3, poses: Vec<Iso3>, z: &Iso3) -> Start {
    let (n, d) = plane();
    Start {
        camera,
        hand_eye: Some(hand_eye() * nudge),
        robot_world: Some(nudge * z),
        poses,
        plane: Some(Plane {
            normal: (n + Vector3::new(0.003, 0.0, -0.002)).normalize(),
            d_mm: d + 0.2,
        }),
    }
}

fn theta0_params() -> joint_refine::Params {
    joint_refine::Params {
        kinematics: joint_refine::KinematicsModel::Theta0,
        ..Default::default()
    }
}

#[test]
fn joint_refine_theta0_exact() {
    let cam = camera();
    let error = [0.03, -0.03, 0.02, -0.025, 0.03, -0.02];
    let (written, joints, robot, poses, z) = kinematic_session(error, None, 20);
    let v = views(&cam, &poses, true);
    let s = stripes(&cam, &poses, plane());
    let nudge = iso_from_rotvec(
        Vector3::new(0.002, -0.001, 0.001),
        Vector3::new(0.3, -0.2, 0.1),
    );
    let start = nudged_start(cam, &nudge, poses.clone(), &z);
    let obs = Observations {
        views: &v,
        stripes: &s,
        robot: Some(&robot),
        joints: Some((&written, &joints)),
    };
    let r = joint_refine::refine(obs, &start, &theta0_params(), false, "joint_refine")
        .expect("refines");
    let k = r.kinematics.as_ref().expect("kinematics estimated");
    let id = &k.identifiability;
    // θ0_1 is a rotation of Z about the base z axis, θ0_6 one of X about the flange's: held.
    let which: Vec<bool> = id.joints.iter().map(|j| j.identifiable).collect();
    assert_eq!(which, [false, true, true, true, true, false], "{id:#?}");
    assert_eq!(id.rank_all_free, id.params_all_free - 2, "{id:#?}");
    assert!(k.theta0_correction_deg[0].is_none() && k.theta0_correction_deg[5].is_none());
    assert!(
        id.joints[0]
            .reason
            .as_deref()
            .is_some_and(|r| r.contains("θ0_1"))
    );
    // The identifiable corrections come back exactly (1e-9 of a degree: the solver's
    // precision, far below the 1e-3° a real session determines).
    for (j, truth) in error.iter().enumerate().take(5).skip(1) {
        let c = k.theta0_correction_deg[j].expect("estimated");
        assert!((c - truth).abs() < 1e-9, "θ0_{}: {c} vs {truth}", j + 1);
    }
    // X and Z absorb the held offsets: the chain reproduces every view exactly.
    for (est, truth) in r.poses.iter().zip(&poses) {
        let (rr, tt) = pose_difference(est, truth);
        assert!(rr < 1e-9 && tt < 1e-6, "view: {rr} rad {tt} mm");
    }
    let ki = r.camera.intrinsics;
    assert!(rel(ki.fu, cam.intrinsics.fu) < 1e-9, "{}", ki.fu);
}

#[test]
fn identifiability_joint_never_moving() {
    // Only the wrist moving (joints 1–3 still): the arm up to joint 4 is one rigid body, so
    // θ0_2…θ0_4 are rotations of Z like θ0_1; only θ0_5 (between moving joints) remains.
    // Joint 4 still with the others moving leaves θ0_4 identifiable: its offset is a fixed
    // rotation about the forearm between links that move on both sides, which neither Z
    // (before joint 1) nor X (after joint 6) can reproduce. The report says so too.
    let cam = camera();
    let report = |still: &[usize]| {
        let (written, mut joints, _, _, z) = kinematic_session([0.0; 6], None, 20);
        let q_c = joints[0];
        for q in &mut joints {
            for &j in still {
                q[j - 1] = q_c[j - 1];
            }
        }
        let robot: Vec<Iso3> = joints.iter().map(|q| written.pose_base_flange(q)).collect();
        let poses: Vec<Iso3> = robot
            .iter()
            .map(|t| hand_eye().inverse() * t.inverse() * z)
            .collect();
        let v = views(&cam, &poses, false);
        let none = vec![Vec::new(); v.len()];
        let params = joint_refine::Params {
            kinematics: joint_refine::KinematicsModel::Theta0,
            centroid_bias: false,
            ..Default::default()
        };
        let r = joint_refine::refine(
            Observations {
                views: &v,
                stripes: &none,
                robot: Some(&robot),
                joints: Some((&written, &joints)),
            },
            &Start {
                camera: cam,
                hand_eye: Some(hand_eye()),
                robot_world: Some(z),
                poses: poses.clone(),
                plane: None,
            },
            &params,
            false,
            "joint_refine",
        )
        .expect("refines");
        let k = r.kinematics.expect("kinematics");
        k.identifiability
            .joints
            .iter()
            .map(|j| j.identifiable)
            .collect::<Vec<bool>>()
    };
    let j4 = report(&[4]);
    let wrist_only = report(&[1, 2, 3]);
    assert_eq!(wrist_only, [false, false, false, false, true, false]);
    assert_eq!(j4, [false, true, true, true, true, false]);
}

#[test]
fn joint_refine_jacobian_is_the_models() {
    // The dual-number Jacobian against central differences of the residuals, at a start
    // away from the truth (residuals of several pixels): robot with θ0, robot, bench.
    let cam = camera();
    let nudge = iso_from_rotvec(
        Vector3::new(0.002, -0.001, 0.001),
        Vector3::new(0.3, -0.2, 0.1),
    );
    let error = [0.03, -0.03, 0.02, -0.025, 0.03, -0.02];
    let (written, joints, robot, poses, z) = kinematic_session(error, None, 6);
    let v = views(&cam, &poses, true);
    let s = stripes(&cam, &poses, plane());
    let start = nudged_start(cam, &nudge, poses.iter().map(|p| nudge * p).collect(), &z);
    let with_joints = Observations {
        views: &v,
        stripes: &s,
        robot: Some(&robot),
        joints: Some((&written, &joints)),
    };
    let robot_only = Observations {
        joints: None,
        ..with_joints
    };
    let bench = Observations {
        robot: None,
        joints: None,
        ..with_joints
    };
    for (what, obs, params) in [
        ("robot with θ0", with_joints, theta0_params()),
        ("robot", robot_only, joint_refine::Params::default()),
        ("bench", bench, joint_refine::Params::default()),
    ] {
        let worst = joint_refine::jacobian_discrepancy(obs, &start, &params).expect("builds");
        // Central differences at the solver's steps are exact to ~1e-9 of a column's largest
        // entry (truncation O(h²), round-off ε·|r|/h); a wrong derivative is off by O(1).
        assert!(worst < 1e-6, "{what}: discrepancy {worst:e}");
        // A round of the re-weighting starts from the stripe points' kept dual numbers: the
        // linearisation must be a fresh problem's to the bit.
        let agree = joint_refine::kept_duals_agree(obs, &start, &params).expect("builds");
        assert!(
            agree,
            "{what}: the kept stripe duals change the linearisation"
        );
    }
}
