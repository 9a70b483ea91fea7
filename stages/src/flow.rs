//! What flows between the nodes of a pipeline DAG, for one session.
//!
//! A pipeline runs its DAG once per session. Every port carries a session-level value: all the
//! board views of the session, all its stripe centres, one camera. Image-level kinds (`decode`,
//! `circles`, `stripe`) are mapped over their images: `decode` yields [`Images`], a lazy set
//! that consumers decode one image at a time, in parallel, and drop after use, so a node never
//! holds a session's pixels. A set that two nodes read (the board images: circles, and the
//! stripe's ambient light) keeps each image's compact samples from the first reader to the
//! second, so that no image is decoded twice.
//!
//! The implicit source node `session` offers the session's own data ([`SOURCE`]). A port the
//! session lacks (no stripe images, no robot, no scan) is absent; a node whose required input
//! is absent does not run, and its outputs are absent in turn: a bench session run through the
//! nightly graph calibrates without hand–eye, scan or sphere.
//!
//! Each value is shared (`Arc`): a node's output is read by its consumers without copies.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use nalgebra::Vector2;

use crate::calibrate::{Calibration, PoseResult, Scan};
use crate::cloud::FramePoints;
use crate::decode::{self, Decoded};
use crate::extrinsics::ViewObs;
use crate::geometry::Iso3;
use crate::intrinsics::Estimate;
use crate::kinematics::DhChain;
use crate::session::{RobotPose, Session};
use crate::stage::Port;
use crate::{Error, Result};

/// What every node of one session's run may read besides its inputs: the session itself
/// (target, image size, reference), and how many nodes read the node's outputs (a set of
/// [`Images`] keeps what a later reader would decode again).
pub struct Ctx<'a> {
    pub session: &'a Session,
    pub readers: usize,
}

/// Image files of one role, by pose or scan-frame index.
#[derive(Debug, Clone, PartialEq)]
pub struct ImagePaths {
    /// `board`, `stripe` or `scan`.
    pub role: &'static str,
    pub items: Vec<(usize, PathBuf)>,
}

/// Images to decode on demand, one at a time.
///
/// A set that more than one node reads (`readers`: the board images, which the circles and
/// the stripe's ambient light both need) keeps each image's decoder output from its first
/// reader until its last has read it, so that every image is decoded once (for 8-bit grey a
/// byte a pixel: 442 kB per 768 × 576 image). A set with one reader keeps nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Images {
    pub paths: ImagePaths,
    pub width: u32,
    pub height: u32,
    pub params: decode::Params,
    /// How many nodes read every image of the set.
    pub readers: usize,
    kept: Kept,
}

impl Images {
    pub fn new(
        paths: ImagePaths,
        width: u32,
        height: u32,
        params: decode::Params,
        readers: usize,
    ) -> Self {
        Self {
            paths,
            width,
            height,
            params,
            readers,
            kept: Kept::default(),
        }
    }

    /// Decodes the image of this pose or frame index, if the set has one.
    pub fn decode(&self, index: usize) -> Option<Result<Decoded>> {
        self.paths
            .items
            .iter()
            .find(|(i, _)| *i == index)
            .map(|(i, path)| self.read(*i, path))
    }

    /// Decodes item `index` of the set, at `path`: from what an earlier reader kept, or from
    /// the file (and kept for the readers after this one).
    pub fn read(&self, index: usize, path: &std::path::Path) -> Result<Decoded> {
        if self.readers <= 1 {
            return decode::decode(path, self.width, self.height, &self.params);
        }
        if let Some(samples) = self.kept.take(index) {
            return samples.to_decoded().map_err(|message| Error::Decode {
                path: path.to_path_buf(),
                message,
            });
        }
        let (decoded, samples) =
            decode::decode_keeping(path, self.width, self.height, &self.params)?;
        self.kept.put(index, samples, self.readers - 1);
        Ok(decoded)
    }
}

/// What [`Images`] keeps: each image's samples and how many readers have yet to read them. Not
/// part of the set's value: a clone starts with nothing kept, and sets compare without it.
#[derive(Debug, Default)]
struct Kept(std::sync::Mutex<BTreeMap<usize, (Arc<decode::Samples>, usize)>>);

