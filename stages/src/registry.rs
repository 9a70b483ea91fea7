//! Every stage kind, registered in this one place: adding a stage is its own file plus one
//! line here. The pipeline resolves `kind:` names and port types against this list.

use crate::stage::KindInfo;
use crate::{
    circles, cloud, decode, external, extrinsics, handeye, intrinsics, joint_refine, laser_plane,
    sphere_fit, stripe,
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
    external::INFO,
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

    #[test]
    fn every_port_has_a_known_type_and_a_unique_name() {
        for k in KINDS {
            for ports in [k.inputs, k.outputs] {
                for (i, p) in ports.iter().enumerate() {
                    assert!(
                        crate::flow::TYPES.contains(&p.ty),
                        "{}.{}: unknown type {}",
                        k.kind,
                        p.name,
                        p.ty
                    );
                    assert!(
                        ports[..i].iter().all(|q| q.name != p.name),
                        "{}.{} twice",
                        k.kind,
                        p.name
                    );
                }
            }
            assert!(
                k.outputs.iter().all(|p| !p.optional),
                "{}: outputs are never optional",
                k.kind
            );
            // Every kind but `external` (which needs its command) runs on defaults.
            if k.kind != "external" {
                (k.check)(&serde_json::Value::Null).expect("defaults");
                (k.check)(&serde_json::json!({})).expect("empty params");
            }
        }
        for p in crate::flow::SOURCE {
            assert!(crate::flow::TYPES.contains(&p.ty), "session.{}", p.name);
        }
    }

    #[test]
    fn bad_params_name_the_field() {
        let circles = find("circles").expect("registered");
        let e = (circles.check)(&serde_json::json!({"threshold": "high"})).expect_err("string");
        assert_eq!(
            e.path,
            vec![crate::stage::PathStep::Key("threshold".into())]
        );
        assert!(e.message.contains("invalid type"), "{}", e.message);
        let e = (circles.check)(&serde_json::json!({"thresh": 0.2})).expect_err("unknown");
        assert!(
            e.message.contains("unknown field `thresh`"),
            "{}",
            e.message
        );
    }
}
