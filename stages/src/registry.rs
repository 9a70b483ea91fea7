//! Every stage kind, registered in this one place: adding a stage is its own file plus one
//! line here. The pipeline resolves `kind:` names and port types against this list.

use crate::stage::{KindInfo, info};
use crate::{
    circles, cloud, crop, decode, external, extrinsics, handeye, intrinsics, joint_refine,
    laser_plane, sphere_fit, stripe,
};

/// The stage kinds, in their natural order.
pub const KINDS: &[KindInfo] = &[
    info::<decode::Decode>(),
    info::<circles::Circles>(),
    info::<stripe::Stripe>(),
    info::<intrinsics::IntrinsicsStage>(),
    info::<extrinsics::Extrinsics>(),
    info::<laser_plane::LaserPlane>(),
    info::<handeye::HandEye>(),
    info::<joint_refine::JointRefine>(),
    info::<cloud::Cloud>(),
    info::<crop::Crop>(),
    info::<sphere_fit::SphereFit>(),
    info::<external::External>(),
];

/// The registered kind of this name.
pub fn find(kind: &str) -> Option<&'static KindInfo> {
    KINDS.iter().find(|k| k.kind == kind)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_are_unique() {
        for (i, k) in KINDS.iter().enumerate() {
            assert!(
                KINDS[..i].iter().all(|o| o.kind != k.kind),
                "stage kind {} registered twice",
                k.kind
            );
            assert_eq!(find(k.kind).map(|f| f.kind), Some(k.kind));
        }
        assert!(find("no_such_stage").is_none());
    }

    #[test]
    fn every_port_has_a_known_type_and_a_unique_name() {
        for k in KINDS {
            for ports in [k.inputs, k.outputs] {
                for (i, p) in ports.iter().enumerate() {
                    assert!(
                        crate::vocab::TYPES.contains(&p.ty),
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
            assert!(!k.outputs.is_empty(), "{}: no outputs", k.kind);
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
        for p in crate::vocab::SOURCE {
            assert!(crate::vocab::TYPES.contains(&p.ty), "session.{}", p.name);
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
        let external = find("external").expect("registered");
        let e = (external.check)(&serde_json::json!({})).expect_err("no command");
        assert_eq!(e.path, vec![crate::stage::PathStep::Key("command".into())]);
    }
}