impl Kept {
    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<usize, (Arc<decode::Samples>, usize)>> {
        // A reader that panicked left the map as it was between two operations: still valid.
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The samples of `index`, dropped from the map when this is their last reader.
    fn take(&self, index: usize) -> Option<Arc<decode::Samples>> {
        let mut map = self.lock();
        let (samples, left) = map.get_mut(&index)?;
        let samples = Arc::clone(samples);
        *left -= 1;
        if *left == 0 {
            map.remove(&index);
        }
        Some(samples)
    }

    fn put(&self, index: usize, samples: decode::Samples, readers: usize) {
        if readers > 0 {
            self.lock().insert(index, (Arc::new(samples), readers));
        }
    }
}

impl Clone for Kept {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl PartialEq for Kept {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Adds warnings to a list, each once (the same JPEG warning comes from every image).
pub fn add_warnings(list: &mut Vec<String>, new: impl IntoIterator<Item = String>) {
    for w in new {
        if !list.contains(&w) {
            list.push(w);
        }
    }
}

/// The board views of a session: what `circles` identified, per pose.
#[derive(Debug, Clone)]
pub struct Views {
    /// The identified views (raw centroids with the circles' radii).
    pub views: Vec<ViewObs>,
    /// One entry per board image, used or not, with the reason when not.
    pub poses: Vec<PoseResult>,
    /// Decoder warnings (JPEG, …), once each.
    pub warnings: Vec<String>,
}

/// Stripe centres per pose or scan-frame index, or why none were measured.
#[derive(Debug, Clone, Default)]
pub struct StripeCentres {
    pub by_index: BTreeMap<usize, std::result::Result<Vec<Vector2<f64>>, String>>,
    pub warnings: Vec<String>,
}

impl StripeCentres {
    /// The centres of each view in `views` (empty where it has none), in their order.
    pub fn for_views(&self, views: &[ViewObs]) -> Vec<Vec<Vector2<f64>>> {
        views
            .iter()
            .map(|v| match self.by_index.get(&v.pose) {
                Some(Ok(c)) => c.clone(),
                _ => Vec::new(),
            })
            .collect()
    }
}

/// Each identified view's own A_i = T_C←W (from the camera alone), in the order of
/// [`Views::views`].
#[derive(Debug, Clone)]
pub struct Poses(pub Vec<Iso3>);

/// The robot's T_B←H by pose or scan-frame index, and, for a joint-column session, the
/// encoder readings and the nominal DH table it was computed with.
#[derive(Debug, Clone)]
pub struct RobotPoses {
    /// T_B←H through the nominal table (or as the controller exported it).
    pub pose_base_flange: BTreeMap<usize, Iso3>,
    pub joints: Option<JointReadings>,
}

/// Raw encoder readings (degrees) by pose or frame index, with the table written in
/// session.yaml: what a kinematic correction re-evaluates.
#[derive(Debug, Clone)]
pub struct JointReadings {
    pub chain: DhChain,
    pub encoder_deg: BTreeMap<usize, [f64; 6]>,
}

impl RobotPoses {
    /// T_B←H of each view, or the error naming the first pose without one.
    pub fn for_views(&self, views: &[ViewObs], stage: &'static str) -> Result<Vec<Iso3>> {
        views
            .iter()
            .map(|v| {
                self.pose_base_flange
                    .get(&v.pose)
                    .copied()
                    .ok_or_else(|| Error::Degenerate {
                        stage,
                        reason: format!("pose {} has no robot pose", v.pose),
                    })
            })
            .collect()
    }

    /// The encoder readings of each view, when the session has joint columns for all of them.
    pub fn joints_for_views(&self, views: &[ViewObs]) -> Option<Vec<[f64; 6]>> {
        let j = self.joints.as_ref()?;
        views
            .iter()
            .map(|v| j.encoder_deg.get(&v.pose).copied())
            .collect()
    }

    /// T_B←H of pose or frame `index` with the θ0 corrections `theta0_correction_deg` (true θ0
    /// minus the written one) applied to the nominal table; without a correction, or for a
    /// session without joint columns, the stored pose.
    pub fn pose(&self, index: usize, theta0_correction_deg: Option<&[f64; 6]>) -> Option<Iso3> {
        match (theta0_correction_deg, &self.joints) {
            (Some(c), Some(j)) => {
                let q = j.encoder_deg.get(&index)?;
                Some(j.chain.with_theta0_offsets(c).pose_base_flange(q))
            }
            _ => self.pose_base_flange.get(&index).copied(),
        }
    }

