//! Every stage kind, registered in this one place: adding a stage is its own file plus one
//! line here. The pipeline resolves `kind:` names and port types against this list.

use crate::stage::KindInfo;
use crate::{
    circles, cloud, decode, extrinsics, handeye, intrinsics, joint_refine, laser_plane, sphere_fit,
    stripe,
};

/// The stage kinds, in their natural order.
pub const KINDS: &[KindInfo] = &[
    decode::INFO,
    circles::INFO,
    stripe::INFO,
    intrinsics::INFO,
    extrinsics::INFO,
    laser_plane::INFO,
    handeye::INFO,
    joint_refine::INFO,
    cloud::INFO,
    sphere_fit::INFO,
];

/// The registered kind of this name.
pub fn find(kind: &str) -> Option<&'static KindInfo> {
    KINDS.iter().find(|k| k.kind == kind)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stage::Stage;

    #[test]
    fn kinds_are_unique_and_match_their_stages() {
        let mut names: Vec<&str> = KINDS.iter().map(|k| k.kind).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), KINDS.len(), "duplicate stage kind");
        for kind in [
            decode::Decode::KIND,
            circles::Circles::KIND,
            stripe::Stripe::KIND,
            intrinsics::IntrinsicsStage::KIND,
            extrinsics::Extrinsics::KIND,
            laser_plane::LaserPlane::KIND,
            handeye::HandEye::KIND,
            joint_refine::JointRefine::KIND,
            cloud::Cloud::KIND,
            sphere_fit::SphereFit::KIND,
        ] {
            assert!(find(kind).is_some(), "{kind} is not registered");
        }
        assert!(find("no_such_stage").is_none());
    }
}
