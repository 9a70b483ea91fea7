//! The `crop` stage on a cloud of known points.

use nalgebra::{Point3, Vector2, Vector3};
use robocal_core::geometry::Iso3;
use robocal_stages::crop::{Crop, Params, crop};
use robocal_stages::stage::{Stage, info};
use robocal_stages::vocab::{FramePoints, PointCloud};

fn frame(frame: usize, z_mm: &[f64]) -> FramePoints {
    FramePoints {
        frame,
        base_mm: z_mm.iter().map(|&z| Point3::new(1.0, 2.0, z)).collect(),
        pixels: z_mm.iter().map(|&z| Vector2::new(z, 0.0)).collect(),
        spread_px2: Vec::new(),
        pose_base_cam: Iso3::identity(),
        camera_base_mm: Point3::origin(),
        sheet_normal_base: Vector3::x(),
        joint_axes: None,
    }
}

#[test]
fn crop_keeps_the_points_inside_the_box_and_drops_emptied_frames() {
    let cloud = PointCloud {
        frames: 3,
        frames_without_stripe: vec![(2, "no stripe".into())],
        points: vec![frame(0, &[-350.0, -300.0, -200.0]), frame(1, &[-400.0])],
    };
    let p = Params {
        min_mm: Some([-1e3, -1e3, -340.0]),
        max_mm: Some([1e3, 1e3, -250.0]),
    };
    let out = crop(&cloud, &p);
    assert_eq!(out.points.len(), 1, "frame 1 lies below the box");
    let f = &out.points[0];
    assert_eq!(f.base_mm, vec![Point3::new(1.0, 2.0, -300.0)]);
    assert_eq!(
        f.pixels,
        vec![Vector2::new(-300.0, 0.0)],
        "pixels follow their points"
    );
    assert_eq!((out.frames, out.frames_without_stripe.len()), (3, 1));
    // No corner: nothing is dropped.
    let all = crop(&cloud, &Params::default());
    assert_eq!(all.points.len(), 2);
}

#[test]
fn crop_refuses_an_empty_or_infinite_box() {
    let bad = Params {
        min_mm: Some([0.0, 0.0, 10.0]),
        max_mm: Some([1.0, 1.0, 10.0]),
    };
    let e = Crop::check(&bad).expect_err("empty box");
    assert!(e.message.contains("min_mm"), "{}", e.message);
    let e = (info::<Crop>().check)(&serde_json::json!({"max_mm": [1, 2]}))
        .expect_err("two coordinates");
    assert!(e.message.contains("invalid length"), "{}", e.message);
    assert!(Crop::check(&Params::default()).is_ok());
}