    /// The joint axes (base frame) at the readings of pose or frame `index`, through the
    /// written table plus `theta0_correction_deg` when given; `None` without readings.
    pub fn joint_axes(
        &self,
        index: usize,
        theta0_correction_deg: Option<&[f64; 6]>,
    ) -> Option<[(nalgebra::Vector3<f64>, nalgebra::Vector3<f64>); 6]> {
        let j = self.joints.as_ref()?;
        let q = j.encoder_deg.get(&index)?;
        let chain = match theta0_correction_deg {
            Some(c) => j.chain.with_theta0_offsets(c),
            None => j.chain,
        };
        Some(chain.joint_axes(q))
    }
}

/// The scan's points in the base frame, frame by frame.
#[derive(Debug, Clone)]
pub struct PointCloud {
    pub frames: usize,
    pub frames_without_stripe: Vec<(usize, String)>,
    pub points: Vec<FramePoints>,
}

macro_rules! values {
    ($($variant:ident($ty:ty), $as:ident;)*) => {
        /// A value on a port. The port type names are the variant names.
        #[derive(Debug, Clone)]
        pub enum Value {
            $($variant(Arc<$ty>),)*
        }

        /// The port types, by name.
        pub const TYPES: &[&str] = &[$(stringify!($variant)),*];

        impl Value {
            /// The port type of this value.
            pub fn type_name(&self) -> &'static str {
                match self {
                    $(Value::$variant(_) => stringify!($variant),)*
                }
            }
            $(
                pub fn $as(&self) -> Option<&$ty> {
                    match self {
                        Value::$variant(v) => Some(v),
                        #[allow(unreachable_patterns)]
                        _ => None,
                    }
                }
            )*
        }
    };
}

values! {
    ImagePaths(ImagePaths), as_image_paths;
    Images(Images), as_images;
    Views(Views), as_views;
    StripeCentres(StripeCentres), as_stripe_centres;
    Camera(Estimate), as_camera;
    Poses(Poses), as_poses;
    RobotPoses(RobotPoses), as_robot_poses;
    HandEye(crate::handeye::Output), as_hand_eye;
    LaserPlane(crate::laser_plane::Fit), as_laser_plane;
    Calibration(Calibration), as_calibration;
    PointCloud(PointCloud), as_point_cloud;
    Sphere(Scan), as_sphere;
}

/// The ports of the implicit source node `session`.
pub const SOURCE: &[Port] = &[
    crate::stage::port("board_images", "ImagePaths"),
    crate::stage::port("stripe_images", "ImagePaths"),
    crate::stage::port("scan_images", "ImagePaths"),
    crate::stage::port("robot", "RobotPoses"),
    crate::stage::port("scan_robot", "RobotPoses"),
];

/// The session's own data, as the source node offers it.
#[derive(Debug, Clone)]
pub struct Source {
    pub board_images: ImagePaths,
    pub stripe_images: Option<ImagePaths>,
    pub scan_images: Option<ImagePaths>,
    pub robot: Option<RobotPoses>,
    pub scan_robot: Option<RobotPoses>,
}

impl Source {
    pub fn of(session: &Session) -> Self {
        let board_images = ImagePaths {
            role: "board",
            items: session
                .poses
                .iter()
                .map(|p| (p.index, p.board_image.clone()))
                .collect(),
        };
        let stripe_items: Vec<(usize, PathBuf)> = session
            .poses
            .iter()
            .filter_map(|p| p.stripe_image.clone().map(|s| (p.index, s)))
            .collect();
        let robot: BTreeMap<usize, Iso3> = session
            .poses
            .iter()
            .filter_map(|p| {
                p.robot
                    .as_ref()
                    .and_then(|r| session.pose_base_flange(r))
                    .map(|t| (p.index, t))
            })
            .collect();
        let chain = session.meta.robot.as_ref().and_then(|r| r.dh);
        let readings = |rows: &mut dyn Iterator<Item = (usize, Option<&RobotPose>)>| {
            let encoder_deg: BTreeMap<usize, [f64; 6]> = rows
                .filter_map(|(i, r)| match r {
                    Some(RobotPose::Joints(q)) => Some((i, *q)),
                    _ => None,
                })
                .collect();
            chain
                .filter(|_| !encoder_deg.is_empty())
                .map(|chain| JointReadings { chain, encoder_deg })
        };
        let pose_joints = readings(&mut session.poses.iter().map(|p| (p.index, p.robot.as_ref())));
        let scan = session.scan.as_ref().filter(|f| !f.is_empty());
        Self {
            board_images,
            stripe_images: (!stripe_items.is_empty()).then_some(ImagePaths {
                role: "stripe",
                items: stripe_items,
            }),
            scan_images: scan.map(|frames| ImagePaths {
                role: "scan",
                items: frames.iter().map(|f| (f.index, f.image.clone())).collect(),
            }),
            robot: (session.meta.robot.is_some() && !robot.is_empty()).then_some(RobotPoses {
                pose_base_flange: robot,
                joints: pose_joints,
            }),
            scan_robot: scan.map(|frames| RobotPoses {
                pose_base_flange: frames
                    .iter()
                    .filter_map(|f| session.pose_base_flange(&f.robot).map(|t| (f.index, t)))
                    .collect(),
                joints: readings(&mut frames.iter().map(|f| (f.index, Some(&f.robot)))),
            }),
        }
    }

