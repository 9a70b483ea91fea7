//! The robot's poses and encoder readings, by pose or scan-frame index.

use std::collections::BTreeMap;

use robocal_core::geometry::Iso3;
use robocal_core::kinematics::DhChain;
use robocal_core::observation::ViewObs;

use crate::{Error, Result};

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
