//! The session's own data, as the implicit source node `session` offers it.

use std::collections::BTreeMap;
use std::path::PathBuf;

use robocal_core::geometry::Iso3;
use robocal_core::session::{RobotPose, Session};

use super::images::ImagePaths;
use super::robot::{JointReadings, RobotPoses};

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
}