    /// The values in the order of [`SOURCE`]; `None` where the session lacks one.
    pub fn values(self) -> Vec<Option<Value>> {
        vec![
            Some(Value::ImagePaths(Arc::new(self.board_images))),
            self.stripe_images.map(|p| Value::ImagePaths(Arc::new(p))),
            self.scan_images.map(|p| Value::ImagePaths(Arc::new(p))),
            self.robot.map(|r| Value::RobotPoses(Arc::new(r))),
            self.scan_robot.map(|r| Value::RobotPoses(Arc::new(r))),
        ]
    }
}

/// A node's inputs, in the order its kind declares them; `None` for an optional input not
/// connected or absent.
pub struct Inputs<'v> {
    pub kind: &'static str,
    pub ports: &'static [Port],
    pub values: Vec<Option<&'v Value>>,
}

impl<'v> Inputs<'v> {
    fn slot(&self, name: &str) -> Option<&'v Value> {
        self.ports
            .iter()
            .position(|p| p.name == name)
            .and_then(|i| self.values.get(i).copied().flatten())
    }

    /// An optional input.
    pub fn opt<T>(&self, name: &str, cast: fn(&'v Value) -> Option<&'v T>) -> Option<&'v T> {
        self.slot(name).and_then(cast)
    }

    /// A required input: the runner runs a node only when these are present.
    pub fn get<T>(&self, name: &str, cast: fn(&'v Value) -> Option<&'v T>) -> Result<&'v T> {
        self.opt(name, cast).ok_or_else(|| Error::Degenerate {
            stage: self.kind,
            reason: format!("input `{name}` is missing or of the wrong type"),
        })
    }
}

/// How a kind runs as a DAG node: its params (as the config's JSON-like value), its inputs,
/// and its outputs in the order of its declared output ports.
pub type NodeFn = fn(&Ctx<'_>, &serde_json::Value, &Inputs<'_>) -> Result<Vec<Value>>;

#[cfg(test)]
mod tests {
    use super::*;

    /// A set read by two nodes decodes each image once: the second read comes from what the
    /// first kept (it succeeds with the file gone), and after the last reader nothing is kept
    /// (a third read goes to the file again). A set with one reader keeps nothing.
    #[test]
    fn images_read_by_two_nodes_are_decoded_once() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("0.png");
        let grey: image::ImageBuffer<image::Luma<u8>, Vec<u8>> =
            image::ImageBuffer::from_fn(8, 6, |u, v| image::Luma([(u * 10 + v) as u8]));
        let set = |readers| {
            Images::new(
                ImagePaths {
                    role: "board",
                    items: vec![(0, path.clone())],
                },
                8,
                6,
                decode::Params::default(),
                readers,
            )
        };
        grey.save(&path).expect("write");
        let shared = set(2);
        let first = shared.decode(0).expect("item").expect("decoded");
        std::fs::remove_file(&path).expect("remove");
        let second = shared.decode(0).expect("item").expect("kept");
        assert_eq!(first.image.data, second.image.data);
        assert_eq!(second.image.at(3, 2), 32.0);
        let e = shared.decode(0).expect("item").expect_err("nothing kept");
        assert!(e.to_string().contains("0.png"), "{e}");
        grey.save(&path).expect("write");
        let single = set(1);
        single.decode(0).expect("item").expect("decoded");
        std::fs::remove_file(&path).expect("remove");
        assert!(
            single.decode(0).expect("item").is_err(),
            "one reader keeps nothing"
        );
        assert!(shared.decode(1).is_none(), "no such item");
    }
}
